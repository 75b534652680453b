"""The metrology stage of an evaluation: colour-only pose, absolute accuracy, DQT plane metrics, feature fits.

After the shape metrics (:mod:`depthfix.evaluator.metrics`), one evaluation
also measures (definitions in ``docs/metrics.md``):

- the colour-only pose: PnP on the refined marker corners
  (:func:`~depthfix.evaluator.registration.pnp_pose`, with as-built sticker
  corners when given); the registration's own pose when it is PnP already;
- under that pose, the reference mesh rendered once, which gives both the
  absolute accuracy (:mod:`depthfix.evaluator.metrology.absolute`, ``metrics.absolute``)
  and the DQT's plane metrics (:mod:`depthfix.evaluator.metrology.dqt`,
  ``metrics.dqt.{backplate, pattern-plate}`` and ``features[i].dqt`` for
  plates), so depth bias is measured against a pose depth does not enter;
- the VDI/VDE 2634-2 style fit of each sphere, cylinder and plate
  (:mod:`depthfix.evaluator.metrology.featurefits`, ``features[i].fit``,
  ``metrics.spacing``, ``metrics.spacing_max_abs_error_mm``,
  ``metrics.resolved``), on the registered points, against the nominal or
  as-built references;
- on a bundle with a Siemens star, its depth MTF and lateral resolution
  (:mod:`depthfix.evaluator.metrology.resolution`, ``metrics.resolution``), from the
  registered points.

What cannot be measured says why, in ``notes``, and gives no number: a
capture without a depth image (the published point clouds) has no absolute
or DQT figures; a colour pose whose reprojection RMS exceeds
``Tolerances.pnp_max_reprojection_px`` is not trusted for them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from depthfix.bundle import Bundle
from depthfix.camera import Intrinsics
from depthfix.capture import Capture
from depthfix.errors import DepthfixError
from depthfix.evaluator.cropping import CropBox, projected_rect
from depthfix.evaluator.metrology.absolute import AbsoluteAccuracy, absolute_accuracy
from depthfix.evaluator.metrology.dqt import DqtPlane, dqt_metrics
from depthfix.evaluator.metrology.featurefits import FeatureFits, fit_features
from depthfix.evaluator.metrology.poseuncertainty import pnp_covariance
from depthfix.evaluator.metrology.resolution import Resolution, measure_resolution
from depthfix.evaluator.options import EvaluateOptions
from depthfix.evaluator.references.distance import Distances
from depthfix.evaluator.references.loading import References
from depthfix.evaluator.registration import RegistrationResult, pnp_pose
from depthfix.pose import Pose
from depthfix.raycast import cast_rays, pixel_rays

__all__ = ["CAPTURE_REGIONS", "Metrology", "measure_metrology", "render_fixture"]

CAPTURE_REGIONS = ("backplate", "pattern-plate")
"""The DQT regions reported under ``metrics.dqt``; plate features' regions go to ``features[i].dqt``."""


def _rms(v: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(v**2))) if len(v) else None


@dataclass(frozen=True, eq=False)
class Metrology:
    """One frame's figures beyond the shape metrics (see the module docstring).

    Attributes
    ----------
    colour_pose : Pose or None
        The colour-only (PnP) pose; ``None`` when it could not be made.
    reprojection_rms_px : float or None, px
        Its corner reprojection RMS.
    absolute : AbsoluteAccuracy or None
    dqt : mapping
        ``{region: DqtPlane}``: ``backplate``, ``pattern-plate`` and each
        plate feature's label.
    fits : FeatureFits
    notes : tuple of str
        Why a figure is missing.
    rendered : ((h, w) float, (h, w) int) or None
        The reference mesh's depth and face index under the colour pose
        (``depthfix.raycast.render_depth``).
    resolution : Resolution or None
        The Siemens star's depth MTF, on a bundle that has one.
    """

    colour_pose: Pose | None
    reprojection_rms_px: float | None
    absolute: AbsoluteAccuracy | None
    dqt: Mapping[str, DqtPlane]
    fits: FeatureFits
    notes: tuple[str, ...] = ()
    rendered: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    resolution: Resolution | None = None

    def capture_json(self) -> dict[str, Any]:
        """The capture-level entries of ``metrics``: ``absolute``, ``dqt``, ``spacing``, ``resolved``."""
        fj = self.fits.to_json()
        absolute: dict[str, Any] = (self.absolute.to_json() if self.absolute is not None
                                    else {"notes": [n for n in self.notes if "absolute" in n or "colour" in n]})
        return {"absolute": absolute,
                "dqt": {k: v.to_json() for k, v in self.dqt.items() if k in CAPTURE_REGIONS},
                "spacing": fj["spacing"], "spacing_max_abs_error_mm": fj["spacing_max_abs_error_mm"],
                "resolved": fj["resolved"],
                **({"resolution": self.resolution.to_json()} if self.resolution is not None else {})}

    def feature_json(self, label: str) -> dict[str, Any]:
        """The entries added to ``metrics.features[i]``: ``fit`` and, for plates, ``dqt``."""
        out: dict[str, Any] = {}
        fit = self.fits.fits.get(label)
        if fit is not None:
            out["fit"] = fit.to_json()
        if label in self.dqt and label not in CAPTURE_REGIONS:
            out["dqt"] = self.dqt[label].to_json()
        return out

    def fit_notes(self) -> list[str]:
        """One note per feature whose fit gave no figures (``hidden``, ``too_few_points``...)."""
        return [f"fit of {label}: {f.status}: {'; '.join(f.notes)}" for label, f in self.fits.fits.items()
                if not f.ok and f.status != "unsupported"]


def render_fixture(bundle: Bundle, intrinsics: Intrinsics, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """The reference mesh's depth and face index per pixel, as ``depthfix.raycast.render_depth`` gives them.

    Only the pixels of the image rectangle that holds the mesh's bounding
    box are cast; every other pixel misses.

    Parameters
    ----------
    bundle : Bundle
    intrinsics : Intrinsics
    pose : Pose

    Returns
    -------
    depth_mm : (h, w) float, mm
        z of the first hit, NaN where the ray misses.
    face : (h, w) int
        The face hit, -1 where the ray misses.

    Examples
    --------
    >>> from depthfix.bundle import load_bundle
    >>> from depthfix.capture import read_capture
    >>> from depthfix.raycast import render_depth
    >>> bundle, capture = load_bundle(bundle_path), read_capture(capture_path)
    >>> z, face = render_fixture(bundle, capture.intrinsics, capture.truth.pose)
    >>> z0, face0 = render_depth(bundle.mesh, capture.intrinsics, capture.truth.pose)
    >>> bool((face == face0).all()), bool(np.allclose(z, z0, equal_nan=True))
    (True, True)
    """
    h, w = intrinsics.height, intrinsics.width
    depth = np.full((h, w), np.nan)
    face = np.full((h, w), -1, dtype=np.int64)
    lo, hi = np.asarray(bundle.mesh.bounds, dtype=float)
    rect = projected_rect(CropBox(lo, hi), pose, intrinsics)
    if rect is None:
        rect = (0, 0, w, h)
    u0, v0, u1, v1 = max(0, rect[0]), max(0, rect[1]), min(w, rect[2]), min(h, rect[3])
    if u1 <= u0 or v1 <= v0:
        return depth, face
    vv, uu = np.mgrid[v0:v1, u0:u1]
    d = pixel_rays(intrinsics, np.column_stack((uu.ravel(), vv.ravel())).astype(float))
    d_fix = np.einsum("ij,jk->ik", d, pose.R_camera_from_fixture)
    hits = cast_rays(bundle.mesh, pose.camera_center_mm, d_fix)
    depth[v0:v1, u0:u1] = np.where(hits.hit, hits.t, np.nan).reshape(v1 - v0, u1 - u0)
    face[v0:v1, u0:u1] = np.where(hits.hit, hits.face, -1).reshape(v1 - v0, u1 - u0)
    return depth, face


def _colour_pose(capture: Capture, bundle: Bundle, reg: RegistrationResult, refs: References,
                 opt: EvaluateOptions) -> tuple[Pose | None, float | None, tuple[str, ...]]:
    """The colour-only pose, its reprojection RMS, and why it is missing or not trusted."""
    if reg.method == "pnp":
        return reg.pose, reg.reprojection_rms_px, ()
    try:
        pose, reproj = pnp_pose(reg.detection, bundle, capture.intrinsics, marker_corners=refs.marker_corners)
    except DepthfixError as exc:
        return None, None, (f"no colour-only pose for the absolute and DQT metrics: {exc.message}",)
    rms = _rms(reproj)
    limit = opt.tolerances.pnp_max_reprojection_px
    if rms is None or not rms <= limit:
        return None, rms, (f"the colour-only pose reprojects the marker corners to {rms:.2f} px RMS, above "
                           f"{limit:g} px: no absolute or DQT metrics",)
    return pose, rms, ()


def measure_metrology(capture: Capture, bundle: Bundle, reg: RegistrationResult, points_mm: np.ndarray,
                      distances: Distances, expected_per_label: Mapping[int, int], refs: References,
                      options: EvaluateOptions, *, timings: dict[str, float] | None = None) -> Metrology:
    """Absolute accuracy, DQT plane metrics and feature fits of one frame.

    Parameters
    ----------
    capture : Capture
    bundle : Bundle
    reg : RegistrationResult
        The frame's registration (its detection gives the colour pose).
    points_mm : (n, 3) float, mm
        The cropped, registered points, fixture frame.
    distances : Distances
        Their distances to the reference (the bundle's or a scan's).
    expected_per_label : mapping
        ``{face label: pixels}`` expected from the registered pose.
    refs : References
        As-built values and sticker corners.
    options : EvaluateOptions
    timings : dict, optional
        Seconds per stage are added to it (``pnp``, ``render``, ``absolute``,
        ``dqt``, ``fits``).

    Returns
    -------
    Metrology
    """
    import time

    tol = options.tolerances
    laps = timings if timings is not None else {}
    t0 = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal t0
        now = time.perf_counter()
        laps[name] = now - t0
        t0 = now

    fits = fit_features(points_mm, distances, bundle, tolerance_mm=options.t_mm, as_built=refs.as_built,
                        expected_per_label=expected_per_label, camera_mm=reg.pose.camera_center_mm, tolerances=tol)
    lap("fits")
    star = next((f for f in bundle.features if f.kind == "siemens-star"), None)
    resolution = measure_resolution(points_mm, star, reg.pose, capture.intrinsics) if star is not None else None
    lap("resolution")
    notes: list[str] = list(resolution.notes) if resolution is not None else []
    if capture.depth_mm is None:
        notes.append("no absolute or DQT metrics: they need a depth image aligned to the colour image, and this "
                     "capture is a point cloud")
        return Metrology(None, None, None, {}, fits, tuple(notes), resolution=resolution)
    pose, rms, why = _colour_pose(capture, bundle, reg, refs, options)
    lap("pnp")
    notes += why
    if pose is None:
        return Metrology(None, rms, None, {}, fits, tuple(notes), resolution=resolution)
    intr = capture.intrinsics
    rendered = render_fixture(bundle, intr, pose)
    lap("render")
    cov = pnp_covariance(reg.detection, bundle, intr, pose, marker_corners=refs.marker_corners, tolerances=tol)
    absolute = absolute_accuracy(capture.depth_mm, intr, bundle, pose, pose_covariance=cov, reprojection_rms_px=rms,
                                 rendered=rendered, tolerances=tol)
    notes += [f"absolute accuracy: {n}" for n in absolute.notes]
    lap("absolute")
    planes = dqt_metrics(capture.depth_mm, intr, bundle, pose, baseline_mm=intr.baseline_mm,
                         focal_px=intr.stereo_focal_px, rendered=rendered, tolerances=tol)
    lap("dqt")
    return Metrology(pose, rms, absolute, planes, fits, tuple(notes), rendered, resolution)
