"""The RealSense Depth Quality Tool's plane metrics, on the fixture's flat regions.

The formulas follow librealsense's ``tools/depth-quality`` (read at commit
cacc8e70, July 2025): ``depth-metrics.h`` (``plane_from_points``,
``approximate_intersection``, ``analyze_depth_image``) and
``rs-depth-quality.cpp`` (the ``model.on_frame`` callback). Per region
(the DQT's ROI), with every length in mm:

1. ``fill_rate_pct = 100 * valid pixels / ROI pixels`` (depth 0 is no data).
2. The plane is fitted to *all* valid points (``plane_from_points``: the
   centroid, and the normal from the 2x2 determinant of the scatter matrix
   that is largest, http://www.ilikebigbits.com/blog/2015/3/2/plane-from-points).
   The plane is ``n . p + d = 0`` with ``|n| = 1``; its distance from the
   camera is ``D = -d``.
3. The points are sorted by z and ``n // 200`` are dropped at each end
   (the 0.5 % trim). On the rest, ``d_i = n . p_i + d`` (+ beyond the plane).
4. ``plane_fit_rms_mm = sqrt(mean d_i^2)``;
   ``plane_fit_rms_pct = 100 * plane_fit_rms_mm / D``.
5. ``z_accuracy_pct = 100 * median_i(z_fit - GT + d_i) / GT``, where
   ``z_fit`` is the z of the fitted plane on the ray through the image centre
   ``(width / 2, height / 2)`` and GT the z of the true plane on that ray;
   the DQT's median is the upper one (``gt_errors[size / 2]``). Positive:
   the fitted plane lies beyond the truth.
6. ``subpixel_rms_px = sqrt(mean (B f / |p_i| - B f / |p_i - d_i n|)^2)``
   with B the stereo baseline and f the focal length in px: the disparity
   of each point against that of its foot on the plane. The DQT uses the
   Euclidean length |p|, though its tooltip says Z.

Deviations, all deliberate: the intersection with the centre ray is solved
in closed form (the DQT bisects to 1 m / 2^k until the interval is under
1 mm); the normal is oriented away from the camera (``d <= 0``), which is
what the DQT's determinant rule gives for the planes facing the camera that
it is used on, but not for steep ones, where the DQT's distance turns
negative and its Z accuracy flips sign; and GT is a float computed from the
fixture's true plane under a pose, not an integer typed in. The DQT's
``bf_factor`` (``baseline_mm * fx * depth_scale``) is right only for 1 mm
depth units; here everything is in mm already, so the figure is right for
any unit. What the tool itself prints is :mod:`depthfix.evaluator.metrology.dqttool`'s
(``depthfix plane`` reports both).

The regions (:func:`dqt_regions`): ``backplate`` (the backplate's front
face, the stickers excluded with ``Tolerances.dqt_sticker_margin_mm``),
``pattern-plate`` (the printed pattern plate's front face around the
window), and one per ``plate`` feature (its front face). Each is eroded by
``Tolerances.dqt_edge_margin_mm`` in the image. The pixels come from
ray-casting the reference mesh under the pose given, which should be the
colour-only pose (:func:`depthfix.evaluator.registration.pnp_pose`) for
``z_accuracy_pct`` to measure the camera rather than the registration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from depthfix.bundle import Bundle
from depthfix.camera import Intrinsics
from depthfix.pose import Pose
from depthfix.raycast import hit_window, render_depth
from depthfix.tolerances import DEFAULT_TOLERANCES, Tolerances

__all__ = ["DqtPlane", "DqtRegion", "dqt_metrics", "dqt_plane_metrics", "dqt_regions", "erode_disk",
           "plane_from_points", "temporal_noise_pct"]

_PLANE_COS = math.cos(math.radians(1.0))  # a face belongs to a region's plane within 1 degree
_ON_PLANE_MM = 0.05  # and within this of it


def plane_from_points(points_mm: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Least-squares plane through points, by the DQT's ``plane_from_points``.

    Parameters
    ----------
    points_mm : (n, 3) float, mm
        n >= 3.

    Returns
    -------
    normal : (3,) float
        Unit normal, oriented away from the origin (the camera).
    d : float, mm
        Offset: ``normal . p + d = 0`` on the plane; ``-d`` is the plane's
        distance from the origin.

    ``None`` when the points span no plane (every 2x2 determinant <= 0).

    >>> import numpy as np
    >>> n, d = plane_from_points(np.array([[0, 0, 5.0], [1, 0, 5], [0, 1, 5], [1, 1, 5]]))
    >>> n.round(6).tolist(), round(d, 6)
    ([0.0, 0.0, 1.0], -5.0)
    """
    p = np.asarray(points_mm, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 3:
        raise ValueError(f"points_mm must have shape (n >= 3, 3), got {p.shape}")
    c = p.mean(axis=0)
    q = p - c
    xx, xy, xz = q[:, 0] @ q[:, 0], q[:, 0] @ q[:, 1], q[:, 0] @ q[:, 2]
    yy, yz, zz = q[:, 1] @ q[:, 1], q[:, 1] @ q[:, 2], q[:, 2] @ q[:, 2]
    det_x, det_y, det_z = yy * zz - yz * yz, xx * zz - xz * xz, xx * yy - xy * xy
    det_max = max(det_x, det_y, det_z)
    if not det_max > 0:
        return None
    if det_max == det_x:
        direction = np.array([1.0, (xz * yz - xy * zz) / det_x, (xy * yz - xz * yy) / det_x])
    elif det_max == det_y:
        direction = np.array([(yz * xz - xy * zz) / det_y, 1.0, (xy * xz - yz * xx) / det_y])
    else:
        direction = np.array([(yz * xy - xz * yy) / det_z, (xz * xy - yz * xx) / det_z, 1.0])
    n = direction / np.linalg.norm(direction)
    d = -float(n @ c)
    if d > 0:  # orient away from the camera (see the module docstring)
        n, d = -n, -d
    return n, d


@dataclass(frozen=True, eq=False)
class DqtPlane:
    """The DQT's metrics of one region (see the module docstring).

    Attributes
    ----------
    region : str
    roi_pixels, valid_pixels : int
    points_used : int
        After the trim.
    trimmed_each_end : int
        ``valid_pixels // 200``.
    fill_rate_pct : float or None, %
    plane_normal : (3,) float or None
        Camera frame, away from the camera.
    distance_mm : float or None, mm
        ``D = -d``.
    angle_deg : float or None, degrees
        ``acos |n_z|``: the plane's tilt from facing the camera.
    plane_fit_rms_mm : float or None, mm
    plane_fit_rms_pct : float or None, %
    ground_truth_mm : float or None, mm
        z of the true plane on the centre ray.
    z_accuracy_pct : float or None, %
        + the fitted plane lies beyond the truth.
    subpixel_rms_px : float or None, px
    baseline_mm, focal_px : float or None
        What ``subpixel_rms_px`` used.
    notes : tuple of str
        Why a figure is missing.
    """

    region: str
    roi_pixels: int
    valid_pixels: int
    points_used: int = 0
    trimmed_each_end: int = 0
    fill_rate_pct: float | None = None
    plane_normal: np.ndarray | None = field(default=None, repr=False)
    distance_mm: float | None = None
    angle_deg: float | None = None
    plane_fit_rms_mm: float | None = None
    plane_fit_rms_pct: float | None = None
    ground_truth_mm: float | None = None
    z_accuracy_pct: float | None = None
    subpixel_rms_px: float | None = None
    baseline_mm: float | None = None
    focal_px: float | None = None
    notes: tuple[str, ...] = ()

    def to_json(self) -> dict[str, Any]:
        """The region's entry of ``metrics.dqt``."""
        return {"region": self.region, "roi_pixels": self.roi_pixels, "valid_pixels": self.valid_pixels,
                "points_used": self.points_used, "trimmed_each_end": self.trimmed_each_end,
                "fill_rate_pct": self.fill_rate_pct,
                "plane_normal": None if self.plane_normal is None else [float(v) for v in self.plane_normal],
                "distance_mm": self.distance_mm, "angle_deg": self.angle_deg,
                "plane_fit_rms_mm": self.plane_fit_rms_mm, "plane_fit_rms_pct": self.plane_fit_rms_pct,
                "ground_truth_mm": self.ground_truth_mm, "z_accuracy_pct": self.z_accuracy_pct,
                "subpixel_rms_px": self.subpixel_rms_px, "baseline_mm": self.baseline_mm,
                "focal_px": self.focal_px, "notes": list(self.notes)}


def _centre_ray(intrinsics: Intrinsics) -> np.ndarray:
    return intrinsics.rays(np.array([[intrinsics.width / 2.0, intrinsics.height / 2.0]]))[0]


def _z_accuracy_pct(z_fit: float, dist: np.ndarray, gt_mm: float) -> float | None:
    """The DQT's Z accuracy: the upper median of ``z_fit - GT + d_i`` over GT, %; None off the centre ray."""
    if not (math.isfinite(z_fit) and gt_mm > 0):
        return None
    errors = z_fit - gt_mm + dist
    return 100.0 * float(np.partition(errors, len(errors) // 2)[len(errors) // 2]) / gt_mm


def _subpixel_rms_px(kept: np.ndarray, dist: np.ndarray, n: np.ndarray, bf: float) -> float:
    """The DQT's subpixel RMS: each point's disparity ``bf / |p|`` against its foot's on the plane, px.

    ``kept`` (m, 3) mm are the trimmed points, ``dist`` (m,) mm their signed
    distances along the unit normal ``n``, and ``bf`` the baseline times the
    focal length, mm px.
    """
    foot = kept - dist[:, None] * n
    (x, y, z), (fx, fy, fz) = kept.T, foot.T  # |p| as np.linalg.norm(axis=1) sums it, (x^2 + y^2) + z^2: the same bits
    diff = bf / np.sqrt((x * x + y * y) + z * z) - bf / np.sqrt((fx * fx + fy * fy) + fz * fz)
    return float(np.sqrt(np.mean(diff**2)))


def dqt_plane_metrics(pixels: np.ndarray, depth_mm: np.ndarray, intrinsics: Intrinsics, *, region: str = "roi",
                      ground_truth_mm: float | None = None, baseline_mm: float | None = None,
                      focal_px: float | None = None, tolerances: Tolerances = DEFAULT_TOLERANCES,
                      rays: np.ndarray | None = None) -> DqtPlane:
    """The DQT's plane metrics of one ROI.

    Parameters
    ----------
    pixels : (n, 2) int
        Every pixel of the ROI (column, row).
    depth_mm : (n,) float, mm
        Their z; 0 or NaN for no data.
    intrinsics : Intrinsics
        Deprojection ``p = z ((u - ppx) / fx, (v - ppy) / fy, 1)`` and the
        image centre.
    region : str
        Named in the result.
    ground_truth_mm : float, optional, mm
        z of the true plane on the ray through the image centre; enables
        ``z_accuracy_pct``.
    baseline_mm : float, optional, mm
        Stereo baseline; enables ``subpixel_rms_px``.
    focal_px : float, optional, px
        The stereo focal length for ``subpixel_rms_px`` (default
        ``intrinsics.fx``, as the DQT uses the depth stream's fx; depth
        aligned to colour carries the colour fx, so pass the IR focal length
        when it is known).
    tolerances : Tolerances
        ``fit_min_points``.
    rays : (n, 3) float, optional
        ``intrinsics.rays(pixels)``, when the caller has them (a sequence's frames share the ROIs).

    Returns
    -------
    DqtPlane
    """
    uv = np.asarray(pixels, dtype=float).reshape(-1, 2)
    z = np.asarray(depth_mm, dtype=float).reshape(-1)
    if len(uv) != len(z):
        raise ValueError(f"pixels ({len(uv)}) and depth_mm ({len(z)}) differ in length")
    ok = np.isfinite(z) & (z > 0)
    roi, valid = len(z), int(ok.sum())
    base: dict[str, Any] = {"region": region, "roi_pixels": roi, "valid_pixels": valid,
                            "baseline_mm": baseline_mm, "focal_px": None}
    if roi == 0:
        return DqtPlane(**base, notes=("the region is not visible from this pose",))
    fill = 100.0 * valid / roi
    if valid < max(int(tolerances.fit_min_points), 3):
        return DqtPlane(**base, fill_rate_pct=fill,
                        notes=(f"too few points for a plane: {valid} valid pixels, need "
                               f"{max(int(tolerances.fit_min_points), 3)}",))
    pts = (intrinsics.rays(np.compress(ok, uv, axis=0)) if rays is None else np.compress(ok, rays, axis=0)) \
        * z[ok, None]
    plane = plane_from_points(pts)
    if plane is None:
        return DqtPlane(**base, fill_rate_pct=fill, notes=("the region's points span no plane",))
    n, d = plane
    distance = -d
    angle = math.degrees(math.acos(min(1.0, abs(float(n[2])))))
    denom = float(n @ _centre_ray(intrinsics))
    z_fit = -d / denom if abs(denom) > 1e-12 else float("nan")
    k = len(pts) // 200  # the 0.5 % trim at each end of z
    kept = pts[np.argsort(pts[:, 2], kind="stable")[k:len(pts) - k]]
    dist = kept @ n + d
    rms = float(np.sqrt(np.mean(dist**2)))
    notes: list[str] = []
    gt = None if ground_truth_mm is None else float(ground_truth_mm)
    z_acc = None if gt is None else _z_accuracy_pct(z_fit, dist, gt)
    if gt is not None and z_acc is None:
        notes.append("the fitted plane does not cross the centre ray; no Z accuracy")
    sub = None
    if baseline_mm is not None:
        base["focal_px"] = f = float(focal_px) if focal_px is not None else float(intrinsics.fx)
        sub = _subpixel_rms_px(kept, dist, n, float(baseline_mm) * f)
    else:
        notes.append("no baseline_mm: subpixel RMS needs the stereo baseline")
    return DqtPlane(**base, points_used=len(kept), trimmed_each_end=k, fill_rate_pct=fill, plane_normal=n,
                    distance_mm=distance, angle_deg=angle, plane_fit_rms_mm=rms,
                    plane_fit_rms_pct=100.0 * rms / distance, ground_truth_mm=gt, z_accuracy_pct=z_acc,
                    subpixel_rms_px=sub, notes=tuple(notes))


def temporal_noise_pct(depth_mm: np.ndarray) -> float | None:
    """The DQT's temporal noise of a ROI over a sequence, exactly.

    Per pixel, the population standard deviation of its readings over their
    median; the median of that over the pixels with at least two readings;
    times 100. The tool (:func:`depthfix.evaluator.metrology.dqttool.tool_temporal_noise_pct`)
    uses only its last 39 frames and counts pixels without readings as zero
    noise, which pulls its median down as the fill rate drops.

    Parameters
    ----------
    depth_mm : (k, n) float, mm
        The ROI's n pixels in each of k frames; 0 or NaN for no data.

    Returns
    -------
    float or None, %
        ``None`` when no pixel has two readings.

    >>> round(temporal_noise_pct(np.array([[600.0, 0.0], [606.0, 500.0]])), 6)
    0.497512
    """
    z = np.asarray(depth_mm, dtype=float)
    if z.ndim != 2:
        raise ValueError(f"depth_mm must have shape (k, n), got {z.shape}")
    z = np.where(np.isfinite(z) & (z > 0), z, np.nan)
    enough = np.sum(np.isfinite(z), axis=0) >= 2
    if not enough.any():
        return None
    z = z[:, enough]
    return 100.0 * float(np.median(np.nanstd(z, axis=0) / np.nanmedian(z, axis=0)))


@dataclass(frozen=True, eq=False)
class DqtRegion:
    """A flat region of the fixture as seen from a pose.

    Attributes
    ----------
    name : str
        ``backplate``, ``pattern-plate`` or a plate feature's label.
    feature : str or None
        The feature's label for plate features.
    mask : (h, w) bool
        The region's pixels, eroded.
    normal_mm : (3,) float
        The true plane's normal, fixture frame (toward the camera side).
    point_mm : (3,) float, mm
        A point of the true plane, fixture frame.
    window : (slice, slice)
        Rows and columns outside which the mask is empty (the rendering's
        hits), so its pixels are found without reading the whole image.
    """

    name: str
    feature: str | None
    mask: np.ndarray = field(repr=False)
    normal_mm: np.ndarray = field(repr=False)
    point_mm: np.ndarray = field(repr=False)
    window: tuple[slice, slice] = (slice(None), slice(None))

    def pixels(self) -> tuple[np.ndarray, np.ndarray]:
        """Rows and columns of the mask's pixels, as ``np.nonzero(mask)`` gives them (read in ``window`` only)."""
        rows, cols = self.window
        vv, uu = np.nonzero(self.mask[rows, cols])
        return vv + (rows.start or 0), uu + (cols.start or 0)

    def ground_truth_mm(self, pose: Pose, intrinsics: Intrinsics) -> float | None:
        """Z of the true plane on the ray through the image centre, camera frame, mm."""
        n = pose.R_camera_from_fixture @ self.normal_mm
        p = pose.to_camera(self.point_mm.reshape(1, 3))[0]
        ray = _centre_ray(intrinsics)
        denom = float(n @ ray)
        if abs(denom) < 1e-12:
            return None
        s = float(n @ p) / denom
        return s if s > 0 else None


def dqt_regions(bundle: Bundle, pose: Pose, intrinsics: Intrinsics, *,
                rendered: tuple[np.ndarray, np.ndarray] | None = None,
                tolerances: Tolerances = DEFAULT_TOLERANCES) -> list[DqtRegion]:
    """The fixture's flat regions seen from ``pose`` (see the module docstring).

    Parameters
    ----------
    bundle : Bundle
    pose : Pose
    intrinsics : Intrinsics
    rendered : ((h, w) float, (h, w) int), optional
        ``depthfix.raycast.render_depth(bundle.mesh, intrinsics, pose)``
        under ``pose``, when the caller has it already; rendered here otherwise.
    tolerances : Tolerances
        ``dqt_edge_margin_mm`` and ``dqt_sticker_margin_mm``.

    Returns
    -------
    list of DqtRegion
        In the order backplate, pattern plate, plate features; regions the
        bundle lacks are left out, regions out of view have an empty mask.
    """
    true_z, face = rendered if rendered is not None else render_depth(bundle.mesh, intrinsics, pose)
    shape = face.shape
    # everything below works on the rectangle that holds every hit (the rest of the image is no region)
    v0, v1, u0, u1 = hit_window(face)
    sub = (slice(v0, v1), slice(u0, u1))
    true_z, face = true_z[sub], face[sub]
    hit = face >= 0
    labels = np.full(face.shape, -1, dtype=np.int64)
    labels[hit] = bundle.face_labels[face[hit]]
    normals = np.zeros((*face.shape, 3))
    normals[hit] = np.asarray(bundle.mesh.face_normals)[face[hit]]
    cam = intrinsics.ray_window(*sub) * np.where(hit, true_z, np.nan)[..., None]
    fix = np.full(cam.shape, np.nan)
    fix[hit] = pose.to_fixture(cam[hit])
    parts = bundle.parts
    zhat = np.array([0.0, 0.0, 1.0])
    specs: list[tuple[str, str | None, int, np.ndarray, np.ndarray]] = []
    if "backplate" in parts:
        specs.append(("backplate", None, parts["backplate"], zhat, np.array([0.0, 0.0, bundle.front_z_mm])))
    if "pattern-plate" in parts:
        lab = parts["pattern-plate"]
        mesh = bundle.mesh
        sel = (bundle.face_labels == lab) & (np.asarray(mesh.face_normals) @ zhat > _PLANE_COS)
        if sel.any():
            top = float(np.asarray(mesh.vertices)[np.asarray(mesh.faces)[sel]][..., 2].max())
            specs.append(("pattern-plate", None, lab, zhat, np.array([0.0, 0.0, top])))
    for f in bundle.features:
        if f.kind == "plate" and "normal" in f.params and "center_mm" in f.params:
            nrm = np.asarray(f.params["normal"], dtype=float)
            specs.append((f.label, f.label, f.face_label, nrm / np.linalg.norm(nrm),
                          np.asarray(f.params["center_mm"], dtype=float)))
    out = []
    for name, feature, lab, nrm, point in specs:
        on = hit & (labels == lab) & (normals @ nrm > _PLANE_COS)
        on &= np.abs(np.nan_to_num((fix - point) @ nrm, nan=np.inf)) < _ON_PLANE_MM
        if name == "backplate":
            for m in bundle.markers:
                lo = m.corners_mm[:, :2].min(axis=0) - tolerances.dqt_sticker_margin_mm
                hi = m.corners_mm[:, :2].max(axis=0) + tolerances.dqt_sticker_margin_mm
                inside = ((fix[..., 0] >= lo[0]) & (fix[..., 0] <= hi[0]) & (fix[..., 1] >= lo[1])
                          & (fix[..., 1] <= hi[1]))
                on &= ~inside
        if on.any():
            px = tolerances.dqt_edge_margin_mm * intrinsics.fx / float(np.median(true_z[on]))
            on = erode_disk(on, max(math.ceil(px), 0))
        mask = np.zeros(shape, dtype=bool)
        mask[sub] = on
        out.append(DqtRegion(name=name, feature=feature, mask=mask, normal_mm=nrm, point_mm=point, window=sub))
    return out


def erode_disk(mask: np.ndarray, radius_px: int) -> np.ndarray:
    """Binary erosion of ``mask`` by a disk of ``radius_px``, everything outside the mask's array off.

    The same as ``scipy.ndimage.binary_erosion(mask, structure=disk)``, with OpenCV's erosion.

    Parameters
    ----------
    mask : (h, w) bool
    radius_px : int
        The disk holds the offsets ``(dx, dy)`` with ``dx² + dy² <= radius_px²``; 0 returns ``mask``.

    Returns
    -------
    (h, w) bool
    """
    if radius_px <= 0:
        return mask
    yy, xx = np.mgrid[-radius_px:radius_px + 1, -radius_px:radius_px + 1]
    disk = ((xx**2 + yy**2) <= radius_px * radius_px).astype(np.uint8)
    return cv2.erode(mask.astype(np.uint8), disk, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)


def dqt_metrics(depth_mm: np.ndarray, intrinsics: Intrinsics, bundle: Bundle, pose: Pose, *,
                baseline_mm: float | None = None, focal_px: float | None = None,
                rendered: tuple[np.ndarray, np.ndarray] | None = None,
                tolerances: Tolerances = DEFAULT_TOLERANCES) -> dict[str, DqtPlane]:
    """The DQT's plane metrics of every flat region of the fixture.

    Parameters
    ----------
    depth_mm : (h, w) float, mm
        The capture's depth (0 or NaN for no data).
    intrinsics : Intrinsics
    bundle : Bundle
    pose : Pose
        The fixture's pose: gives the regions' pixels and the true planes
        (use the colour-only pose, see the module docstring).
    baseline_mm, focal_px : float, optional
        See :func:`dqt_plane_metrics`.
    rendered : ((h, w) float, (h, w) int), optional
        See :func:`dqt_regions`.
    tolerances : Tolerances

    Returns
    -------
    dict
        ``{region name: DqtPlane}``.
    """
    d = np.asarray(depth_mm, dtype=float)
    if d.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(f"depth_mm must have shape {(intrinsics.height, intrinsics.width)}, got {d.shape}")
    out = {}
    for reg in dqt_regions(bundle, pose, intrinsics, rendered=rendered, tolerances=tolerances):
        vv, uu = reg.pixels()
        out[reg.name] = dqt_plane_metrics(np.column_stack((uu, vv)), d[vv, uu], intrinsics, region=reg.name,
                                          ground_truth_mm=reg.ground_truth_mm(pose, intrinsics),
                                          baseline_mm=baseline_mm, focal_px=focal_px, tolerances=tolerances)
    return out
