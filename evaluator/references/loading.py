"""What an evaluation measures against: the nominal bundle, an as-built file, a scan of the print.

By default every reference value is the bundle's (nominal) and distances go
to its exact surfaces (:func:`~depthfix.evaluator.references.distance.signed_distances`).
Two options replace parts of it (:class:`~depthfix.evaluator.options.EvaluateOptions`,
``--as-built`` and ``--reference`` on the command line):

``as_built``
    TOML files of caliper or CMM values (:mod:`depthfix.evaluator.references.asbuilt`).
    Sphere and cylinder diameters, plate angles and sphere spacings replace
    the nominal values in the fits' size, spacing and angle errors, and
    sticker offsets move the marker corners that both poses (the
    registration and the colour-only pose) are computed from.
``reference``
    A metrology scan of the printed part (:mod:`depthfix.evaluator.references.scan`),
    registered to the nominal part by ICP; distances (the shape metrics, the
    pattern check's explained points and the fits' point selection) are then
    measured to the scan instead of the nominal surfaces.

Each entry is ``PATH`` or ``FIXTURE=PATH``. An entry applies to the bundle it
names (by ``FIXTURE=`` or, for an as-built file, by its own ``fixture`` key),
or to every bundle when it names none; for one bundle, an entry naming it
wins over one naming none, and two that apply equally are refused. So one
``evaluate-batch`` can take one file per fixture of a campaign.

The files are inputs: :func:`reference_files` gives them with the roles
``as-built`` and ``reference-scan`` under which ``result.json`` records their
hashes (the batch re-evaluates a capture when one changes). A registered scan
is kept per bundle and file content for the life of the process, so a batch
worker or a sequence registers it once.

>>> from depthfix.evaluator.options import EvaluateOptions
>>> from depthfix.bundle import load_bundle
>>> refs = load_references(load_bundle(bundle_path), EvaluateOptions())
>>> refs.to_json()["distances"], refs.marker_corners is None
('nominal: the exact surfaces of the bundle', True)
"""

from __future__ import annotations

import tomllib
import weakref
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from depthfix.bundle import Bundle
from depthfix.errors import DepthfixError
from depthfix.evaluator.options import EvaluateOptions
from depthfix.evaluator.references.asbuilt import AsBuilt, marker_corners, read_as_built
from depthfix.evaluator.references.distance import ReferenceSurfaces
from depthfix.evaluator.references.scan import ScanReference, read_scan, register_scan
from depthfix.hashing import sha256_file
from depthfix.limits import DEFAULT_LIMITS, Limits

__all__ = ["AS_BUILT_ROLE", "SCAN_ROLE", "References", "check_reference_options", "load_references",
           "reference_files", "reference_paths", "split_entry"]

AS_BUILT_ROLE = "as-built"
"""The role of an as-built file in ``result.json``'s ``inputs``."""
SCAN_ROLE = "reference-scan"
"""The role of a reference scan in ``result.json``'s ``inputs``."""

_NOMINAL = "nominal: the exact surfaces of the bundle"
_SCAN_SEED = 0


def split_entry(entry: str) -> tuple[str | None, Path]:
    """``(fixture or None, path)`` of an entry ``PATH`` or ``FIXTURE=PATH``.

    A path that exists is taken whole, even with an ``=`` in its name.

    >>> split_entry("spheres=scan.stl"), split_entry("scan.stl")
    (('spheres', PosixPath('scan.stl')), (None, PosixPath('scan.stl')))
    """
    text = str(entry)
    if "=" in text and not Path(text).exists():
        name, _, path = text.partition("=")
        if name and path:
            return name, Path(path)
    return None, Path(text)


def _as_built_fixture(path: Path) -> str | None:
    """The ``fixture`` key of an as-built file (``None`` when absent or unreadable: reading reports it)."""
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return None
    name = doc.get("fixture")
    return str(name) if name is not None else None


def _entries(values: Iterable[str], as_built: bool) -> list[tuple[str | None, Path, str]]:
    out = []
    for v in values:
        fixture, path = split_entry(v)
        if fixture is None and as_built:
            fixture = _as_built_fixture(path)
        out.append((fixture, path, str(v)))
    return out


def _choose(entries: Sequence[tuple[str | None, Path, str]], bundle_name: str, flag: str) -> Path | None:
    named = [e for e in entries if e[0] == bundle_name]
    chosen = named or [e for e in entries if e[0] is None]
    if len(chosen) > 1:
        raise DepthfixError(f"{flag} is given {len(chosen)} times for fixture {bundle_name!r}: "
                            + ", ".join(e[2] for e in chosen),
                            hint=f"give one {flag} per fixture (FIXTURE=PATH, or an as-built file's fixture key)")
    return chosen[0][1] if chosen else None


def reference_paths(options: EvaluateOptions, bundle_name: str) -> tuple[Path | None, Path | None]:
    """The as-built file and the scan that apply to the bundle called ``bundle_name`` (see the module docstring).

    Raises
    ------
    DepthfixError
        When two entries apply to it equally.
    """
    return (_choose(_entries(options.as_built, True), bundle_name, "--as-built"),
            _choose(_entries(options.reference, False), bundle_name, "--reference"))


def reference_files(options: EvaluateOptions, bundle_name: str) -> dict[str, Path]:
    """``{role: path}`` of the reference files that apply to a bundle, as ``result.json`` records them."""
    as_built, scan = reference_paths(options, bundle_name)
    out = {}
    if as_built is not None:
        out[AS_BUILT_ROLE] = as_built
    if scan is not None:
        out[SCAN_ROLE] = scan
    return out


def check_reference_options(options: EvaluateOptions, bundle_names: Iterable[str]) -> None:
    """Refuse entries that apply to none of ``bundle_names`` (a campaign's fixtures), or twice to one.

    Raises
    ------
    DepthfixError
        Naming the entry and the fixtures there are.
    """
    names = sorted(set(bundle_names))
    for flag, entries in (("--as-built", _entries(options.as_built, True)),
                          ("--reference", _entries(options.reference, False))):
        for fixture, _, text in entries:
            if fixture is not None and fixture not in names:
                raise DepthfixError(f"{flag} {text} is for fixture {fixture!r}, which is not here",
                                    hint="fixtures: " + ", ".join(names))
        for name in names:
            _choose(entries, name, flag)


@dataclass(frozen=True, eq=False)
class References:
    """The references of one bundle's evaluations.

    Attributes
    ----------
    bundle : Bundle
    as_built : AsBuilt or None
        Caliper or CMM values, when given.
    scan : ScanReference or None
        The registered scan of the print, when given.
    surfaces : ReferenceSurfaces or None
        The scan's surfaces (the nominal backplate with the scan in place of
        the printed part), which distances go to; ``None``: the bundle's.
    """

    bundle: Bundle
    as_built: AsBuilt | None = None
    scan: ScanReference | None = None
    surfaces: ReferenceSurfaces | None = None

    @property
    def distance_reference(self) -> Bundle | ReferenceSurfaces:
        """What :func:`~depthfix.evaluator.references.distance.signed_distances` measures to."""
        return self.surfaces if self.surfaces is not None else self.bundle

    @property
    def marker_corners(self) -> dict[int, np.ndarray] | None:
        """``{marker id: (4, 3) mm}`` as placed, when the as-built file moves a sticker; else ``None``."""
        if self.as_built is None or not self.as_built.markers:
            return None
        return marker_corners(self.bundle, self.as_built)

    def files(self) -> dict[str, Path]:
        """``{role: path}`` of the files read."""
        out = {}
        if self.as_built is not None:
            out[AS_BUILT_ROLE] = Path(self.as_built.path)
        if self.scan is not None and self.scan.source:
            out[SCAN_ROLE] = Path(self.scan.source)
        return out

    def to_json(self) -> dict[str, Any]:
        """``result.json``'s ``references``: what distances went to and which values were used."""
        return {"distances": _NOMINAL if self.scan is None else
                "the reference scan (registered to the nominal part) in place of the printed part",
                "as_built": None if self.as_built is None else self.as_built.to_json(),
                "scan": None if self.scan is None else self.scan.to_json(),
                "marker_corners": "nominal" if self.marker_corners is None else "as-built sticker offsets"}


_SCANS: weakref.WeakKeyDictionary[Bundle, dict[str, tuple[ScanReference, ReferenceSurfaces]]] = \
    weakref.WeakKeyDictionary()


def _registered_scan(path: Path, bundle: Bundle, options: EvaluateOptions,
                     limits: Limits) -> tuple[ScanReference, ReferenceSurfaces]:
    """The scan registered to the bundle and its surfaces, kept per bundle and file content."""
    if not path.is_file():
        raise DepthfixError(f"reference scan {path} not found", hint="--reference takes an .stl or .ply mesh")
    key = sha256_file(path)
    kept = _SCANS.setdefault(bundle, {})
    if key not in kept:
        if len(kept) >= 4:
            kept.clear()
        scan = register_scan(read_scan(path, limits), bundle, seed=_SCAN_SEED, source=path,
                             tolerances=options.tolerances)
        mesh, labels = scan.reference_mesh(bundle)
        kept[key] = (scan, ReferenceSurfaces(mesh, labels))
    return kept[key]


def load_references(bundle: Bundle, options: EvaluateOptions, limits: Limits = DEFAULT_LIMITS) -> References:
    """Read the as-built file and register the scan that apply to ``bundle``.

    Parameters
    ----------
    bundle : Bundle
    options : EvaluateOptions
        ``as_built``, ``reference`` and ``tolerances`` (``scan_max_residual_mm``).
    limits : Limits
        File sizes and triangle counts.

    Returns
    -------
    refs : References
        What the bundle's evaluations measure against.

    Raises
    ------
    DepthfixError
        An unreadable or malformed as-built file, one naming features or
        markers the bundle lacks (naming those it has), or a scan that cannot
        be read or does not register (giving its residual). Entries for other
        fixtures are left alone (:func:`check_reference_options` refuses
        those that apply to no fixture at all).
    """
    as_built_path, scan_path = reference_paths(options, bundle.name)
    as_built = read_as_built(as_built_path, bundle, limits) if as_built_path is not None else None
    if scan_path is None:
        return References(bundle, as_built)
    scan, surfaces = _registered_scan(scan_path, bundle, options, limits)
    return References(bundle, as_built, scan, surfaces)
