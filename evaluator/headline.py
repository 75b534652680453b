"""A sequence's headline: what one frame gives, the median over its frames.

A sequence (:mod:`depthfix.evaluator.sequences`) is evaluated frame by
frame, and its temporal-median frame in full. The temporal-median frame
keeps a frame's spatial and systematic error and drops most of its temporal
noise, so its figures fall as frames are added: a longer recording would
read as a better camera. They are reported as ``metrics.systematic``, the
systematic error left once temporal noise is averaged away, and the
headline is what one frame gives (:func:`sequence_headline`):

- ``metrics.totals``, ``metrics.features``, ``metrics.other``,
  ``metrics.dqt`` and ``metrics.absolute`` hold each figure's median over
  the frames evaluated (``metrics.per_frame``'s ``median``, from
  :func:`~depthfix.evaluator.metrology.temporal.summarize`; counts rounded to
  integers);
- each frame's features are fitted too (:func:`frame_metrics`), so
  ``features[i].fit`` holds each fit figure's median over the frames and
  ``metrics.spacing_max_abs_error_mm`` the median of each frame's largest
  sphere-spacing error;
- an absolute, DQT or fit figure the temporal-median frame withholds (null)
  stays null; entries that are not numbers (notes, units, statuses, a
  plane's normal, the references) are the temporal-median frame's; what a
  fit measured (``fit.measured``), the sphere pairs (``metrics.spacing``)
  and the smallest feature resolved (``metrics.resolved``) are in
  ``metrics.systematic`` alone.

A result of schema ``/2`` or ``/1`` is read with the same headline
(:func:`upgrade_headline`) by ``compare`` and ``report``, so results of
different depthfix versions compare alike.

>>> medians_over_frames([{"rmse_mm": 0.42, "points": 10}, {"rmse_mm": 0.44, "points": 13}],
...                     {"rmse_mm": 0.17, "points": 12, "notes": []})
{'rmse_mm': 0.43, 'points': 12, 'notes': []}
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the module is light: compare and report read old results through it
    from depthfix.bundle import Bundle
    from depthfix.evaluator.engine import FrameStages
    from depthfix.evaluator.options import EvaluateOptions
    from depthfix.evaluator.references.loading import References

__all__ = ["OLD_SCHEMAS", "frame_metrics", "medians_over_frames", "metrology_figures", "sequence_headline",
           "upgrade_headline"]


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def medians_over_frames(frames: Sequence[Mapping[str, Any]], template: Mapping[str, Any],
                        keep_null: bool = False) -> dict[str, Any]:
    """``template`` with each number replaced by its median over ``frames`` (``temporal.summarize``).

    Parameters
    ----------
    frames : sequence of mapping
        One ``{name: value}`` per frame.
    template : mapping
        The temporal-median frame's object: its keys, and what is not a number.
    keep_null : bool
        A null of the template (a figure withheld) stays null; otherwise
        it is the frames' median too (a group without points in the
        temporal-median frame).

    Returns
    -------
    dict
        An integer of the template (a count) becomes the rounded median.
    """
    from depthfix.evaluator.metrology.temporal import summarize

    out: dict[str, Any] = {}
    for key, value in template.items():
        if not (_is_number(value) or (value is None and not keep_null)):
            out[key] = value
            continue
        m = summarize(row.get(key) for row in frames)["median"]
        out[key] = None if m is None else (round(m) if isinstance(value, int) else m)
    return out


def frame_metrics(stages: FrameStages, bundle: Bundle, refs: References, options: EvaluateOptions) -> dict[str, Any]:
    """One frame's figures: ``totals``, ``features`` (by label, with the ``fit``'s numbers), ``other``, ``spacing``.

    Parameters
    ----------
    stages : FrameStages
        The frame's shape stages.
    bundle : Bundle
    refs : References
        As-built values for the fits.
    options : EvaluateOptions
        The inlier tolerance and the tolerances of the fits.
    """
    from depthfix.evaluator.metrology.featurefits import fit_features

    m = stages.metrics.to_json()
    fits = fit_features(stages.crop.points_mm, stages.distances, bundle, tolerance_mm=options.t_mm,
                        as_built=refs.as_built, expected_per_label=stages.expected_per_label,
                        camera_mm=stages.registration.pose.camera_center_mm, tolerances=options.tolerances)
    feats = {}
    for f in m["features"]:
        entry = {k: v for k, v in f.items() if k not in ("label", "kind", "params", "face_label")}
        fit = fits.fits.get(f["label"])
        if fit is not None:
            entry["fit"] = {k: v for k, v in fit.to_json().items() if _is_number(v) or v is None}
        feats[f["label"]] = entry
    return {"totals": m["totals"], "features": feats, "other": m["other"],
            "spacing": {"spacing_max_abs_error_mm": fits.spacing_max_abs_error_mm}}


def metrology_figures(metrics: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """One frame's metrology figures, flat, each named by its path in ``metrics`` (what ``live`` summarises).

    Parameters
    ----------
    metrics : mapping
        ``result.json``'s ``metrics`` of one frame.

    Returns
    -------
    capture : dict
        ``absolute.<figure>``, ``dqt.<region>.<figure>`` and
        ``spacing_max_abs_error_mm``: the numbers (and nulls: withheld) of
        ``metrics.absolute`` and ``metrics.dqt``; notes, statuses and the
        pose are left out.
    features : dict
        ``{label: {"fit.<figure>": value, "dqt.<figure>": value}}``.

    Both are empty for a frame evaluated without the metrology stage.

    Examples
    --------
    >>> metrology_figures({"absolute": {"bias_mm": 0.4, "notes": []}, "dqt": {"backplate": {"fill_rate_pct": 99.0}},
    ...                    "features": [{"label": "s1", "fit": {"size_error_mm": 0.1, "status": "ok"}}]})
    ({'absolute.bias_mm': 0.4, 'dqt.backplate.fill_rate_pct': 99.0}, {'s1': {'fit.size_error_mm': 0.1}})
    """
    def numbers(prefix: str, obj: Any) -> dict[str, Any]:
        if not isinstance(obj, Mapping):
            return {}
        return {f"{prefix}.{k}": v for k, v in obj.items() if _is_number(v) or v is None}

    capture = numbers("absolute", metrics.get("absolute"))
    dqt = metrics.get("dqt")
    for region, obj in (dqt.items() if isinstance(dqt, Mapping) else ()):
        capture.update(numbers(f"dqt.{region}", obj))
    if "spacing_max_abs_error_mm" in metrics:
        capture["spacing_max_abs_error_mm"] = metrics["spacing_max_abs_error_mm"]
    features = {str(f["label"]): {**numbers("fit", f.get("fit")), **numbers("dqt", f.get("dqt"))}
                for f in metrics.get("features", []) if isinstance(f, Mapping) and ("fit" in f or "dqt" in f)}
    return capture, features


def sequence_headline(frames: Sequence[Mapping[str, Any]], systematic: Mapping[str, Any],
                      per_frame: Mapping[str, Any], temporal: Mapping[str, Any]) -> dict[str, Any]:
    """``result.json``'s ``metrics`` of a sequence (see the module docstring).

    Parameters
    ----------
    frames : sequence of mapping
        Each evaluated frame's figures (:func:`frame_metrics`, with ``dqt``
        and ``absolute`` by region under the sequence's colour pose).
    systematic : mapping
        The temporal-median frame's ``metrics``.
    per_frame : mapping
        ``metrics.per_frame``.
    temporal : mapping
        ``metrics.temporal``.

    Returns
    -------
    dict
        ``totals``, ``features``, ``other``, ``dqt``, ``absolute``,
        ``spacing_max_abs_error_mm``: the medians over the frames;
        ``systematic``, ``temporal`` and ``per_frame``.
    """
    def frames_of(section: str, key: str | None = None) -> list[Mapping[str, Any]]:
        rows = [f.get(section, {}) for f in frames]
        return [r.get(key, {}) if key is not None else r for r in rows]

    features = []
    for f in (f for f in systematic.get("features", []) if isinstance(f, Mapping)):
        lab = str(f["label"])
        rows = frames_of("features", lab)
        entry = medians_over_frames(rows, {k: v for k, v in f.items() if k not in ("fit", "dqt")})
        if isinstance(f.get("fit"), Mapping):  # each frame's fit; what it measured is the median frame's alone
            entry["fit"] = medians_over_frames([r.get("fit", {}) for r in rows],
                                               {k: v for k, v in f["fit"].items() if k != "measured"}, keep_null=True)
        if isinstance(f.get("dqt"), Mapping):  # a plate: its DQT figures frame by frame
            entry["dqt"] = medians_over_frames(frames_of("dqt", lab), f["dqt"], keep_null=True)
        features.append(entry)
    dqt = systematic.get("dqt") if isinstance(systematic.get("dqt"), Mapping) else {}
    absolute = systematic.get("absolute") if isinstance(systematic.get("absolute"), Mapping) else {}
    spacing = medians_over_frames(frames_of("spacing"), {"spacing_max_abs_error_mm":
                                                         systematic.get("spacing_max_abs_error_mm")}, keep_null=True)
    return {"totals": medians_over_frames(frames_of("totals"), systematic["totals"]), "features": features,
            **spacing, "other": medians_over_frames(frames_of("other"), systematic.get("other", {})),
            "dqt": {r: medians_over_frames(frames_of("dqt", r), obj, keep_null=True) for r, obj in dqt.items()
                    if isinstance(obj, Mapping)},
            "absolute": medians_over_frames(frames_of("absolute"), absolute, keep_null=True),
            "systematic": dict(systematic), "temporal": dict(temporal), "per_frame": dict(per_frame)}


OLD_SCHEMAS = ("depthfix.result/1", "depthfix.result/2")
"""Schemas whose sequence headline was the temporal-median frame's."""


def upgrade_headline(data: Mapping[str, Any]) -> dict[str, Any]:
    """A ``result.json`` of an older schema, its sequence headline read as schema ``/3`` reads it.

    In ``/2`` a sequence's ``metrics.totals`` and ``features`` were its
    temporal-median frame's; its ``metrics.per_frame`` already held each
    figure's median over the frames. Those medians become the headline (a
    figure ``per_frame`` lacks is null, never the median frame's), the old
    metrics become ``metrics.systematic``, and ``headline_from`` records the
    change. Anything else (a single frame, a ``/3`` result, a sequence
    without per-frame figures) is returned as it is.

    Parameters
    ----------
    data : mapping
        A ``result.json``'s content.

    Returns
    -------
    dict

    Examples
    --------
    >>> old = {"schema": "depthfix.result/2", "sequence": {"frames": 2}, "metrics": {
    ...     "totals": {"rmse_mm": 0.17}, "features": [{"label": "c", "kind": "cylinder", "rmse_mm": 0.2}],
    ...     "per_frame": {"totals": {"rmse_mm": {"median": 0.43}}, "features": {"c": {"rmse_mm": {"median": 0.5}}}}}}
    >>> new = upgrade_headline(old)["metrics"]
    >>> new["totals"], new["features"], new["systematic"]["totals"]
    ({'rmse_mm': 0.43}, [{'label': 'c', 'kind': 'cylinder', 'rmse_mm': 0.5}], {'rmse_mm': 0.17})
    """
    out = dict(data)
    metrics = data.get("metrics")
    if data.get("schema") not in OLD_SCHEMAS or not isinstance(data.get("sequence"), Mapping) \
            or not isinstance(metrics, Mapping) or not isinstance(metrics.get("per_frame"), Mapping):
        return out
    pf = metrics["per_frame"]

    def medians(summary: Any, template: Mapping[str, Any]) -> dict[str, Any]:
        summary = summary if isinstance(summary, Mapping) else {}
        return {k: (summary[k].get("median") if isinstance(summary.get(k), Mapping) else None)
                if _is_number(v) or v is None else v for k, v in template.items()}

    pf_features = pf.get("features") if isinstance(pf.get("features"), Mapping) else {}
    features = [medians(pf_features.get(str(f.get("label"))), {k: v for k, v in f.items() if k not in ("fit", "dqt")})
                for f in metrics.get("features", []) if isinstance(f, Mapping)]
    systematic = {k: v for k, v in metrics.items() if k not in ("temporal", "per_frame")}
    pf_dqt = pf.get("dqt") if isinstance(pf.get("dqt"), Mapping) else {}
    dqt = metrics.get("dqt") if isinstance(metrics.get("dqt"), Mapping) else {}
    absolute = metrics.get("absolute") if isinstance(metrics.get("absolute"), Mapping) else {}
    out["metrics"] = {**metrics, "totals": medians(pf.get("totals"), metrics.get("totals", {})), "features": features,
                      "other": {}, "systematic": systematic, "absolute": medians(pf.get("absolute"), absolute),
                      "dqt": {r: medians(pf_dqt.get(r), obj) for r, obj in dqt.items() if isinstance(obj, Mapping)}}
    for section in ("spacing", "spacing_max_abs_error_mm", "resolved"):
        out["metrics"].pop(section, None)  # the median frame's fits: in systematic alone
    out["headline_from"] = f"{data['schema']}: metrics.per_frame's medians (the file's headline is metrics.systematic)"
    return out
