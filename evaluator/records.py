"""A result's figures by their metric names, and as flat records (one row per feature and per frame).

The names are those of the metric registry (:mod:`depthfix.evaluator.catalog`, the README's metric
table): :func:`figure` reads each where the registry says it lives in ``result.json``, so
``per_frame.rmse_mm`` is ``metrics.per_frame.totals.rmse_mm.median``. :func:`records` gives a list of
dicts with the same keys in every row, which ``pandas.DataFrame`` or ``csv.DictWriter`` take as they are.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

from depthfix.errors import DepthfixError
from depthfix.evaluator.catalog import METRICS, metric, value_of

if TYPE_CHECKING:
    from depthfix.evaluator.result import Result

__all__ = ["FRAME_KEYS", "ROW_KEYS", "figure", "records"]

ROW_KEYS = ("level", "frame", "frame_name", "timestamp_s", "label", "kind", "status")
"""The columns that say what a row is; ``level`` is ``feature``, ``frame`` or ``frame_feature``."""

FRAME_KEYS = ("registration_rms_mm", "motion_mm", "pose_error_mm")
"""A frame row's registration columns (``sequence.series``), after the metric columns."""


def figure(data: Mapping[str, Any], name: str, *, feature: str | None = None,
           pair: tuple[str, str] | None = None) -> float | None:
    """A figure of a ``result.json`` by its metric name, where the registry says it lives.

    Parameters
    ----------
    data : mapping
        The ``result.json`` content (``Result.data``).
    name : str
        A metric name of the registry (``rmse_mm``, ``per_frame.rmse_mm``, ``fit.size_error_mm``).
    feature : str, optional
        A feature label: that feature's value.
    pair : (str, str), optional
        Two sphere labels: that pair's spacing value.

    Returns
    -------
    float or None
        None where the result withholds the figure (it is null) or lacks it (a temporal
        figure of a single frame, a sphere figure of cylinders).

    Raises
    ------
    DepthfixError
        An unknown name (listing the known ones), or a per-feature (per-pair) figure asked
        for without ``feature`` (``pair``), naming the labels there are.
    """
    m = metric(name)
    if feature is None and pair is None and m.capture_path is None:
        if m.feature_path is not None:
            labels = [str(f.get("label")) for f in data.get("metrics", {}).get("features", [])]
            raise DepthfixError(f"{name} is a figure of each feature: give feature=LABEL",
                                hint="labels of this result: " + (", ".join(labels) or "none"))
        raise DepthfixError(f"{name} is a figure of each pair of spheres: give pair=(LABEL, LABEL)")
    return value_of(data, name, feature=feature, pair=pair)


_FEATURE_METRICS = tuple(m for m in METRICS if m.feature_path is not None)
_COLUMNS = (*ROW_KEYS, *(m.name for m in _FEATURE_METRICS), *FRAME_KEYS)


def _row(**values: Any) -> dict[str, Any]:
    row = dict.fromkeys(_COLUMNS)
    row.update(values)
    return row


def _cell(unit: str, value: float | None) -> float | int | None:
    """A record's cell: counts as int, so that a table's count columns are integers."""
    return int(value) if unit == "count" and value is not None and value.is_integer() else value


def _feature_values(entry: Mapping[str, Any]) -> dict[str, float | int | None]:
    """Every per-feature metric of one feature entry (``metrics.features[i]``, or a frame's), by name."""
    one = {"metrics": {"features": [{**entry, "label": "_"}]}}
    return {m.name: _cell(m.unit, value_of(one, m.name, feature="_")) for m in _FEATURE_METRICS}


def _frame_rows(result: Result, kinds: Mapping[str, str]) -> list[dict[str, Any]]:
    """A sequence's rows: each frame's totals, then each of its features."""
    assert result.sequence is not None
    rows: list[dict[str, Any]] = []
    series = {s["index"]: s for s in result.data.get("sequence", {}).get("series", [])}
    for f in result.sequence.frames:
        ids = {"frame": f.index, "frame_name": f.name, "timestamp_s": f.timestamp_s,
               "status": "ok" if f.ok else "failed"}
        totals = {m.name: _cell(m.unit, value_of({"metrics": f.metrics}, m.name))
                  for m in _FEATURE_METRICS if m.capture_path}
        s = series.get(f.index, {})
        rows.append(_row(level="frame", **ids, **totals, **{k: s.get(k) for k in FRAME_KEYS}))
        for label, entry in f.metrics.get("features", {}).items():
            rows.append(_row(level="frame_feature", **ids, label=label, kind=kinds.get(label),
                             **_feature_values(entry)))
    return rows


def records(result: Result, levels: Sequence[str] = ("feature", "frame", "frame_feature")) -> list[dict[str, Any]]:
    """The result as flat rows, every row with the same keys (``pandas.DataFrame(records(r))``).

    Parameters
    ----------
    result : Result
    levels : sequence of str
        Which rows: ``feature`` (one per feature: the figures of ``metrics.features``, for a
        sequence each one's median over the frames), ``frame`` (a sequence: one per frame, its
        totals and registration) and ``frame_feature`` (a sequence: each feature in each frame).

    Returns
    -------
    list of dict
        Keys: :data:`ROW_KEYS`, then every per-feature metric name of the registry
        (``rmse_mm``, ``fit.size_error_mm``...), then :data:`FRAME_KEYS`; None where a row has
        no such figure. Frame columns are None on feature rows and the reverse.
    """
    unknown = set(levels) - {"feature", "frame", "frame_feature"}
    if unknown:
        raise DepthfixError(f"unknown record level(s) {sorted(unknown)}", hint="feature, frame or frame_feature")
    features = result.data["metrics"].get("features", [])
    kinds = {str(f.get("label")): f.get("kind") for f in features}
    rows = [_row(level="feature", label=f.get("label"), kind=f.get("kind"), status="ok", **_feature_values(f))
            for f in features] if "feature" in levels else []
    if result.sequence is not None and {"frame", "frame_feature"} & set(levels):
        rows += [r for r in _frame_rows(result, kinds) if r["level"] in levels]
    return rows
