"""Register the fixture to the camera from its marker corners.

``umeyama`` (default)
    The rigid transform without scale (Umeyama 1991) that best maps the
    bundle's corner coordinates onto the measured 3D corners, with iterative
    rejection of outlying corners. The result is refused, with a hint, when
    the corner RMS exceeds ``Tolerances.registration_max_rms_mm``.
``pnp``
    A pose from colour alone (``cv2.solvePnP``, IPPE for the planar marker
    layout, then Levenberg-Marquardt refinement). Depth does not enter the
    pose, so a depth bias stays in the result instead of being registered
    away.

A refusal names what explains it when something does: swapped or turned
stickers (:mod:`depthfix.evaluator.stickerdiagnosis`), a wrong depth scale or
noisy sticker depth.

Poses map fixture to camera: ``p_camera = R @ p_fixture + t``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from depthfix.bundle import Bundle
from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError, ParameterError
from depthfix.evaluator.corners import CornerPoints
from depthfix.evaluator.markers import Detection, require_markers
from depthfix.evaluator.options import REGISTER_METHODS
from depthfix.evaluator.stickerdiagnosis import STICKER_HINT, diagnose_markers
from depthfix.pose import Pose
from depthfix.tolerances import DEFAULT_TOLERANCES, Tolerances

__all__ = ["MarkerCorners", "RegistrationResult", "pnp_correspondences", "pnp_pose", "register", "umeyama"]
_PNP_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)  # LM: up to 100 steps, to a 1e-14 step


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares similarity (or rigid) transform ``dst ≈ s R src + t`` (Umeyama 1991).

    Parameters
    ----------
    src, dst : (n, 3) float
        Corresponding points, n >= 3, not collinear.
    with_scale : bool
        Estimate the scale ``s``; otherwise ``s = 1``.

    Returns
    -------
    R : (3, 3) float
    t : (3,) float
    s : float

    Examples
    --------
    A quarter turn about z and a shift, recovered exactly:

    >>> src = np.array([[0.0, 0, 0], [10, 0, 0], [0, 20, 0], [0, 0, 30]])
    >>> quarter = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    >>> R, t, s = umeyama(src, src @ quarter.T + [1.0, 2.0, 3.0])
    >>> np.allclose(R, quarter), np.allclose(t, [1, 2, 3]), s
    (True, True, 1.0)
    >>> round(umeyama(src, 2 * src, with_scale=True)[2], 12)
    2.0
    """
    src = np.asarray(src, float)
    dst = np.asarray(dst, float)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or len(src) < 3:
        raise ValueError(f"need two (n >= 3, 3) arrays, got {src.shape} and {dst.shape}")
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    u, d, vt = np.linalg.svd(cov)
    sign = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2] = -1.0
    r = (u * sign) @ vt
    s = float((d * sign).sum() / xs.var(axis=0).sum()) if with_scale else 1.0
    t = mu_d - s * r @ mu_s
    return r, t, s


@dataclass(frozen=True)
class RegistrationResult:
    """A registered pose with everything that went into it, like Open3D's ``RegistrationResult``.

    Values keep their full precision; :meth:`to_json` rounds them for ``result.json``.

    Attributes
    ----------
    method : str
        ``"umeyama"`` or ``"pnp"``.
    pose : Pose
        Fixture to camera.
    detection : Detection
        The markers found in the image.
    corners : CornerPoints
        Their 3D corners (with the plane fits and the unusable markers).
    residuals_mm : (k,) float, mm
        Distance between each measured 3D corner (one per row of ``corners``)
        and the bundle's corner mapped by the pose; NaN without depth.
    used : (k,) bool
        Corners that entered the fit.
    reprojection_px : (k,) float, px
        Distance between each detected corner and the bundle's corner
        projected with the pose.
    scale : float
        The scale of a similarity fit to the same corners (1 for a perfect
        depth scale; NaN for PnP without depth).
    front_mm : (3,) float, mm
        The point the camera's distance and viewing angle are given to: the
        centre of the backplate's front face, fixture frame.
    diagnosis : tuple of str
        When corners were rejected: swapped or turned stickers that explain
        it (:func:`~depthfix.evaluator.stickerdiagnosis.diagnose_markers`).
    """

    method: str
    pose: Pose
    detection: Detection = field(repr=False)
    corners: CornerPoints = field(repr=False)
    residuals_mm: np.ndarray = field(repr=False)
    used: np.ndarray = field(repr=False)
    reprojection_px: np.ndarray = field(repr=False)
    scale: float = float("nan")
    front_mm: np.ndarray = field(default_factory=lambda: np.zeros(3), repr=False)
    diagnosis: tuple[str, ...] = ()

    @property
    def marker_ids(self) -> np.ndarray:
        """(k,) int: the marker of each corner."""
        return self.corners.marker_ids

    @property
    def corner_index(self) -> np.ndarray:
        """(k,) int: 0..3 in OpenCV order."""
        return self.corners.corner_index

    @property
    def rms_mm(self) -> float:
        """RMS 3D residual of the corners used (PnP: of all corners with depth), mm."""
        r = self.residuals_mm[self.used & np.isfinite(self.residuals_mm)]
        return float(np.sqrt(np.mean(r**2))) if len(r) else float("nan")

    @property
    def reprojection_rms_px(self) -> float:
        """RMS reprojection error of the corners used, px."""
        r = self.reprojection_px[self.used]
        return float(np.sqrt(np.mean(r**2))) if len(r) else float("nan")

    @property
    def markers_used(self) -> tuple[int, ...]:
        """Markers with at least one corner in the fit."""
        return tuple(int(i) for i in dict.fromkeys(self.marker_ids[self.used].tolist()))

    @property
    def rejected(self) -> list[dict[str, Any]]:
        """Corners considered but left out, with their residuals (mm; None without depth)."""
        return [{"id": int(self.marker_ids[i]), "corner": int(self.corner_index[i]),
                 "residual_mm": _f(self.residuals_mm[i])} for i in np.flatnonzero(~self.used)]

    def per_marker(self) -> dict[int, dict[str, float]]:
        """``{id: {rms_mm, max_mm, reprojection_rms_px, corners_used}}`` over each marker's corners."""
        out: dict[int, dict[str, float]] = {}
        for mid in dict.fromkeys(self.marker_ids.tolist()):
            sel = self.marker_ids == mid
            r = self.residuals_mm[sel]
            fin = r[np.isfinite(r)]
            out[int(mid)] = {
                "rms_mm": float(np.sqrt(np.mean(fin**2))) if len(fin) else float("nan"),
                "max_mm": float(fin.max()) if len(fin) else float("nan"),
                "reprojection_rms_px": float(np.sqrt(np.mean(self.reprojection_px[sel] ** 2))),
                "corners_used": int(self.used[sel].sum()),
            }
        return out

    def to_json(self) -> dict[str, Any]:
        """The ``registration`` entry of ``result.json``: rounded here, and only here."""
        det, cp = self.detection, self.corners
        return {
            "method": self.method,
            "corners_method": cp.method,
            "markers_seen": list(det.ids),
            "markers_used": list(self.markers_used),
            "markers_missing": list(det.missing_ids),
            "stray_ids": list(det.stray_ids),
            "duplicate_ids": list(det.duplicate_ids),
            "unusable": {str(k): v for k, v in cp.unusable.items()},
            "rms_mm": _round(self.rms_mm),
            "reprojection_rms_px": _round(self.reprojection_rms_px),
            "scale": _round(self.scale, 8),
            "per_marker": {str(k): {kk: _round(vv) for kk, vv in v.items()} for k, v in self.per_marker().items()},
            "corners": [
                {"id": int(cp.marker_ids[i]), "corner": int(cp.corner_index[i]),
                 "pixel": np.round(cp.pixels[i], 4).tolist(),
                 "camera_mm": np.round(cp.points_mm[i], 5).tolist() if cp.valid[i] else None,
                 "residual_mm": _round(self.residuals_mm[i]), "reprojection_px": _round(self.reprojection_px[i]),
                 "used": bool(self.used[i])}
                for i in range(len(cp.marker_ids))],
            "rejected": self.rejected,
            "planes": {str(k): {"normal": np.round(p.normal, 8).tolist(), "offset_mm": _round(p.offset_mm),
                                "samples": p.samples, "inliers": p.inliers, "rms_mm": _round(p.rms_mm)}
                       for k, p in cp.planes.items()},
            "pose": self.pose.to_json(),
            "distance_mm": _round(self.pose.distance_mm(self.front_mm)),
            "viewing_angle_deg": _round(self.pose.viewing_angle_deg(self.front_mm)),
        }


def _round(x: Any, digits: int = 6) -> Any:
    """A float rounded for JSON (None when not finite); anything else unchanged."""
    if isinstance(x, float | np.floating):
        return round(float(x), digits) if np.isfinite(x) else None
    return x


def _f(x: float) -> float | None:
    return None if not np.isfinite(x) else float(x)


MarkerCorners = Mapping[int, np.ndarray]
"""``{marker id: (4, 3) corners, mm}`` in the fixture frame, OpenCV corner order (as placed, e.g.
:func:`depthfix.evaluator.references.asbuilt.marker_corners`)."""


def _model_corners(bundle: Bundle, ids: np.ndarray, cidx: np.ndarray,
                   marker_corners: MarkerCorners | None = None) -> np.ndarray:
    def corners(i: int) -> np.ndarray:
        if marker_corners is not None and i in marker_corners:
            return np.asarray(marker_corners[i], dtype=float).reshape(4, 3)
        return bundle.marker(i).corners_mm

    return np.array([corners(int(i))[int(c)] for i, c in zip(ids, cidx, strict=True)]).reshape(-1, 3)


def _reprojection(pose: Pose, model: np.ndarray, pixels: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    proj = intrinsics.project(pose.to_camera(model.reshape(-1, 3)))  # through the lens model
    return np.linalg.norm(proj - pixels, axis=1)


def pnp_correspondences(detection: Detection, bundle: Bundle, *, marker_corners: MarkerCorners | None = None
                        ) -> tuple[np.ndarray, np.ndarray]:
    """The corners PnP fits: fixture-frame model points and their detected pixels.

    Parameters
    ----------
    detection : Detection
    bundle : Bundle
    marker_corners : mapping, optional
        As :func:`pnp_pose`.

    Returns
    -------
    model_mm : (4 m, 3) float, mm
        Fixture frame, detection order, OpenCV corner order within a marker.
    pixels_px : (4 m, 2) float, px
        The detected (distorted) corners.
    """
    ids = np.repeat(detection.ids, 4)
    cidx = np.tile(np.arange(4), len(detection.markers))
    model = _model_corners(bundle, ids, cidx, marker_corners)
    pix = np.concatenate([m.corners_px for m in detection.markers]).astype(np.float64) if detection.markers \
        else np.zeros((0, 2))
    return model, pix


def pnp_pose(detection: Detection, bundle: Bundle, intrinsics: Intrinsics, *,
             marker_corners: MarkerCorners | None = None) -> tuple[Pose, np.ndarray]:
    """Pose from the detected corners alone (colour only).

    Parameters
    ----------
    detection : Detection
        At least one marker (four corners).
    bundle : Bundle
    intrinsics : Intrinsics
    marker_corners : mapping, optional
        ``{marker id: (4, 3) mm}``: the stickers' corners as placed (as-built
        sticker offsets); the bundle's etched squares for ids not given.

    Returns
    -------
    pose : Pose
    reprojection_px : (4 m,) float, px
        Per-corner reprojection errors, in detection order.
    """
    if not detection.markers:
        raise DepthfixError("no markers to compute a pose from")
    model, pix = pnp_correspondences(detection, bundle, marker_corners=marker_corners)
    # the lens is removed first (every model depthfix.lens knows), so PnP works on pinhole pixels
    pix_pinhole = intrinsics.undistort(pix)
    k, dist = intrinsics.matrix, None
    ok, rvec, tvec = cv2.solvePnP(model, pix_pinhole, k, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        ok, rvec, tvec = cv2.solvePnP(model, pix_pinhole, k, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise DepthfixError("solvePnP found no pose for the detected corners",
                            hint="check the intrinsics and that the markers are this fixture's")
    # refined to convergence (OpenCV's default stops at a step of FLT_EPSILON, 1e-5 mm at 600 mm, so the pose's
    # last digits would follow round-off in the corners)
    rvec, tvec = cv2.solvePnPRefineLM(model, pix_pinhole, k, dist, rvec, tvec, criteria=_PNP_CRITERIA)
    r, _ = cv2.Rodrigues(rvec)
    pose = Pose(r, tvec.reshape(3).astype(float))
    if pose.t_camera_from_fixture_mm[2] <= 0:
        raise DepthfixError("the PnP pose puts the fixture behind the camera",
                            hint="check the intrinsics and the marker ids")
    return pose, _reprojection(pose, model, pix, intrinsics)


def _refuse(reg: RegistrationResult, bundle: Bundle, intrinsics: Intrinsics, limit: float, what: str,
            tolerances: Tolerances, marker_corners: MarkerCorners | None = None) -> None:
    corners = reg.corners
    problems = [f"marker {mid}: rms {v['rms_mm']:.2f} mm, max {v['max_mm']:.2f} mm over "
                f"{v['corners_used']} corners used" for mid, v in reg.per_marker().items()]
    hint = "wrong fixture? wrong depth scale? a sticker misplaced in its etched square?"
    arrangement = diagnose_markers(reg.detection, bundle, intrinsics, tolerances.pnp_max_reprojection_px)
    if arrangement:
        problems += arrangement
        raise DepthfixError(f"registration to fixture {bundle.name!r} failed: {what} exceeds {limit:g}",
                            problems=problems, hint=STICKER_HINT)
    noisy = (corners.method == "default" and corners.planes
             and min(pl.rms_mm for pl in corners.planes.values()) > tolerances.corner_plane_inlier_mm)
    if noisy:
        rms = sorted(pl.rms_mm for pl in corners.planes.values())
        problems.append(f"the depth on every sticker is noisy (plane fit RMS {rms[0]:.1f} to {rms[-1]:.1f} mm), "
                        f"so each {bundle.markers[0].size_mm:g} mm sticker's own plane is poorly tilted")
        hint = ("with noisy depth, --corners joint fits one plane through all the markers; " + hint)
    if (np.isfinite(reg.scale) and abs(reg.scale - 1.0) > 0.01
            and _scaled_rms_mm(reg, bundle, marker_corners) <= limit / 2):
        problems.append(f"the measured corners are {reg.scale:.3f} times as far apart as the fixture's; "
                        "a depth scale that is off by this factor would explain it")
        hint = "check --depth-scale (or depth_scale in intrinsics.json); wrong fixture? sticker misplaced?"
    raise DepthfixError(f"registration to fixture {bundle.name!r} failed: {what} exceeds {limit:g}",
                        problems=problems, hint=hint)


def _scaled_rms_mm(reg: RegistrationResult, bundle: Bundle, marker_corners: MarkerCorners | None) -> float:
    """RMS residual of the similarity (scaled) fit to the corners used, mm."""
    sel = reg.used & reg.corners.valid
    if sel.sum() < 3:
        return float("inf")
    model = _model_corners(bundle, reg.marker_ids[sel], reg.corner_index[sel], marker_corners)
    measured = reg.corners.points_mm[sel]
    r, t, s = umeyama(model, measured, with_scale=True)
    return float(np.sqrt(np.mean(np.sum((s * model @ r.T + t - measured) ** 2, axis=1))))


def register(detection: Detection, corners: CornerPoints, bundle: Bundle, intrinsics: Intrinsics,
             method: str = "umeyama", tolerances: Tolerances = DEFAULT_TOLERANCES, *,
             marker_corners: MarkerCorners | None = None) -> RegistrationResult:
    """Register the fixture to the camera.

    Parameters
    ----------
    detection : Detection
    corners : CornerPoints
        The 3D corners (used by ``umeyama``; diagnostic for ``pnp``).
    bundle : Bundle
    intrinsics : Intrinsics
    method : {"umeyama", "pnp"}
    tolerances : Tolerances
        ``min_markers``, ``registration_outlier_mm``,
        ``registration_max_rms_mm`` and ``pnp_max_reprojection_px``.
    marker_corners : mapping, optional
        ``{marker id: (4, 3) mm}``: where the stickers' corners are on the
        fixture as placed (:func:`depthfix.evaluator.references.asbuilt.marker_corners`
        of an as-built file's sticker offsets); the bundle's etched squares
        for ids not given.

    Returns
    -------
    RegistrationResult

    Raises
    ------
    DepthfixError
        Too few usable markers, or a registration error above the limit (the
        problems name swapped or turned stickers, a wrong depth scale or noisy
        sticker depth when one of them explains it).
    ParameterError
        An unknown ``method``.

    Examples
    --------
    >>> from depthfix.bundle import load_bundle
    >>> from depthfix.capture import read_capture
    >>> from depthfix.evaluator.cloud import PixelCloud
    >>> from depthfix.evaluator.corners import corner_points
    >>> from depthfix.evaluator.markers import detect_markers
    >>> bundle, capture = load_bundle(bundle_path), read_capture(capture_path)
    >>> det = detect_markers(capture.color, bundle)
    >>> corners = corner_points(det, PixelCloud.from_depth(capture.depth_mm, capture.intrinsics))
    >>> reg = register(det, corners, bundle, capture.intrinsics)
    >>> reg.markers_used, round(reg.rms_mm, 2), round(reg.scale, 3)
    ((231, 123, 114, 141), 0.03, 1.0)
    >>> error_mm, error_deg = reg.pose.error_to(capture.truth.pose)
    >>> error_mm < 0.001 and error_deg < 0.001
    True
    """
    if method not in REGISTER_METHODS:
        raise ParameterError("method", method, f"must be one of {', '.join(REGISTER_METHODS)}")
    front = np.array([0.0, 0.0, bundle.front_z_mm])
    model = _model_corners(bundle, corners.marker_ids, corners.corner_index, marker_corners)
    if method == "pnp":
        return _register_pnp(detection, corners, bundle, intrinsics, tolerances, marker_corners, model, front)
    ids, measured, valid = corners.marker_ids, corners.points_mm, corners.valid
    usable = set(corners.usable_ids)
    require_markers(detection, [i for i in detection.ids if i in usable], bundle, tolerances,
                    reason="; ".join(f"{k} {v}" for k, v in corners.unusable.items()) or "has no depth")
    used = valid & np.isin(ids, list(usable))
    r, t, used = _umeyama_rejecting(model, measured, used, tolerances)
    pose = Pose(r, t)
    res = np.full(len(ids), np.nan)
    res[valid] = np.linalg.norm(pose.to_camera(model[valid]) - measured[valid], axis=1)
    scale = umeyama(model[used], measured[used], with_scale=True)[2]
    reproj = _reprojection(pose, model, corners.pixels, intrinsics)
    diagnosis = (tuple(diagnose_markers(detection, bundle, intrinsics, tolerances.pnp_max_reprojection_px))
                 if not used[valid & np.isin(ids, list(usable))].all() else ())
    reg = RegistrationResult("umeyama", pose, detection, corners, res, used, reproj, scale, front, diagnosis)
    if not reg.rms_mm <= tolerances.registration_max_rms_mm:
        _refuse(reg, bundle, intrinsics, tolerances.registration_max_rms_mm, f"the corner RMS {reg.rms_mm:.2f} mm",
                tolerances, marker_corners)
    return reg


def _umeyama_rejecting(model: np.ndarray, measured: np.ndarray, used: np.ndarray,
                       tolerances: Tolerances) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Umeyama on the ``used`` corners, dropping the worst one while it is an outlier (at most a quarter).

    Returns ``(R, t, used)``: the rotation, translation (mm) and the corners kept, a copy of ``used``.
    """
    used = used.copy()
    max_reject = int(used.sum()) // 4
    r, t, _ = umeyama(model[used], measured[used])
    for _ in range(max_reject):
        res = np.linalg.norm(model @ r.T + t - measured, axis=1)
        res_used = res[used]
        threshold = max(tolerances.registration_outlier_mm, 3.0 * float(np.median(res_used)))
        worst = int(np.flatnonzero(used)[np.argmax(res_used)])
        if res[worst] <= threshold:
            break
        used[worst] = False
        r, t, _ = umeyama(model[used], measured[used])
    return r, t, used


def _register_pnp(detection: Detection, corners: CornerPoints, bundle: Bundle, intrinsics: Intrinsics,
                  tolerances: Tolerances, marker_corners: MarkerCorners | None, model: np.ndarray,
                  front: np.ndarray) -> RegistrationResult:
    """:func:`register` with ``method="pnp"``: the colour-only pose, the 3D corners as a diagnostic."""
    ids, measured, valid = corners.marker_ids, corners.points_mm, corners.valid
    require_markers(detection, detection.ids, bundle, tolerances)
    try:
        pose, reproj = pnp_pose(detection, bundle, intrinsics, marker_corners=marker_corners)
    except DepthfixError as exc:
        found = diagnose_markers(detection, bundle, intrinsics, tolerances.pnp_max_reprojection_px)
        if found:
            raise DepthfixError(exc.message, problems=found, hint=STICKER_HINT) from None
        raise
    res = np.full(len(ids), np.nan)
    res[valid] = np.linalg.norm(pose.to_camera(model[valid]) - measured[valid], axis=1)
    scale = umeyama(model[valid], measured[valid], with_scale=True)[2] if valid.sum() >= 3 else float("nan")
    reg = RegistrationResult("pnp", pose, detection, corners, res, np.ones(len(ids), dtype=bool), reproj,
                             scale, front)
    if reg.reprojection_rms_px > tolerances.pnp_max_reprojection_px:
        _refuse(reg, bundle, intrinsics, tolerances.pnp_max_reprojection_px,
                f"the corner reprojection RMS {reg.reprojection_rms_px:.2f} px", tolerances, marker_corners)
    return reg
