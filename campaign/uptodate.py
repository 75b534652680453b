"""Whether the demo's bundles, captures and report are up to date, checked in the parent before any worker starts.

A demo re-run with nothing to do starts no worker (a worker that imports the
generator costs seconds of CPU, only to find its bundle current) and draws no
figure: the report is redrawn only when a result, the demo's text or
depthfix's own code changed since it was written. The digest of what it was
drawn from is kept beside it, in ``report-inputs.json``.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from depthfix import __version__
from depthfix.atomic import atomic_write_json
from depthfix.bundle import FIXTURE_FILE, load_bundle
from depthfix.campaign.results import ERROR_FILE, RESULT_FILE
from depthfix.capture import TRUTH_FILE, capture_kind
from depthfix.errors import DepthfixError
from depthfix.hashing import sha256_file
from depthfix.jsonio import read_object

__all__ = ["REPORT_INPUTS_FILE", "bundle_fresh", "capture_fresh", "remember_report", "report_fresh", "report_key"]

REPORT_INPUTS_FILE = "report-inputs.json"
"""Beside the report: the digest of what it was drawn from."""

_PACKAGES = ("depthfix", "depthfix.generator", "depthfix.simulator", "depthfix.evaluator", "depthfix.sources",
             "depthfix.live", "depthfix.campaign", "depthfix.fixtures")


def bundle_fresh(path: Path) -> bool:
    """Whether ``path`` holds a bundle that verifies and was built by this version (checked without the generator).

    Parameters
    ----------
    path : Path
        The bundle folder.

    Returns
    -------
    bool
    """
    if not (path / FIXTURE_FILE).is_file():
        return False
    try:
        return load_bundle(path).meta.get("generator", {}).get("version") == __version__
    except DepthfixError:
        return False


def capture_fresh(plan: Any, fixtures_root: Path, distance_mm: float) -> bool:
    """Whether the capture folder holds this capture: its truth.json records the same camera, seed, bundle, noise.

    Parameters
    ----------
    plan : PlannedCapture
        The capture the demo would simulate.
    fixtures_root : Path
        The folder of the demo's bundles.
    distance_mm : float
        The planned distance, mm.

    Returns
    -------
    bool
    """
    try:
        if capture_kind(plan.folder) != "frame":
            return False
        truth = read_object(plan.folder / TRUTH_FILE, "truth")
        return (truth["camera"]["name"] == plan.camera and truth["seed"] == plan.seed
                and truth["bundle"]["fixture_sha256"] == sha256_file(fixtures_root / plan.fixture / FIXTURE_FILE)
                and json.dumps(truth["noise"], sort_keys=True) == plan.noise_json
                and abs(float(truth["placement"]["distance_mm"]) - distance_mm) < 1e-9)
    except (OSError, DepthfixError, ValueError, KeyError, TypeError):
        return False


def _source_digest(h: hashlib._Hash) -> None:
    """Feed every depthfix source file (name and bytes) into ``h``, found without importing the packages."""
    for name in _PACKAGES:
        spec = importlib.util.find_spec(name)
        for folder in (spec.submodule_search_locations or []) if spec is not None else []:
            for path in sorted(Path(folder).glob("*.py")):
                h.update(f"{name}/{path.name}\0".encode())
                h.update(path.read_bytes())


def report_key(results_roots: Iterable[Path], text: str) -> str:
    """The digest of everything a campaign report is drawn from.

    Parameters
    ----------
    results_roots : iterable of Path
        The results folders the report reads: every ``result.json`` and ``error.json`` in them counts
        (the batch's own ``campaign.json`` does not: its counts change on every run, its results do not).
    text : str
        The report's own text (the demo's introduction).

    Returns
    -------
    str
        Hex SHA-256 over depthfix's version and source, the text, and each results file's path and bytes.
    """
    h = hashlib.sha256(f"{__version__}\0{text}\0".encode())
    _source_digest(h)
    for root in results_roots:
        root = Path(root)
        found = [p for name in (RESULT_FILE, ERROR_FILE) for p in root.rglob(name)] if root.is_dir() else []
        for path in sorted(found):
            rel = path.relative_to(root)
            if any(part.startswith(".") for part in rel.parts):  # a folder still being written
                continue
            h.update(f"{root.name}/{rel.as_posix()}\0".encode())
            h.update(sha256_file(path).encode())
    return h.hexdigest()


def report_fresh(report: Path, key: str) -> bool:
    """Whether ``report`` exists and was drawn from inputs of digest ``key``.

    Parameters
    ----------
    report : Path
        The report file.
    key : str
        :func:`report_key` of its inputs now.

    Returns
    -------
    bool
    """
    try:
        recorded = read_object(report.parent / REPORT_INPUTS_FILE, "report inputs")
        return (report.is_file() and recorded.get("report") == report.name and recorded.get("sha256") == key
                and recorded.get("report_sha256") == sha256_file(report))
    except (OSError, DepthfixError):
        return False


def remember_report(report: Path, key: str) -> None:
    """Record beside ``report`` the digest of the inputs it was just drawn from.

    Parameters
    ----------
    report : Path
        The report just written.
    key : str
        :func:`report_key` of its inputs.
    """
    atomic_write_json(report.parent / REPORT_INPUTS_FILE,
                      {"schema": "depthfix.report-inputs/1", "report": report.name, "sha256": key,
                       "report_sha256": sha256_file(report)})
