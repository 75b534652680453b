"""Read a results folder: every ``result.json`` and ``error.json`` under it.

``depthfix evaluate-batch`` writes one folder per capture, at the capture's
path relative to the campaign root. The folder holds either

``result.json`` and ``errors.ply``
    a finished evaluation (schema ``depthfix.result/3``, or ``/2`` or ``/1``
    from an earlier depthfix: all are read, :data:`RESULT_SCHEMAS`; in those a
    sequence's headline is its temporal-median frame's, and it is read with
    its per-frame medians as the headline,
    :func:`~depthfix.evaluator.headline.upgrade_headline`); the batch adds
    the key ``campaign``: ``{groups, capture, layout}``, where ``groups``
    names the capture's camera (or other group fields), fixture and sample;
    a sequence's folder also holds ``temporal_sigma_um.png`` and ``temporal_sigma.png``;
``error.json``
    a failed one (schema ``depthfix.campaign-error/1``): the same
    ``campaign`` key, the input hashes and parameters, and ``error``:
    ``{kind, type, message, hint, problems}``.

A ``result.json`` written by ``depthfix evaluate --out`` has no ``campaign``
key; its groups are then read from its folder's path with the layout (default
``camera/fixture/sample``) and its fixture from the result itself.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from depthfix.atomic import MARKER_FILE
from depthfix.errors import DepthfixError
from depthfix.evaluator.headline import upgrade_headline
from depthfix.evaluator.sigmaimage import SIGMA_FILE, SIGMA_PICTURE
from depthfix.jsonio import read_object
from depthfix.progress import Bar, ProgressLike, progress_bar

__all__ = [
    "CAMPAIGN_KEY",
    "ERRORS_FILE",
    "ERROR_FILE",
    "ERROR_SCHEMA",
    "INDEX_FILE",
    "RESULT_FILE",
    "RESULT_SCHEMA",
    "RESULT_SCHEMAS",
    "SIGMA_FILE",
    "SIGMA_PICTURE",
    "Record",
    "check_result",
    "load_records",
    "printable",
    "read_json",
    "result_files",
]

RESULT_FILE = "result.json"
RESULT_SCHEMA = "depthfix.result/3"
"""The schema the evaluator writes (:data:`depthfix.evaluator.result.RESULT_SCHEMA`)."""
RESULT_SCHEMAS = ("depthfix.result/1", "depthfix.result/2", RESULT_SCHEMA)
"""The schemas read (:data:`depthfix.evaluator.result.READABLE_SCHEMAS`): ``/1`` lacks the metrology, which reads
as missing values."""
ERROR_FILE = "error.json"
ERRORS_FILE = "errors.ply"
ERROR_SCHEMA = "depthfix.campaign-error/1"
INDEX_FILE = "campaign.json"
CAMPAIGN_KEY = "campaign"
DEFAULT_LAYOUT = ("camera", "fixture", "sample")


@dataclass(frozen=True)
class Record:
    """One capture's outcome in a results folder.

    Attributes
    ----------
    folder : Path
        The capture's result folder.
    groups : mapping
        ``{field: value}``, always with ``fixture`` and ``sample`` (``""`` when
        the layout has no sample level) and the other group fields (``camera``...).
    status : str
        ``"ok"`` (``result.json``) or ``"failed"`` (``error.json``).
    data : dict
        The file's content.
    """

    folder: Path
    groups: Mapping[str, str]
    status: str
    data: dict[str, Any] = field(repr=False)

    @property
    def fixture(self) -> str:
        """The fixture's name."""
        return self.groups["fixture"]

    @property
    def sample(self) -> str:
        """The sample's name within its group."""
        return self.groups["sample"]

    @property
    def ok(self) -> bool:
        """The evaluation succeeded."""
        return self.status == "ok"

    @property
    def error_message(self) -> str:
        """The recorded error (failed records), one line."""
        err = self.data.get("error", {}) if not self.ok else {}
        return str(err.get("message", "")).splitlines()[0] if err.get("message") else ""

    @property
    def totals(self) -> dict[str, Any]:
        """``metrics.totals`` of a result (empty for a failure)."""
        return dict(self.data.get("metrics", {}).get("totals", {})) if self.ok else {}

    @property
    def features(self) -> list[dict[str, Any]]:
        """``metrics.features`` of a result (empty for a failure)."""
        return list(self.data.get("metrics", {}).get("features", [])) if self.ok else []

    @property
    def device(self) -> str:
        """The camera that made it, ``name serial`` (:func:`~depthfix.evaluator.provenance.device_label`), or ``""``.

        From ``result.json``'s ``device`` (schema ``/3``); an older result, a
        failure or a capture that named no camera give ``""``.
        """
        from depthfix.evaluator.provenance import device_label

        return device_label(self.data.get("device"))

    @property
    def preset(self) -> str:
        """The camera's depth preset from ``result.json``'s ``settings``, or ``""``."""
        settings = self.data.get("settings")
        value = settings.get("preset") if isinstance(settings, Mapping) else None
        return "" if value is None else str(value)


def printable(text: str) -> str:
    r"""``text`` with file-system names that are not valid UTF-8 shown as escapes, so it prints and encodes.

    A folder named with the byte 0xff reaches Python as the lone surrogate
    ``\udcff``; it is shown as ``\xff``.

    >>> print(printable("D415/\udcff/000"))
    D415/\xff/000
    """
    try:
        return text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
    except UnicodeEncodeError:  # a surrogate no file system made (from JSON)
        return text.encode("utf-8", "backslashreplace").decode("utf-8")


def _number_or_null(value: Any) -> bool:
    return value is None or (isinstance(value, int | float) and not isinstance(value, bool))


_FEATURE_TEXT_KEYS = ("label", "kind")
_FEATURE_OBJECT_KEYS = ("params", "fit", "dqt")


def check_result(data: Mapping[str, Any], path: Path) -> None:
    """Refuse a ``result.json`` whose metrics a comparison or report cannot use.

    ``metrics.totals`` must map names to numbers (or null), ``metrics.features``
    must be a list of objects, each with a ``label`` and numbers (or null)
    for its metrics, and ``params``, ``fit`` and ``dqt`` (schema ``/2``)
    objects when present.

    Raises
    ------
    DepthfixError
        Naming the file, the key and what it holds.
    """
    hint = "it was edited or written by another tool; re-run evaluate-batch with --force"
    metrics = data.get("metrics")
    if not isinstance(metrics, dict) or not isinstance(metrics.get("totals"), dict):
        raise DepthfixError(f"{path} lacks metrics.totals", hint=hint)
    bad = [k for k, v in metrics["totals"].items() if not _number_or_null(v)]
    if bad:
        raise DepthfixError(f"{path}: metrics.totals.{bad[0]} must be a number or null, not "
                            f"{metrics['totals'][bad[0]]!r}"[:300], hint=hint)
    features = metrics.get("features", [])
    if not isinstance(features, list):
        raise DepthfixError(f"{path}: metrics.features must be a list, not {type(features).__name__}", hint=hint)
    for i, f in enumerate(features):
        if not isinstance(f, dict) or not isinstance(f.get("label"), str | int) or isinstance(f.get("label"), bool):
            raise DepthfixError(f"{path}: metrics.features[{i}] must be an object with a label", hint=hint)
        if not isinstance(f.get("params", {}), dict) or not isinstance(f.get("kind", ""), str):
            raise DepthfixError(f"{path}: metrics.features[{i}] needs a text kind and an object of params", hint=hint)
        bad = [k for k in ("fit", "dqt") if not isinstance(f.get(k, {}), dict)]
        if bad:
            raise DepthfixError(f"{path}: metrics.features[{i}].{bad[0]} must be an object", hint=hint)
        bad = [k for k, v in f.items() if k not in (*_FEATURE_TEXT_KEYS, *_FEATURE_OBJECT_KEYS)
               and not _number_or_null(v)]
        if bad:
            raise DepthfixError(f"{path}: metrics.features[{i}].{bad[0]} must be a number or null, not "
                                f"{f[bad[0]]!r}"[:300], hint=hint)


def read_json(path: Path) -> dict[str, Any]:
    """Read a JSON object, raising :class:`DepthfixError` if it is unreadable."""
    try:
        return read_object(path, "result")
    except DepthfixError as exc:
        raise DepthfixError(exc.message, hint="it is not a result written by depthfix; delete it or re-run "
                                              "evaluate-batch") from None


def _walk(root: Path) -> Iterator[Path]:
    """Folders under ``root`` holding a result or an error, skipping hidden (temporary) folders."""
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        if RESULT_FILE in filenames or ERROR_FILE in filenames:
            yield Path(dirpath)


def _groups_from_path(root: Path, folder: Path, data: Mapping[str, Any], layout: Sequence[str]) -> dict[str, str]:
    rel = folder.relative_to(root).parts
    groups: dict[str, str] = {}
    if len(rel) == len(layout):
        groups = dict(zip(layout, rel, strict=True))
    elif rel:
        groups = {"sample": "/".join(rel)}
    if "fixture" in data:
        groups["fixture"] = str(data["fixture"])
    return groups


def load_records(root: str | Path, layout: Sequence[str] | None = None, *,
                 progress: ProgressLike = False) -> list[Record]:
    """Every result and failure under ``root``, in path order.

    Parameters
    ----------
    root : path
        A results folder written by ``depthfix evaluate-batch``, or a single
        result folder.
    layout : sequence of str, optional
        Group fields of the folder levels, for results without a ``campaign``
        key. Default: the ``layout`` of ``root/campaign.json`` if present,
        else ``camera, fixture, sample``.
    progress : bool or callable
        Report each result read (:mod:`depthfix.progress`).

    Returns
    -------
    list of Record

    Raises
    ------
    DepthfixError
        If ``root`` does not exist, holds no results, or holds an unreadable
        or foreign ``result.json`` / ``error.json``.
    """
    root = Path(root)
    if not root.is_dir():
        raise DepthfixError(f"results folder {root} not found",
                            hint="pass the --out folder of depthfix evaluate-batch")
    if layout is None:
        index = root / INDEX_FILE
        layout = tuple(read_json(index).get("layout", DEFAULT_LAYOUT)) if index.is_file() else DEFAULT_LAYOUT
    folders = list(_walk(root))
    with progress_bar(progress, len(folders), "read", "result") as bar:
        records = [_record(root, folder, layout, bar) for folder in folders]
    if not records:
        raise DepthfixError(f"no results found under {root}",
                            hint="run depthfix evaluate-batch ROOT --fixtures BUNDLES --out " + str(root))
    return records


def _record(root: Path, folder: Path, layout: Sequence[str], bar: Bar) -> Record:
    """The result or failure in ``folder``, checked; counted on ``bar``."""
    is_result = (folder / RESULT_FILE).is_file()
    path = folder / (RESULT_FILE if is_result else ERROR_FILE)
    data = read_json(path)
    schema = data.get("schema")
    expected = RESULT_SCHEMAS if is_result else (ERROR_SCHEMA,)
    if schema not in expected:
        raise DepthfixError(f"{path} has schema {schema!r}, expected {' or '.join(map(repr, expected))}",
                            hint="it was not written by this depthfix; re-run evaluate-batch")
    if is_result:
        check_result(data, path)
        data = upgrade_headline(data)  # an older sequence result: its per-frame medians are the headline
    camp = data.get(CAMPAIGN_KEY)
    if isinstance(camp, dict) and isinstance(camp.get("groups"), dict):
        groups = {str(k): str(v) for k, v in camp["groups"].items()}
    else:
        groups = _groups_from_path(root, folder, data, layout)
    groups.setdefault("fixture", str(data.get("fixture", "")))
    groups.setdefault("sample", "")
    if not groups["fixture"]:
        raise DepthfixError(f"{path} names no fixture", hint="re-run evaluate-batch")
    bar.update()
    return Record(folder=folder, groups=groups, status="ok" if is_result else "failed", data=data)


def result_files(results: Path, records: Sequence[Record]) -> list[Path]:
    """The files of a results folder that hold its results: the inputs of a comparison or a campaign report.

    Every record folder's ``result.json``, ``error.json``, ``errors.ply``,
    ``temporal_sigma_um.png``, ``temporal_sigma.png`` and output marker, and the folder's
    ``campaign.json``: nothing is written over them.
    """
    names = (RESULT_FILE, ERROR_FILE, ERRORS_FILE, SIGMA_FILE, SIGMA_PICTURE, MARKER_FILE)
    return [results / INDEX_FILE, *(r.folder / n for r in records for n in names)]
