"""The Depth Quality Tool's measurement of a flat target, headless, for any camera (``depthfix plane``).

The RealSense Depth Quality Tool measures a wall in front of a camera: live,
on RealSense only, in its GUI. :func:`measure_plane` measures the same ROI of
a depthfix capture (colour optional: a folder with ``depth.png`` and
``intrinsics.json`` is enough), a sequence (``intrinsics.json`` and
``frames/NNNNNN/depth.png``) or, through
:func:`depthfix.sources.planes.measure_source_plane`, any recording depthfix
reads, and reports each figure twice:

- ``metrics.dqt``: the DQT's figures computed exactly
  (:func:`depthfix.evaluator.metrology.dqt.dqt_plane_metrics`, the code the fixture
  evaluation's ``metrics.dqt`` uses): double precision, the fitted plane's
  depth on the centre ray in closed form, the subpixel RMS in the stream's
  real units;
- ``metrics.dqt_tool``: what the tool prints for the same pixels
  (:mod:`depthfix.evaluator.metrology.dqttool`).

For a sequence each figure is the median over the frames (what one frame
gives), ``metrics.per_frame`` holds its median, p5 and p95, and the DQT's
temporal noise is added to both. The ROI follows the tool's convention,
``min <= u < max`` and ``min <= v < max``; by default it is the tool's, the
centred 40 % of each side (:func:`depthfix.evaluator.metrology.dqttool.tool_roi`).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from depthfix.bounds import check_int, check_number
from depthfix.camera import Intrinsics, load_intrinsics
from depthfix.capture import DEPTH_FILE, FRAMES_DIR, INTRINSICS_FILE
from depthfix.errors import DepthfixError, ParameterError
from depthfix.evaluator.metrology.dqt import dqt_plane_metrics, temporal_noise_pct
from depthfix.evaluator.metrology.dqttool import dqt_tool_figures, tool_roi, tool_temporal_noise_pct
from depthfix.images import read_image_file
from depthfix.tolerances import DEFAULT_TOLERANCES, Tolerances

__all__ = ["DQT_FIGURES", "PLANE_SCHEMA", "PlaneMeasurement", "measure_plane", "measure_plane_frames", "plane_roi"]

PLANE_SCHEMA = "depthfix.plane/1"
DQT_FIGURES = ("fill_rate_pct", "distance_mm", "angle_deg", "plane_fit_rms_mm", "plane_fit_rms_pct",
               "z_accuracy_pct", "subpixel_rms_px")
"""The figures of ``metrics.dqt`` and ``metrics.dqt_tool`` (sequences add ``temporal_noise_pct``)."""


def plane_roi(intrinsics: Intrinsics, roi: tuple[int, int, int, int] | None = None,
              roi_percent: float | None = None) -> tuple[int, int, int, int]:
    """The ROI to measure: given, the tool's for ``roi_percent``, or the tool's default (40 %).

    Parameters
    ----------
    intrinsics : Intrinsics
        The image size.
    roi : (min_x, min_y, max_x, max_y) int, px, optional
        ``min <= u < max``, ``min <= v < max``.
    roi_percent : float, optional, %
        The centred percentage of each side, in (0, 100].

    Raises
    ------
    ParameterError
        ``roi`` outside the image or empty; ``roi_percent`` out of range or
        too small for one pixel; both given.
    """
    w, h = intrinsics.width, intrinsics.height
    if roi is not None and roi_percent is not None:
        raise ParameterError("roi", list(roi), "and roi_percent cannot both be given", hint="give one of them")
    if roi is None:
        p = 40.0 if roi_percent is None else check_number("roi_percent", roi_percent, low=0.0, high=100.0,
                                                          low_open=True)
        out = tool_roi(w, h, p / 100.0)
        if out[2] <= out[0] or out[3] <= out[1]:
            raise ParameterError("roi_percent", p, f"leaves no pixel of the {w}x{h} image", hint="give a larger one")
        return out
    if len(roi) != 4:
        raise ParameterError("roi", list(roi), "must be four pixels X0,Y0,X1,Y1")
    x0, y0, x1, y1 = (check_int("roi", v) for v in roi)
    if not (0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h):
        raise ParameterError("roi", f"{x0},{y0},{x1},{y1}",
                             f"must be a non-empty rectangle inside the {w}x{h} image (0 <= X0 < X1 <= {w}, "
                             f"0 <= Y0 < Y1 <= {h}; min <= u < max)")
    return (x0, y0, x1, y1)


@dataclass(frozen=True, eq=False)
class PlaneMeasurement:
    """What :func:`measure_plane` found (see the module docstring).

    Attributes
    ----------
    source : str
        The capture or recording.
    kind : str
        ``frame``, ``sequence`` or ``recording``.
    intrinsics : Intrinsics
    roi : (min_x, min_y, max_x, max_y) int, px
    roi_given : bool
    frames, frames_used : int
        Frames read and frames with a plane.
    ground_truth_mm, baseline_mm, focal_px : float or None
    dqt, dqt_tool : dict
        ``{figure: value}`` (:data:`DQT_FIGURES`, plus ``temporal_noise_pct``
        for a sequence); the median over the frames for a sequence.
    per_frame : dict
        Sequence: ``{"dqt" | "dqt_tool": {figure: {median, p5, p95}}}``.
    notes : tuple of str
    """

    source: str
    kind: str
    intrinsics: Intrinsics
    roi: tuple[int, int, int, int]
    roi_given: bool
    frames: int
    frames_used: int
    ground_truth_mm: float | None
    baseline_mm: float | None
    focal_px: float | None
    dqt: dict[str, float | None] = field(repr=False)
    dqt_tool: dict[str, float | None] = field(repr=False)
    per_frame: dict[str, Any] = field(default_factory=dict, repr=False)
    notes: tuple[str, ...] = ()

    def to_json(self) -> dict[str, Any]:
        """``plane.json`` (schema ``depthfix.plane/1``), what ``--json`` prints."""
        x0, y0, x1, y1 = self.roi
        metrics: dict[str, Any] = {"dqt": dict(self.dqt), "dqt_tool": dict(self.dqt_tool)}
        if self.per_frame:
            metrics["per_frame"] = self.per_frame
        return {"schema": PLANE_SCHEMA, "source": self.source, "kind": self.kind, "frames": self.frames,
                "frames_used": self.frames_used, "intrinsics": self.intrinsics.to_json(),
                "roi": {"min_x": x0, "min_y": y0, "max_x": x1, "max_y": y1, "given": self.roi_given},
                "ground_truth_mm": self.ground_truth_mm, "baseline_mm": self.baseline_mm,
                "focal_px": self.focal_px, "metrics": metrics, "notes": list(self.notes)}


def _folder_frames(path: Path) -> tuple[str, Intrinsics, Iterator[tuple[str, np.ndarray]]] | None:
    """A capture or sequence folder's depth images (colour not needed), or None for no such folder."""
    if not path.is_dir():
        return None
    frames = path / FRAMES_DIR
    single = (path / DEPTH_FILE).is_file()
    if not single and not frames.is_dir():
        return None
    if not (path / INTRINSICS_FILE).is_file():
        raise DepthfixError(f"{path} has no {INTRINSICS_FILE}",
                            hint="put the depth stream's intrinsics.json (fx, fy, ppx, ppy, width, height, "
                                 "depth_scale) beside depth.png")
    intr = load_intrinsics(path / INTRINSICS_FILE)
    if single:
        return "frame", intr, iter([(str(path / DEPTH_FILE), read_image_file(path / DEPTH_FILE, depth=16))])
    names = sorted(p.name for p in frames.iterdir() if p.is_dir() and p.name.isdigit())
    if not names:
        raise DepthfixError(f"sequence {path} has no frames under {FRAMES_DIR}/",
                            hint="a sequence holds frames/000000/depth.png, frames/000001/depth.png, ...")
    missing = [n for n in names if not (frames / n / DEPTH_FILE).is_file()]
    if missing:
        raise DepthfixError(f"sequence {path}: frame {missing[0]} lacks {DEPTH_FILE}")
    return "sequence", intr, ((f"{path} frame {n}", read_image_file(frames / n / DEPTH_FILE, depth=16))
                              for n in names)


def _summary(values: list[float | None]) -> dict[str, float | None]:
    v = np.array([x for x in values if x is not None], dtype=float)
    if not len(v):
        return {"median": None, "p5": None, "p95": None}
    return {"median": float(np.median(v)), "p5": float(np.percentile(v, 5)), "p95": float(np.percentile(v, 95))}


def _check_inputs(ground_truth_mm: float | None, baseline_mm: float | None) -> tuple[float | None, float | None]:
    gt = None if ground_truth_mm is None else check_number("ground_truth_mm", ground_truth_mm, low=0.0,
                                                           high=100_000.0, low_open=True)
    b = None if baseline_mm is None else check_number("baseline_mm", baseline_mm, low=0.0, high=10_000.0,
                                                      low_open=True)
    return gt, b


def measure_plane(path: str | Path, *, roi: tuple[int, int, int, int] | None = None,
                  roi_percent: float | None = None, ground_truth_mm: float | None = None,
                  baseline_mm: float | None = None,
                  tolerances: Tolerances = DEFAULT_TOLERANCES) -> PlaneMeasurement:
    """The DQT's figures of a flat target in a capture or sequence folder (see the module docstring).

    Recordings are read by :func:`depthfix.sources.planes.measure_source_plane`, which hands
    their frames to :func:`measure_plane_frames`.

    Parameters
    ----------
    path : path
        A folder with ``depth.png`` and ``intrinsics.json``, or a sequence
        folder (``intrinsics.json``, ``frames/NNNNNN/depth.png``); colour is
        not needed.
    roi, roi_percent, ground_truth_mm, baseline_mm, tolerances
        See :func:`measure_plane_frames`.

    Raises
    ------
    DepthfixError
        No such folder, a missing ``intrinsics.json``, or what
        :func:`measure_plane_frames` refuses.
    """
    path = Path(path)
    if not path.exists():
        raise DepthfixError(f"capture {path} not found")
    found = _folder_frames(path)
    if found is None:
        raise DepthfixError(f"{path} is no capture folder: it holds neither {DEPTH_FILE} nor {FRAMES_DIR}/",
                            hint="give a folder with depth.png and intrinsics.json, a sequence folder, or (with "
                                 "depthfix plane) a recording")
    kind, intr, frames = found
    return measure_plane_frames(str(path), kind, intr, frames, roi=roi, roi_percent=roi_percent,
                                ground_truth_mm=ground_truth_mm, baseline_mm=baseline_mm, tolerances=tolerances)


def measure_plane_frames(source: str, kind: str, intrinsics: Intrinsics, frames: Iterable[tuple[str, np.ndarray]],
                         *, roi: tuple[int, int, int, int] | None = None, roi_percent: float | None = None,
                         ground_truth_mm: float | None = None, baseline_mm: float | None = None,
                         tolerances: Tolerances = DEFAULT_TOLERANCES) -> PlaneMeasurement:
    """The DQT's figures of a flat target in depth frames from anywhere (see the module docstring).

    Parameters
    ----------
    source : str
        Names the input in the result and in errors.
    kind : str
        ``frame``, ``sequence`` or ``recording`` (a recording's depth is
        aligned to colour, which is noted).
    intrinsics : Intrinsics
        Of the depth images; ``depth_scale`` is m per unit.
    frames : iterable of (str, (h, w) uint16)
        Each frame's name (for errors and notes) and raw depth (0 = no data).
    roi, roi_percent
        See :func:`plane_roi`.
    ground_truth_mm : float, optional, mm
        z of the target on the ray through the image centre; enables the Z
        accuracy (the tool's figure uses it rounded to whole mm, as the tool
        takes it).
    baseline_mm : float, optional, mm
        Stereo baseline (default: the intrinsics' ``baseline_mm``); enables
        the subpixel RMS, which uses ``stereo_focal_px`` (else ``fx``).
    tolerances : Tolerances
        ``fit_min_points`` for the exact figures.

    Raises
    ------
    DepthfixError
        A depth image whose size disagrees with the intrinsics, a ROI outside
        the image, bad numbers, or no frame whose ROI holds a plane.
    """
    gt, base = _check_inputs(ground_truth_mm, baseline_mm)
    box = plane_roi(intrinsics, roi, roi_percent)
    return _measure(source, kind, intrinsics, iter(frames), box, roi is not None, gt, base, tolerances)


def _measure(source: str, kind: str, intr: Intrinsics, frames: Iterator[tuple[str, np.ndarray]],
             box: tuple[int, int, int, int], roi_given: bool, gt: float | None, base: float | None,
             tolerances: Tolerances) -> PlaneMeasurement:
    notes: list[str] = []
    base = intr.baseline_mm if base is None else base
    focal = intr.stereo_focal_px if intr.stereo_focal_px is not None else intr.fx
    gt_tool = None if gt is None else round(gt)
    if gt is not None and gt_tool != gt:
        notes.append(f"the tool takes the ground truth in whole mm: dqt_tool's Z accuracy uses {gt_tool} mm")
    if base is None:
        notes.append("no baseline: subpixel RMS needs --baseline-mm or intrinsics.json's baseline_mm")
    if kind == "recording":
        notes.append("depth aligned to colour: the DQT measures the depth stream itself")
    if intr.distorted:
        notes.append(f"{intr.model} lens: dqt_tool deprojects through depthfix's lens model, not the tool's loops")
    x0, y0, x1, y1 = box
    vv, uu = np.mgrid[y0:y1, x0:x1]
    pixels = np.column_stack((uu.ravel(), vv.ravel()))
    exact: list[dict[str, Any]] = []
    tool: list[dict[str, Any]] = []
    crops: list[np.ndarray] = []
    tool_crops: list[np.ndarray] = []
    count = 0
    for name, raw in frames:
        count += 1
        if raw.shape != (intr.height, intr.width):
            raise DepthfixError(f"{name}: depth is {raw.shape[1]}x{raw.shape[0]} but the intrinsics say "
                                f"{intr.width}x{intr.height}", hint="use the depth stream's intrinsics")
        crop = raw[y0:y1, x0:x1]
        depth_mm = crop.astype(float).ravel() * (intr.depth_scale * 1000.0)
        e = dqt_plane_metrics(pixels, depth_mm, intr, ground_truth_mm=gt, baseline_mm=base, focal_px=focal,
                              tolerances=tolerances)
        t = dqt_tool_figures(raw, intr, box, ground_truth_mm=gt_tool, baseline_mm=base, focal_px=focal)
        if e.plane_fit_rms_mm is None:
            notes.append(f"{name}: no plane ({'; '.join(e.notes)}); left out")
            continue
        exact.append({k: getattr(e, k) for k in DQT_FIGURES})
        tool.append(t.to_json())
        crops.append(crop)
        if t.distance_mm is not None:
            tool_crops.append(crop)
    if not exact:
        raise DepthfixError(f"{source}: the ROI {x0},{y0},{x1},{y1} holds no plane in any frame "
                            f"({notes[-1] if notes else 'no frames'})",
                            hint="aim the ROI at the flat target (--roi X0,Y0,X1,Y1) or check the depth stream")
    per_frame: dict[str, Any] = {}
    if kind == "frame" or count == 1:
        dqt, dqt_tool = exact[0], tool[0]
    else:
        per_frame = {"dqt": {k: _summary([f[k] for f in exact]) for k in DQT_FIGURES},
                     "dqt_tool": {k: _summary([f[k] for f in tool]) for k in DQT_FIGURES}}
        dqt = {k: v["median"] for k, v in per_frame["dqt"].items()}
        dqt_tool = {k: v["median"] for k, v in per_frame["dqt_tool"].items()}
        stack = np.stack(crops).reshape(len(crops), -1).astype(float) * (intr.depth_scale * 1000.0)
        dqt["temporal_noise_pct"] = temporal_noise_pct(stack)
        dqt_tool["temporal_noise_pct"] = tool_temporal_noise_pct(np.stack(tool_crops), intr.depth_scale)
        if dqt_tool["temporal_noise_pct"] is None:
            notes.append(f"the tool shows temporal noise only after 40 frames; {len(tool_crops)} have a plane")
    used = len(exact)
    return PlaneMeasurement(source=source, kind=kind, intrinsics=intr, roi=box, roi_given=roi_given, frames=count,
                            frames_used=used, ground_truth_mm=gt, baseline_mm=base,
                            focal_px=focal if base is not None else None, dqt=dqt, dqt_tool=dqt_tool,
                            per_frame=per_frame, notes=tuple(notes))

