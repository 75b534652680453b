"""Camera-frame 3D positions of the detected marker corners.

Two methods:

``default``
    Fit a plane, robustly (RANSAC, then least squares on the inliers with a
    threshold that follows the residuals' robust sigma), to the depth pixels
    inside each marker's quadrilateral: hundreds of samples on a flat sticker.
    Each subpixel corner's ray is then intersected with its marker's plane, so
    the corner keeps its subpixel position and the depth noise is averaged
    over the whole sticker.
``joint``
    As ``default``, but one plane through the depth pixels of all the
    markers together: the markers all sit on the backplate's front face, so
    the plane's tilt is fixed over the whole plate (about 140 mm) instead of
    one 20 mm sticker. It is far better conditioned when the depth noise is
    large or correlated (stereo matching at range), and assumes a flat
    backplate.
``paper``
    The published method, for comparison: truncate each corner to integer
    pixels and average the camera-frame points whose pixels lie within
    +-3 px of it. The truncation alone costs up to one pixel (about 0.65 mm
    at 610 mm), which puts a floor under every registration.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from depthfix.errors import ParameterError
from depthfix.evaluator.cloud import PixelCloud
from depthfix.evaluator.markers import Detection
from depthfix.evaluator.options import CORNER_METHODS
from depthfix.evaluator.quantiles import median
from depthfix.tolerances import DEFAULT_TOLERANCES, Tolerances

__all__ = ["PAPER_WINDOW_PX", "CornerPoints", "PlaneFit", "corner_points",
           "fit_plane"]

PAPER_WINDOW_PX = 3
"""Half-width of the published method's averaging window, px."""

_RANSAC_ITERATIONS = 64
_REFINE_ROUNDS = 3
_EDGE_MARGIN_PX = 1.0


@dataclass(frozen=True)
class PlaneFit:
    """A plane ``normal . p = offset_mm`` in the camera frame.

    Attributes
    ----------
    normal : (3,) float
        Unit normal, oriented toward the camera (negative z component).
    offset_mm : float
        Signed distance of the plane from the camera centre, mm.
    samples : int
        Valid depth pixels offered to the fit.
    inliers : int
        Pixels kept by the final fit.
    rms_mm : float
        RMS residual of the inliers, mm.
    threshold_mm : float
        Final inlier threshold, mm.
    """

    normal: np.ndarray = field(repr=False)
    offset_mm: float
    samples: int
    inliers: int
    rms_mm: float
    threshold_mm: float


@dataclass(frozen=True)
class CornerPoints:
    """3D corners of the detected markers, one row per corner.

    Attributes
    ----------
    method : str
        ``"default"`` or ``"paper"``.
    marker_ids : (k,) int
        The marker of each corner.
    corner_index : (k,) int
        0..3 in OpenCV order.
    pixels : (k, 2) float, px
        The detected subpixel corners.
    points_mm : (k, 3) float, mm
        Camera-frame corners; NaN where the method found no depth.
    planes : dict
        ``{marker id: PlaneFit}`` for the default method.
    unusable : dict
        ``{marker id: reason}`` for detected markers without 3D corners.
    """

    method: str
    marker_ids: np.ndarray
    corner_index: np.ndarray
    pixels: np.ndarray = field(repr=False)
    points_mm: np.ndarray = field(repr=False)
    planes: dict[int, PlaneFit] = field(default_factory=dict)
    unusable: dict[int, str] = field(default_factory=dict)

    @property
    def valid(self) -> np.ndarray:
        """(k,) bool: corners with a finite 3D position."""
        return np.isfinite(self.points_mm).all(axis=1)

    @property
    def usable_ids(self) -> tuple[int, ...]:
        """Markers with all four corners in 3D."""
        ids = []
        for mid in dict.fromkeys(self.marker_ids.tolist()):
            if mid not in self.unusable and self.valid[self.marker_ids == mid].all():
                ids.append(int(mid))
        return tuple(ids)


def _plane_lsq(p: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane: the normal is the scatter matrix's eigenvector of the smallest eigenvalue.

    (What the SVD of the centred points gives, ``vt[2]``, from a 3 x 3
    eigenproblem instead of an n x 3 decomposition.)
    """
    c = p.mean(axis=0)
    x = p - c
    _, vectors = np.linalg.eigh(x.T @ x)
    n = vectors[:, 0]
    if n[2] > 0:
        n = -n
    return n, float(n @ c)


def fit_plane(points_mm: np.ndarray, rng: np.random.Generator,
              tolerances: Tolerances = DEFAULT_TOLERANCES) -> PlaneFit:
    """Robust plane through camera-frame points: RANSAC, then refined least squares.

    Parameters
    ----------
    points_mm : (n, 3) float, mm
        n >= 3 finite points.
    rng : numpy.random.Generator
        For the RANSAC samples.
    tolerances : Tolerances
        ``corner_plane_inlier_mm`` floors the inlier threshold.

    Returns
    -------
    PlaneFit

    Examples
    --------
    Points on the plane z = 600 with one far outlier:

    >>> rng = np.random.default_rng(0)
    >>> pts = np.column_stack((rng.uniform(-10, 10, (50, 2)), np.full(50, 600.0)))
    >>> pts[0, 2] = 650.0
    >>> fit = fit_plane(pts, rng)
    >>> bool(np.allclose(fit.normal, [0, 0, -1])), round(fit.offset_mm, 6), fit.inliers
    (True, -600.0, 49)
    """
    p = np.asarray(points_mm, dtype=float)
    n_pts = len(p)
    if p.ndim != 2 or p.shape[1] != 3 or n_pts < 3:
        raise ValueError(f"need (n >= 3, 3) points, got {p.shape}")
    floor = tolerances.corner_plane_inlier_mm
    # RANSAC: score each 3-point hypothesis by its inlier count at the floor threshold
    idx = rng.integers(0, n_pts, size=(_RANSAC_ITERATIONS, 3))
    a, b, c = p[idx[:, 0]], p[idx[:, 1]], p[idx[:, 2]]
    nrm = np.cross(b - a, c - a)
    length = np.linalg.norm(nrm, axis=1)
    ok = length > 1e-9
    best_mask = np.ones(n_pts, dtype=bool)
    if ok.any():
        nrm = nrm[ok] / length[ok, None]
        off = np.einsum("ij,ij->i", nrm, a[ok])
        res = nrm @ np.ascontiguousarray(p.T)  # (m, n), one row a hypothesis; in place: no (m, n) temporaries
        res -= off[:, None]
        inlier = np.abs(res, out=res) < floor
        best_mask = inlier[int(np.argmax(inlier.sum(axis=1)))]
        if best_mask.sum() < 3:
            best_mask = np.ones(n_pts, dtype=bool)
    mask = best_mask
    normal, offset = _plane_lsq(p[mask])
    threshold = floor
    for _ in range(_REFINE_ROUNDS):
        r = p @ normal - offset
        sigma = 1.4826 * median(np.abs(r - median(r)))  # np.median's bits
        threshold = max(floor, 3.0 * sigma)
        new_mask = np.abs(r) < threshold
        if new_mask.sum() < 3:
            break
        same = np.array_equal(new_mask, mask)
        mask = new_mask
        normal, offset = _plane_lsq(p[mask])
        if same:
            break
    r = p[mask] @ normal - offset
    return PlaneFit(normal=normal, offset_mm=offset, samples=n_pts, inliers=int(mask.sum()),
                    rms_mm=float(np.sqrt(np.mean(r**2))), threshold_mm=threshold)


def _quad_mask(quad: np.ndarray, u0: int, v0: int, shape: tuple[int, int], margin_px: float) -> np.ndarray:
    """Pixels whose centres lie inside the convex quad, at least ``margin_px`` from its edges."""
    vv, uu = np.ogrid[v0:v0 + shape[0], u0:u0 + shape[1]]  # broadcast: the same arithmetic per pixel
    inside = np.ones(shape, dtype=bool)
    # orientation of the quad (image y points down; both windings are accepted)
    x, y = quad[:, 0], quad[:, 1]
    sign = np.sign(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) or 1.0
    for i in range(4):
        a, b = quad[i], quad[(i + 1) % 4]
        e = b - a
        length = float(np.hypot(*e)) or 1.0
        # signed distance to the edge line, positive inside
        dist = sign * (e[0] * (vv - a[1]) - e[1] * (uu - a[0])) / length
        inside &= dist >= margin_px
    return inside


def _default(detection: Detection, cloud: PixelCloud, rng: np.random.Generator,
             tolerances: Tolerances, joint: bool = False
             ) -> tuple[np.ndarray, dict[int, PlaneFit], dict[int, str]]:
    k = cloud.intrinsics
    pts = np.full((4 * len(detection.markers), 3), np.nan)
    planes: dict[int, PlaneFit] = {}
    unusable: dict[int, str] = {}
    samples_by_marker: dict[int, np.ndarray] = {}
    for m in detection.markers:
        q = m.corners_px
        u0, v0 = (int(np.floor(q.min(axis=0)[i])) for i in (0, 1))
        u1, v1 = (int(np.ceil(q.max(axis=0)[i])) + 1 for i in (0, 1))
        u0, v0, u1, v1 = cloud.clip((u0, v0, u1, v1))
        patch = cloud.patch((u0, v0, u1, v1))
        if patch.size == 0:
            unusable[m.id] = "lies outside the depth image"
            continue
        mask = _quad_mask(q, u0, v0, patch.shape[:2], _EDGE_MARGIN_PX) & np.isfinite(patch[..., 2])
        samples = patch[mask]
        if len(samples) < tolerances.corner_plane_min_samples:
            unusable[m.id] = (f"has only {len(samples)} valid depth pixels inside its outline "
                              f"(need {tolerances.corner_plane_min_samples})")
            continue
        samples_by_marker[m.id] = samples
    if joint and samples_by_marker:
        shared = fit_plane(np.concatenate(list(samples_by_marker.values())), rng, tolerances)
        planes = dict.fromkeys(samples_by_marker, shared)
    else:
        planes = {mid: fit_plane(smp, rng, tolerances) for mid, smp in samples_by_marker.items()}
    for j, m in enumerate(detection.markers):
        plane = planes.get(m.id)
        if plane is None:
            continue
        rays = k.rays(np.asarray(m.corners_px, dtype=float).reshape(-1, 2))
        denom = rays @ plane.normal
        if np.any(np.abs(denom) < 1e-6):
            unusable[m.id] = "is seen edge-on"
            del planes[m.id]
            continue
        pts[4 * j:4 * j + 4] = rays * (plane.offset_mm / denom)[:, None]
    return pts, planes, unusable


def _paper(detection: Detection, cloud: PixelCloud) -> tuple[np.ndarray, dict[int, str]]:
    h = PAPER_WINDOW_PX
    pts = np.full((4 * len(detection.markers), 3), np.nan)
    unusable: dict[int, str] = {}
    for j, m in enumerate(detection.markers):
        for c in range(4):
            # the published code truncates with int() and matches floor(projection) within +-3 px
            u, v = (int(x) for x in m.corners_px[c])
            patch = cloud.patch((u - h, v - h, u + h + 1, v + h + 1)).reshape(-1, 3)
            patch = patch[np.isfinite(patch[:, 2])]
            if len(patch):
                pts[4 * j + c] = patch.mean(axis=0)
        if not np.isfinite(pts[4 * j:4 * j + 4]).all():
            unusable[m.id] = "has a corner without depth within 3 px"
    return pts, unusable


def corner_points(detection: Detection, cloud: PixelCloud, method: str = "default", seed: int = 0,
                  tolerances: Tolerances = DEFAULT_TOLERANCES) -> CornerPoints:
    """Camera-frame 3D corners of every detected marker.

    Parameters
    ----------
    detection : Detection
    cloud : PixelCloud
        The observed depth, pixel-aligned with the image the markers came from.
    method : {"default", "joint", "paper"}
        See the module docstring.
    seed : int
        Seed of the RANSAC samples (default method).
    tolerances : Tolerances

    Returns
    -------
    CornerPoints

    Examples
    --------
    >>> from depthfix.bundle import load_bundle
    >>> from depthfix.capture import read_capture
    >>> from depthfix.evaluator.markers import detect_markers
    >>> bundle, capture = load_bundle(bundle_path), read_capture(capture_path)
    >>> det = detect_markers(capture.color, bundle)
    >>> cp = corner_points(det, PixelCloud.from_depth(capture.depth_mm, capture.intrinsics))
    >>> cp.usable_ids, cp.points_mm.shape
    ((231, 123, 114, 141), (16, 3))
    >>> truth = capture.truth.pose.to_camera(bundle.marker(231).corners_mm)  # the exact corners, mm
    >>> bool(np.abs(cp.points_mm[:4] - truth).max() < 0.05)
    True
    """
    if method not in CORNER_METHODS:
        raise ParameterError("method", method, f"must be one of {', '.join(CORNER_METHODS)}")
    ids = np.repeat([m.id for m in detection.markers], 4).astype(np.int64)
    cidx = np.tile(np.arange(4), len(detection.markers)).astype(np.int64)
    pix = (np.concatenate([m.corners_px for m in detection.markers]) if detection.markers
           else np.zeros((0, 2)))
    planes: dict[int, PlaneFit] = {}
    if method in ("default", "joint"):
        pts, planes, unusable = _default(detection, cloud, np.random.default_rng(seed), tolerances,
                                         joint=method == "joint")
    else:
        pts, unusable = _paper(detection, cloud)
    return CornerPoints(method=method, marker_ids=ids, corner_index=cidx, pixels=pix, points_mm=pts,
                        planes=planes, unusable=unusable)
