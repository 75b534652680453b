"""An evaluation's outcome, :class:`Result`, and how it is written (``result.json``, ``errors.ply``).

The result keeps every stage's typed outcome at full precision;
:meth:`Result.to_json` turns it into the ``result.json`` content (schema
``depthfix.result/3``), rounding only there, and :func:`write_result` writes
it with ``errors.ply`` into a new folder, atomically.

Schema ``/3`` changes what a sequence's headline is: ``metrics.totals``,
``metrics.features`` (their fits included; and ``other``, ``dqt``,
``absolute``) hold each figure's median over the frames evaluated, what one
frame gives (:mod:`depthfix.evaluator.headline`); the temporal-median
frame's full metrics move to ``metrics.systematic``, and
``metrics.per_frame.features`` becomes a list with labels, like
``metrics.features`` (:mod:`depthfix.evaluator.sequences`). A single frame's
result reads as in ``/2``. Every result adds ``device`` (``name``,
``serial``, ``firmware``, ``sdk``) and ``settings`` (``resolution``, ``fps``,
``preset``, ``options``, ``filters``, ``alignment``, ``streams``), from the
capture's ``capture.json`` or, for a simulated capture, its ``truth.json``
(:mod:`depthfix.evaluator.provenance`); null where nothing says.

Schema ``/2`` adds to ``/1`` (whose keys it keeps, so readers of ``/1`` read
it): ``metrics.absolute``, ``metrics.dqt``, ``metrics.spacing``,
``metrics.spacing_max_abs_error_mm``, ``metrics.resolved``, each feature's
``fit`` (and a plate's ``dqt``), ``references`` and ``metric_definitions``
(the registry's entry for every metric the file holds); for a whole sequence
``metrics.temporal``, ``metrics.per_frame`` and ``sequence``. Readers accept
all three (:data:`READABLE_SCHEMAS`); in a ``/2`` or ``/1`` sequence result the
headline is still the temporal-median frame's.

>>> from depthfix.evaluator import evaluate
>>> result = evaluate(capture_path, bundle_path)
>>> result.measurements.totals.errors.rmse_mm < 0.03, result.registration.markers_used
(True, (231, 123, 114, 141))
>>> data = result.to_json()
>>> data["schema"], sorted(data["inputs"])
('depthfix.result/3', ['color.png', 'depth.png', 'fixture.json', 'intrinsics.json', 'truth.json'])
>>> write_result(result, "eval").name
'eval'
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from depthfix import __version__
from depthfix.atomic import atomic_directory, atomic_write_json
from depthfix.evaluator.cropping import Crop
from depthfix.evaluator.errorsply import write_errors_ply
from depthfix.evaluator.matching import PatternCheck
from depthfix.evaluator.metrics import Metrics
from depthfix.evaluator.options import EvaluateOptions
from depthfix.evaluator.references.distance import Distances
from depthfix.evaluator.registration import RegistrationResult
from depthfix.images import write_png
from depthfix.jsonio import plain
from depthfix.pose import Pose

if TYPE_CHECKING:
    from depthfix.evaluator.metrology.resolution import Resolution
    from depthfix.evaluator.metrology.stage import Metrology
    from depthfix.evaluator.references.loading import References
    from depthfix.evaluator.sequences import SequenceEvaluation
    from depthfix.evaluator.tracking import TrackingStep

__all__ = ["ERRORS_FILE", "READABLE_SCHEMAS", "RESULT_FILE", "RESULT_SCHEMA", "Result", "input_paths",
           "write_result"]

RESULT_SCHEMA = "depthfix.result/3"
READABLE_SCHEMAS = ("depthfix.result/1", "depthfix.result/2", RESULT_SCHEMA)
"""The ``result.json`` schemas that ``compare``, ``report`` and the batch read (``/1`` lacks the metrology; in
``/1`` and ``/2`` a sequence's headline is its temporal-median frame's)."""
RESULT_FILE = "result.json"
ERRORS_FILE = "errors.ply"


_JSON_DIGITS = 9


def _round(x: float, digits: int) -> float | None:
    return round(float(x), digits) if np.isfinite(x) else None


def _definitions(data: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """The registry's definition of every metric that has a value in ``data`` (capture, feature or pair level)."""
    from depthfix.evaluator import catalog

    features = [f.get("label") for f in data["metrics"].get("features", [])]
    pairs = [tuple(e.get("features", ())) for e in data["metrics"].get("spacing", []) or []]
    names = [m.name for m in catalog.METRICS
             if catalog.value_of(data, m.name) is not None
             or any(catalog.value_of(data, m.name, feature=f) is not None for f in features if m.feature_path)
             or any(catalog.value_of(data, m.name, pair=p) is not None for p in pairs if m.pair_path)]
    return catalog.describe(names)


@dataclass(frozen=True, eq=False)
class Result:
    """An evaluation's outcome: each stage's typed result, at full precision.

    The one result of every evaluation of a frame
    (:class:`~depthfix.evaluator.engine.FrameEvaluator`): ``depthfix
    evaluate``'s, a batch item's, a sequence's and each frame of ``depthfix
    live``.

    Attributes
    ----------
    fixture : str
        The bundle's name.
    inputs : dict
        ``{role: {path, sha256}}`` of every input file.
    options : EvaluateOptions
    registration : RegistrationResult
        Markers, 3D corners, pose and their diagnostics.
    crop : Crop
        The cropped, registered cloud (``crop.points_mm``: fixture frame, mm).
    distances : Distances
        Signed distances of the cropped points to the reference mesh.
    measurements : Metrics
        The metrics, in total and per feature.
    pattern_check : PatternCheck
        Whether the capture looks like the bundle's pattern.
    notes : tuple of str
        What the evaluation chose or noticed on the user's behalf.
    truth : Pose or None
        The capture's true pose (synthetic captures).
    timings_s : dict
        Seconds per stage (not written).
    references : References or None
        What the evaluation measured against (nominal, as built, a scan).
    metrology : Metrology or None
        Colour-only pose, absolute accuracy, DQT plane metrics and feature fits.
    sequence : SequenceEvaluation or None
        For a whole sequence: the per-frame results and the temporal noise;
        every other field is then that of the temporal-median frame (in
        ``result.json``: ``metrics.systematic``), while ``metrics.totals``
        and ``metrics.features`` (:attr:`totals`, :attr:`metrics`) are the
        medians over the frames.
    device : dict or None
        ``{name, serial, firmware, sdk}`` of the camera, where the capture says.
    settings : dict or None
        ``{resolution, fps, preset, options, filters, alignment, streams}``.
    version : str
        depthfix's version.
    tracking : TrackingStep or None
        The markers and whether the whole frame was searched for them.
    expected_uv : (k, 2) int or None, px
        The pixels whose ray from the registered camera hits the reference
        mesh inside the crop box (:func:`~depthfix.evaluator.metrics.expected_pixels`):
        the pattern as this frame's pose sees it.
    cpu_s : dict
        CPU seconds of the evaluating thread per stage (not written).
    resolution : Resolution or None
        A Siemens star's depth MTF when the metrology stage did not run
        (``depthfix live`` without ``--metrology``; otherwise it is the
        metrology's).
    """

    fixture: str
    inputs: Mapping[str, Mapping[str, str]]
    options: EvaluateOptions
    registration: RegistrationResult
    crop: Crop = field(repr=False)
    distances: Distances = field(repr=False)
    measurements: Metrics = field(repr=False)
    pattern_check: PatternCheck
    notes: tuple[str, ...] = ()
    truth: Pose | None = None
    timings_s: dict[str, float] = field(default_factory=dict, repr=False)
    references: References | None = field(default=None, repr=False)
    metrology: Metrology | None = field(default=None, repr=False)
    sequence: SequenceEvaluation | None = field(default=None, repr=False)
    device: Mapping[str, Any] | None = None
    settings: Mapping[str, Any] | None = field(default=None, repr=False)
    version: str = __version__
    tracking: TrackingStep | None = field(default=None, repr=False)
    expected_uv: np.ndarray | None = field(default=None, repr=False)
    cpu_s: dict[str, float] = field(default_factory=dict, repr=False)
    resolution: Resolution | None = field(default=None, repr=False)

    @property
    def pose(self) -> Pose:
        """The registration: fixture to camera."""
        return self.registration.pose

    @property
    def points_mm(self) -> np.ndarray:
        """(n, 3) float, mm: the cropped, registered points, fixture frame."""
        return self.crop.points_mm

    @property
    def signed_mm(self) -> np.ndarray:
        """(n,) float, mm: their signed errors (+ in front of the surface)."""
        return self.distances.signed_mm

    @property
    def labels(self) -> np.ndarray:
        """(n,) int: the face label of each point's closest face."""
        return self.distances.label

    @property
    def pose_error(self) -> tuple[float, float] | None:
        """Translation (mm) and rotation (degrees) from the true pose, when there is one."""
        return None if self.truth is None else self.pose.error_to(self.truth)

    def portable(self) -> Result:
        """A copy to send to another process (:mod:`depthfix.live.pool`'s workers): the same figures and points.

        It leaves out what cannot or need not travel: the references (they
        hold the bundle and its ray-casting structures, which every process
        loads itself; :meth:`to_json` then has no ``references``) and the
        metrology's rendered mesh depth and faces (15 MB for a 1280 x 720
        frame).
        """
        metrology = replace(self.metrology, rendered=None) if self.metrology is not None else None
        return replace(self, references=None, metrology=metrology)

    def _metrics_json(self) -> dict[str, Any]:
        """``metrics``: the shape metrics, each feature's fit (and DQT), the metrology; a sequence's headline."""
        metrics = self.measurements.to_json()
        if self.metrology is not None:
            for f in metrics["features"]:
                f.update(plain(self.metrology.feature_json(f["label"]), _JSON_DIGITS))
            metrics.update(plain(self.metrology.capture_json(), _JSON_DIGITS))
        elif self.resolution is not None:
            metrics["resolution"] = plain(self.resolution.to_json(), _JSON_DIGITS)
        if self.sequence is not None:
            return plain(self.sequence.headline_json(metrics), _JSON_DIGITS)
        return metrics

    def to_json(self) -> dict[str, Any]:
        """The ``result.json`` content (schema ``depthfix.result/3``), rounded for reading."""
        crop = self.crop
        data: dict[str, Any] = {
            "schema": RESULT_SCHEMA,
            "depthfix_version": self.version,
            "fixture": self.fixture,
            "device": dict(self.device) if self.device is not None else None,
            "settings": plain(dict(self.settings), _JSON_DIGITS) if self.settings is not None else None,
            "inputs": {k: dict(v) for k, v in self.inputs.items()},
            "parameters": self.options.to_json(),
            "notes": list(self.notes),
            "registration": self.registration.to_json(),
            "crop": {"box_mm": crop.box.to_json(), "candidates": crop.candidates, "points": len(crop.points_mm),
                     "rect_px": None if crop.rect is None else list(crop.rect)},
            "metrics": self._metrics_json(),
            "pattern_check": self.pattern_check.to_json(),
            "units": {"length": "mm", ERRORS_FILE: "mm, fixture frame"},
        }
        if self.references is not None:
            data["references"] = self.references.to_json()
        if self.sequence is not None:
            data["sequence"] = plain(self.sequence.to_json(), _JSON_DIGITS)
        if self.truth is not None:
            dt, dr = self.pose.error_to(self.truth)
            data["truth"] = {"pose_error_mm": _round(dt, 6), "pose_error_deg": _round(dr, 8),
                             "pose": self.truth.to_json()}
        data["metric_definitions"] = _definitions(data)
        return data

    @cached_property
    def data(self) -> dict[str, Any]:
        """The ``result.json`` content, made by :meth:`to_json` on first use and kept.

        :func:`write_result` writes this dict, so a caller may add top-level
        keys before writing (the batch adds ``campaign``).
        """
        return self.to_json()

    @cached_property
    def metrics(self) -> dict[str, Any]:
        """``result.json``'s ``metrics``: ``totals``, ``features``, ``other`` (a sequence: medians over frames).

        Made on first use and kept, without the rest of :attr:`data`.
        """
        return self._metrics_json()

    @property
    def totals(self) -> dict[str, Any]:
        """``result.json``'s metrics over every cropped point (a sequence: each one's median over its frames)."""
        return self.metrics["totals"]

    def registration_json(self) -> dict[str, Any]:
        """The registration in brief, as a ``live.jsonl`` line holds it.

        ``method``, ``rms_mm``, ``reprojection_rms_px``, ``markers_used``,
        ``markers_missing``; rounded as ``result.json``.
        """
        reg = self.registration
        return plain({"method": reg.method, "rms_mm": reg.rms_mm, "reprojection_rms_px": reg.reprojection_rms_px,
                      "markers_used": list(reg.markers_used), "markers_missing": list(reg.detection.missing_ids)},
                     _JSON_DIGITS)

    def figure(self, name: str, *, feature: str | None = None, pair: tuple[str, str] | None = None) -> float | None:
        """A figure by its name in the metric table (``rmse_mm``, ``per_frame.rmse_mm``, ``fit.size_error_mm``).

        See :func:`depthfix.evaluator.records.figure`; ``result["rmse_mm"]`` is ``result.figure("rmse_mm")``.
        """
        from depthfix.evaluator.records import figure

        return figure(self.data, name, feature=feature, pair=pair)

    def __getitem__(self, name: str) -> float | None:
        """``result[name]``: :meth:`figure` of the capture (KeyError for a name the metric table lacks)."""
        from depthfix.evaluator.catalog import metrics

        if name not in {m.name for m in metrics()}:
            raise KeyError(f"{name!r} is not in the metric table (depthfix.evaluator.catalog, docs/metrics.md)")
        return self.figure(name)

    def records(self, levels: Sequence[str] = ("feature", "frame", "frame_feature")) -> list[dict[str, Any]]:
        """Flat rows, one per feature and (a sequence) per frame: see :func:`depthfix.evaluator.records.records`."""
        from depthfix.evaluator.records import records

        return records(self, levels)


def write_result(result: Result, out_dir: str | Path, force: bool = False) -> Path:
    """Write ``result.json`` and ``errors.ply`` into a new folder, atomically.

    A sequence's folder also gets ``temporal_sigma_um.png`` (the per-pixel
    sigma, 16-bit µm) and ``temporal_sigma.png`` (its picture with a colour
    bar): :mod:`depthfix.evaluator.sigmaimage`.

    Parameters
    ----------
    result : Result
    out_dir : path
        The folder to create; never an input, nor inside an input's folder.
    force : bool
        Replace an existing depthfix output folder.

    Returns
    -------
    Path
        ``out_dir``.
    """
    from depthfix.evaluator.references.loading import AS_BUILT_ROLE, SCAN_ROLE

    out = Path(out_dir)
    recorded = {role: v["path"] for role, v in result.inputs.items() if isinstance(v, Mapping) and "path" in v}
    alone = [path for role, path in recorded.items() if role in (AS_BUILT_ROLE, SCAN_ROLE)]
    held = [path for role, path in recorded.items() if role not in (AS_BUILT_ROLE, SCAN_ROLE)]
    with atomic_directory(out, force=force, inputs=input_paths(held, alone), kind="result") as tmp:
        write_errors_ply(tmp / ERRORS_FILE, result.points_mm, result.signed_mm, result.labels)
        sigma = result.sequence.sigma_png() if result.sequence is not None else None
        if sigma is not None and result.sequence is not None and result.sequence.sigma_mm is not None:
            from depthfix.evaluator.sigmaimage import SIGMA_FILE, SIGMA_PICTURE, sigma_picture_png

            write_png(tmp / SIGMA_FILE, sigma)
            (tmp / SIGMA_PICTURE).write_bytes(sigma_picture_png(result.sequence.sigma_mm))
        atomic_write_json(tmp / RESULT_FILE, result.data)
    return out


def input_paths(files: Iterable[str | os.PathLike[str]],
                alone: Iterable[str | os.PathLike[str]] = ()) -> list[Path]:
    """The input files and the folders that hold them: what no output may be, hold or lie inside.

    Parameters
    ----------
    files : paths
        Files of a folder input (a capture's, a bundle's): the folder is an
        input too.
    alone : paths
        Files that are inputs by themselves (an as-built file, a reference
        scan): the folder a user keeps one in is not an input, so a result
        may be written beside it.

    Examples
    --------
    >>> [str(p) for p in input_paths(["cap/color.png", "cap/depth.png", "bundle/fixture.json"], ["caliper.toml"])]
    ['cap/color.png', 'cap/depth.png', 'bundle/fixture.json', 'caliper.toml', 'cap', 'bundle']
    """
    paths = [Path(p) for p in files]
    return [*paths, *(Path(p) for p in alone), *dict.fromkeys(p.parent for p in paths)]
