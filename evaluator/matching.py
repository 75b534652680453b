"""Is this the bundle that was captured? The pattern check.

Every built-in fixture carries the same four marker ids (the published ones,
which people own printed copies of), so the markers cannot tell a capture of
the angled plates from one of the vertical cylinders: evaluated against the
wrong bundle, a capture registers perfectly and returns an RMSE of a few
millimetres that looks like a bad camera. This module catches that.

The test compares the pattern with a control that every fixture shares: the
backplate's flat front face, whose place the markers fix. Rays are cast from
the registered camera over the backplate; where a ray first meets its front
face, the measured point's distance from that face is this camera's error
here, registration included. Let ``c`` be the median of those ``|errors|``.
A cropped pattern point is *unexplained* when its ``|error|`` exceeds
``control_factor * c + floor_mm`` (5 c + 0.5 mm), and the bundle is refused
when more than ``max_unexplained_fraction`` (15 %) of the cropped points are
unexplained.

Measured on simulated captures (see :class:`MatchLimits` for the margins):

- the right bundle, 260 evaluations (the four built-ins; D415, D435 and ZED
  Mini; noise ``none``, ``stereo`` and ``sgbm`` at three seeds; 610 mm and
  1 m; corners ``default``, ``joint`` and ``paper``; ``umeyama`` and ``pnp``):
  at most 10.7 % unexplained (spheres, D415 SGBM, paper corners); under
  ``none`` and ``stereo`` noise at 610 mm at most 0.01 %;
- a wrong bundle, each of the 12 wrong pairings of the built-ins under
  ``none`` and ``stereo`` noise at 610 mm (D415 and D435): at least 21.9 %
  (angled plates against horizontal cylinders, D435; 40 % with the D415),
  so every one is refused; through SGBM or ZED Mini noise or at 1 m, 76 % of
  the 132 wrong evaluations are.

The backplate sees noise and a wrong depth scale but not a sideways
registration error, which moves a pattern's edges and not a flat face; SGBM's
edge fattening does the same. Those inflate a right bundle's unexplained share
(the 10.7 %) and set how far the limit must stay from it.

**A camera that smooths its edges.** A spatial or hole-filling filter blurs
depth laterally: near a step each pixel reads a mix of the near and the far
surface, a depth no point of the mesh has, so a filtered capture of the right
fixture left 21-85 % of its points unexplained under 0.7-2.5 px of blur. The
check therefore models the camera as the reference seen through a lateral
point-spread function, measured from the capture itself: the reference's depth
is ray-cast from the registered camera over the pattern, blurred by a Gaussian
of ``s`` pixels (normalised over the pixels the mesh covers, the convolution
:mod:`depthfix.simulator.blur` applies), for ``s`` from 0 to
``max_edge_spread_px``; a point is explained when its distance to the mesh, or
its depth's difference from the blurred reference, is within the threshold, and
the spread that explains the most points is the measured edge spread
(``edge_spread_px`` in ``result.json``). A blur cannot make a pattern that is
not there: a wrong bundle's reference, blurred by any spread, still differs
from the capture wherever the two patterns differ.

**The spread a camera can have.** A spatial filter that spreads a camera's
edges also correlates its noise: white noise through a Gaussian of ``s`` px
has a correlation ``exp(-1 / (4 s^2))`` between neighbouring pixels. The
backplate's errors at neighbouring pixels give that correlation (robust
variances of the errors and of their differences, a depth unit's rounding
``q^2 / 12`` taken out), and the spreads searched stop at
``spread_cap_factor`` (1.5) times the width it implies
(:func:`spatial_spread_px`), when noise rather than rounding dominates the
backplate (median error above a tenth of ``floor_mm``). A sharp camera with
noise is thus not credited with a blur it does not have.

**Seeing through a solid pattern.** A capture can also contradict a bundle
where the bundle has no point to compare: a pixel whose ray meets the
reference's surface, with no opening of the mesh within four widest spreads
(so no blur of the room behind an opening reaches it), where the capture sees
more than the threshold behind the backplate's back face, sees the room
through a pattern the bundle says is solid. Each such pixel counts as an
unexplained point (:func:`see_through_pixels`): any capture with openings read
as the ``siemens-star`` bundle, whose base plate closes the window, is refused.

Measured over the five built-ins' 25 pairings, D415 at 610 mm, blur 0.5, 1.5
and 3 px, Gaussian noise 0 and 1 mm, tilt 0 and 10 deg about y (300
evaluations): a right bundle leaves at most 6.6 % unexplained (angled plates,
3 px, noise-free; the sharp check left up to 85 %), a wrong one at least
18.5 % (the star read as horizontal cylinders, 0.5 px and 1 mm: its relief
lies within the 3.9 mm that 1 mm of noise allows of the cylinders' surfaces),
so every one is refused; among the four other built-ins at least 35.6 %
(angled plates as vertical cylinders, 0.5 px, 1 mm, 10 deg; the sharp check
left 29.3 % in the closest case), any other read as the star at least 32.6 %.
Without blur, D415 SGBM at 610 mm (seed 1): right bundles 0.4-7.6 % (the
sharp check 7.6-14.9 %), but vertical cylinders read as horizontal ones leave
14.9 % and are accepted (the sharp check 23.1 %): SGBM's correlated errors let
the search model its edge fattening as a blur, which also smooths a wrong
reference; D435 stereo noise is white, the cap leaves the sharp check
(18.5 % or more wrong, 3.4 % right).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np

from depthfix.bundle import Bundle
from depthfix.errors import DepthfixError
from depthfix.evaluator.cloud import PixelCloud
from depthfix.evaluator.options import MatchLimits
from depthfix.pose import Pose
from depthfix.raycast import cast_rays, pixel_rays
from depthfix.simulator.blur import gaussian_blur

__all__ = ["PatternCheck", "PatternMismatchError", "backplate_errors", "blurred_depth_residuals", "check_pattern",
           "max_filter", "see_through_pixels", "spatial_spread_px"]

_FRONT_NORMAL_Z = math.cos(math.radians(1.0))
_ON_FRONT_MM = 1e-3


@dataclass(frozen=True)
class PatternCheck:
    """The outcome of :func:`check_pattern`.

    Attributes
    ----------
    limits : MatchLimits
    control_pixels : int
        Backplate pixels whose error was measured.
    control_mm : float, mm
        The ``control_quantile`` of their ``|error|`` (NaN when unchecked).
    points : int
        Cropped pattern points.
    unexplained : int
        Of those, the points beyond :attr:`threshold_mm`.
    allowed : bool
        The caller accepted a mismatch (``allow_mismatch``).
    skipped : str or None
        Why the check could not be made, if it could not.
    edge_spread_px : float, pixels
        The lateral blur (a Gaussian's sigma) of the reference that explains
        the most points: the camera's measured edge spread (0: sharp).
    """

    limits: MatchLimits
    control_pixels: int
    control_mm: float
    points: int
    unexplained: int
    allowed: bool = False
    skipped: str | None = None
    edge_spread_px: float = 0.0

    @property
    def threshold_mm(self) -> float:
        """``|error|`` beyond which a pattern point is unexplained, mm."""
        return self.limits.control_factor * self.control_mm + self.limits.floor_mm

    @property
    def unexplained_fraction(self) -> float:
        """Share of the cropped points that are unexplained (NaN when unchecked)."""
        return self.unexplained / self.points if self.points and self.skipped is None else float("nan")

    @property
    def mismatch(self) -> bool:
        """Whether the capture does not look like the bundle's pattern."""
        return self.skipped is None and self.unexplained_fraction > self.limits.max_unexplained_fraction

    def allow(self) -> PatternCheck:
        """The same check, with the mismatch accepted by the caller."""
        return PatternCheck(self.limits, self.control_pixels, self.control_mm, self.points, self.unexplained,
                            True, self.skipped, self.edge_spread_px)

    def describe(self) -> str:
        """One sentence with the numbers."""
        if self.skipped is not None:
            return f"the pattern check was skipped: {self.skipped}"
        return (f"{100 * self.unexplained_fraction:.1f} % of the {self.points:,} cropped points lie farther than "
                f"{self.threshold_mm:.2f} mm from the pattern{self._spread_text()} ({self.limits.control_factor:g} x "
                f"{self.control_mm:.2f} mm, the camera's {_quantile_name(self.limits.control_quantile)} error "
                f"on the backplate, + {self.limits.floor_mm:g} mm); the limit is "
                f"{100 * self.limits.max_unexplained_fraction:g} %")

    def _spread_text(self) -> str:
        return (f" blurred by {self.edge_spread_px:g} px, the capture's measured edge spread,"
                if self.edge_spread_px > 0 else "")

    def to_json(self) -> dict[str, Any]:
        """The ``pattern_check`` entry of ``result.json``."""
        def r(x: float) -> float | None:
            return round(float(x), 6) if math.isfinite(x) else None

        return {"checked": self.skipped is None, "skipped": self.skipped, "control_pixels": self.control_pixels,
                "control_mm": r(self.control_mm), "threshold_mm": r(self.threshold_mm), "points": self.points,
                "unexplained": self.unexplained, "unexplained_fraction": r(self.unexplained_fraction),
                "mismatch": self.mismatch, "allowed_mismatch": self.allowed, "limits": asdict(self.limits),
                "edge_spread_px": self.edge_spread_px}


def _quantile_name(q: float) -> str:
    return "median" if q == 0.5 else f"{100 * q:g}th-percentile"


class PatternMismatchError(DepthfixError):
    """The capture does not show the bundle's pattern (most likely the wrong ``--fixture``).

    Parameters
    ----------
    check : PatternCheck
    fixture : str
        The bundle's name.
    """

    def __init__(self, check: PatternCheck, fixture: str):
        self.check = check
        self.fixture = fixture
        super().__init__(
            f"the capture does not look like fixture {fixture!r}: {check.describe()}",
            hint="is --fixture the bundle of the fixture in the picture? every built-in carries the same marker "
                 "ids, so the markers cannot tell them apart; if it is the right one, --allow-mismatch "
                 "(allow_mismatch=True) evaluates anyway and records it in result.json")


def _front_faces(bundle: Bundle) -> tuple[np.ndarray, np.ndarray] | None:
    """``(mask of the backplate's front faces, their vertices (k, 3) mm)``, or None without any."""
    label = bundle.parts.get("backplate")
    if label is None:
        return None
    mesh = bundle.mesh
    sel = np.flatnonzero(bundle.face_labels == label)
    sel = sel[np.asarray(mesh.face_normals)[sel, 2] > _FRONT_NORMAL_Z]
    tri = np.asarray(mesh.vertices)[np.asarray(mesh.faces)[sel]]
    on = np.abs(tri[:, :, 2] - bundle.front_z_mm).max(axis=1) < _ON_FRONT_MM
    if not on.any():
        return None
    front = np.zeros(len(mesh.faces), dtype=bool)
    front[sel[on]] = True
    return front, tri[on].reshape(-1, 3)


def backplate_errors(bundle: Bundle, pose: Pose, cloud: PixelCloud, max_rays: int = 4000,
                     pair: bool = False) -> np.ndarray:
    """The measured points' distances from the backplate's front face, where the camera sees it.

    Parameters
    ----------
    bundle : Bundle
    pose : Pose
        The registration.
    cloud : PixelCloud
        The observed depth.
    max_rays : int
        Rays cast at most, on a regular pixel grid over the backplate.
    pair : bool
        Also measure each grid pixel's right-hand neighbour.

    Returns
    -------
    (n,) float, mm
        Signed distance of each measured point from the face its pixel's ray
        first hits (+ toward the camera), for pixels that should see the
        front face and have depth; with ``pair``, ``(2, n)``: the pixels' and
        their neighbours', where both do.

    Examples
    --------
    >>> from depthfix.bundle import load_bundle
    >>> from depthfix.capture import read_capture
    >>> bundle, capture = load_bundle(bundle_path), read_capture(capture_path)
    >>> e = backplate_errors(bundle, capture.truth.pose, PixelCloud.from_depth(capture.depth_mm, capture.intrinsics))
    >>> len(e) > 500, float(np.abs(e).max()) < 0.06  # depth quantised to 0.1 mm
    (True, True)
    """
    found = _front_faces(bundle)
    if found is None:
        return np.zeros((2, 0)) if pair else np.zeros(0)
    front, vertices = found
    cam = pose.to_camera(vertices)
    if np.any(cam[:, 2] <= 0):
        return np.zeros((2, 0)) if pair else np.zeros(0)
    uv = cloud.intrinsics.project(cam)
    u0, v0, u1, v1 = cloud.clip((int(np.floor(uv[:, 0].min())), int(np.floor(uv[:, 1].min())),
                                 int(np.ceil(uv[:, 0].max())) + 1, int(np.ceil(uv[:, 1].max())) + 1))
    if u1 <= u0 or v1 <= v0:
        return np.zeros((2, 0)) if pair else np.zeros(0)
    stride = max(1, math.ceil(math.sqrt((u1 - u0) * (v1 - v0) / max_rays)))
    vv, uu = np.mgrid[v0:v1:stride, u0:u1:stride]
    pix = np.column_stack((uu.ravel(), vv.ravel()))
    if pair:
        pix = pix[pix[:, 0] + 1 < cloud.size[0]]
        e0 = _front_errors(bundle, pose, cloud, pix, front)
        e1 = _front_errors(bundle, pose, cloud, pix + np.array([1, 0]), front)
        both = np.isfinite(e0) & np.isfinite(e1)
        return np.stack((e0[both], e1[both]))
    e = _front_errors(bundle, pose, cloud, pix, front)
    return e[np.isfinite(e)]


def _front_errors(bundle: Bundle, pose: Pose, cloud: PixelCloud, pix: np.ndarray, front: np.ndarray) -> np.ndarray:
    """(n,) float, mm: each pixel's measured distance from the front face its ray meets; NaN where none."""
    out = np.full(len(pix), np.nan)
    d = pixel_rays(cloud.intrinsics, pix.astype(float)) @ pose.R_camera_from_fixture
    origin = np.broadcast_to(pose.camera_center_mm, d.shape)
    hits = cast_rays(bundle.mesh, origin, d)
    on_front = hits.hit.copy()
    on_front[on_front] = front[hits.face[on_front]]
    if not on_front.any():
        return out
    measured = cloud.points_at(pix[on_front])
    good = np.isfinite(measured).all(axis=1)
    at = hits.points(origin, d)[on_front][good]
    normal = np.asarray(bundle.mesh.face_normals)[hits.face[on_front][good]]
    idx = np.flatnonzero(on_front)[good]
    out[idx] = np.einsum("ij,ij->i", pose.to_fixture(measured[good]) - at, normal)
    return out


def spatial_spread_px(pairs_mm: np.ndarray, white_var_mm2: float = 0.0) -> float:
    """The Gaussian filter width that the correlation of neighbouring pixels' errors implies, pixels.

    Parameters
    ----------
    pairs_mm : (2, n) float, mm
        Backplate errors at pixels and at their right-hand neighbours
        (:func:`backplate_errors` with ``pair=True``).
    white_var_mm2 : float, mm²
        Variance added after the filter, independent per pixel (a depth
        unit's rounding, ``q² / 12``): taken out before the correlation.

    Returns
    -------
    float, pixels
        White noise through a Gaussian of sigma ``s`` px has a correlation
        ``rho = exp(-1 / (4 s^2))`` between neighbours (estimated from robust
        variances of the errors and of their differences), so
        ``s = sqrt(-1 / (4 ln rho))``; 0 for uncorrelated errors, infinite
        when they are perfectly correlated or too few to tell.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> from scipy.ndimage import gaussian_filter1d
    >>> e = gaussian_filter1d(rng.normal(size=200_000), 2.0)
    >>> round(spatial_spread_px(np.stack((e[:-1], e[1:]))), 1)
    2.0
    """
    if pairs_mm.shape[1] < 3:
        return math.inf
    # Robust scales (1.4826 MAD): the pixels beside the backplate's edges, where a blur mixes in the room, are
    # outliers. Var(e1 - e0) = 2 var (1 - rho).
    var = _robust_var(pairs_mm.ravel()) - white_var_mm2
    if var <= 0:
        return math.inf
    rho = 1 - _robust_var(pairs_mm[1] - pairs_mm[0]) / (2 * var)
    if rho <= 0:
        return 0.0
    return math.inf if rho >= 1 else math.sqrt(-1 / (4 * math.log(rho)))


def _robust_var(x: np.ndarray) -> float:
    """The variance from the median absolute deviation (a normal distribution's, 1.4826 MAD squared)."""
    return float((1.4826 * np.median(np.abs(x - np.median(x)))) ** 2)


def _spreads(lim: MatchLimits) -> np.ndarray:
    """The edge spreads searched, pixels: 0, step, 2 step, ... up to ``max_edge_spread_px``."""
    k = math.floor(lim.max_edge_spread_px / lim.edge_spread_step_px + 1e-9)
    return np.arange(k + 1) * lim.edge_spread_step_px


def blurred_depth_residuals(bundle: Bundle, pose: Pose, cloud: PixelCloud, pixels: np.ndarray,
                            spreads_px: np.ndarray) -> np.ndarray | None:
    """How far each measured depth lies outside what the reference, blurred laterally by each spread, allows.

    The reference's depth is ray-cast from ``pose`` over the pixels around
    the points. Through the pattern's openings the camera sees the room (a
    wall, a table) at a depth the bundle does not know, and a blur mixes it
    into the pattern's edges: there the background is bounded, between the
    backplate's back face (fixture z = 0) and the farthest depth the capture
    shows behind it within three spreads (a grey dilation; the capture's own
    background beside an edge is pulled toward the pattern by the very blur
    being modelled). Blurring is linear in the depth, so the blurred reference
    lies between the blurs of those two bounds; where the footprint meets no
    opening the two coincide and the test is exact.

    Parameters
    ----------
    bundle : Bundle
    pose : Pose
        The registration.
    cloud : PixelCloud
        The observed depth (an organised depth image).
    pixels : (n, 2) int
        The cropped points' pixels (columns, rows).
    spreads_px : (k,) float, pixels
        Gaussian sigmas; 0 is the sharp reference.

    Returns
    -------
    (k, n) float, mm, or None
        ``z_measured`` minus the nearest depth of that interval (0 inside it;
        NaN where the footprint meets nothing known); None for a cloud that is
        not a depth image.

    Examples
    --------
    A noise-free capture is its own sharp reference, to the 0.1 mm depth step:

    >>> from depthfix.bundle import load_bundle
    >>> from depthfix.capture import read_capture
    >>> bundle, capture = load_bundle(bundle_path), read_capture(capture_path)
    >>> cloud = PixelCloud.from_depth(capture.depth_mm, capture.intrinsics)
    >>> pix = np.array([[640, 360], [600, 380]])
    >>> r = blurred_depth_residuals(bundle, capture.truth.pose, cloud, pix, np.array([0.0, 2.0]))
    >>> r.shape, bool(np.abs(r[0]).max() < 0.06)
    ((2, 2), True)
    """
    pix = np.asarray(pixels, dtype=np.int64).reshape(-1, 2)
    if cloud.depth_mm is None or len(pix) == 0:
        return None
    pad = math.ceil(4 * float(np.max(spreads_px, initial=0.0))) + 1  # the kernel's reach
    (v0, u0), hit, surface, back = _reference_depth(bundle, pose, cloud, pix, pad)
    z_seen = cloud.depth_mm[v0:v0 + hit.shape[0], u0:u0 + hit.shape[1]]
    with np.errstate(invalid="ignore"):
        seen = np.where(~hit & (z_seen > back), z_seen, -np.inf)
    z_meas = cloud.depth_mm[pix[:, 1], pix[:, 0]]
    at = (pix[:, 1] - v0, pix[:, 0] - u0)
    out = np.empty((len(spreads_px), len(pix)))
    for i, s in enumerate(np.asarray(spreads_px, dtype=float)):
        far = max_filter(seen, 2 * math.ceil(3 * s) + 1) if s > 0 else seen
        opening = ~hit & np.isfinite(far) & np.isfinite(back)
        w = (hit | opening).astype(float)
        bounds = []
        for bg in (back, far):
            depth = np.where(hit, surface, np.where(opening, bg, 0.0))
            with np.errstate(invalid="ignore", divide="ignore"):
                bounds.append(gaussian_blur(depth, s)[at] / gaussian_blur(w, s)[at])
        lo, hi = bounds
        out[i] = z_meas - np.clip(z_meas, lo, hi)
    return out


def _reference_depth(bundle: Bundle, pose: Pose, cloud: PixelCloud, pix: np.ndarray, pad: int
                     ) -> tuple[tuple[int, int], np.ndarray, np.ndarray, np.ndarray]:
    """The reference ray-cast over the pixels' rectangle grown by ``pad``.

    Returns its corner ``(v0, u0)`` and, per pixel, whether a ray meets the
    mesh, its depth there (0 where not) and the depth of the back face.
    """
    u0, v0, u1, v1 = cloud.clip((int(pix[:, 0].min()) - pad, int(pix[:, 1].min()) - pad,
                                 int(pix[:, 0].max()) + pad + 1, int(pix[:, 1].max()) + pad + 1))
    vv, uu = np.mgrid[v0:v1, u0:u1]
    uv = np.column_stack((uu.ravel(), vv.ravel())).astype(float)
    d = pixel_rays(cloud.intrinsics, uv) @ pose.R_camera_from_fixture  # z = 1 in the camera: t is the depth
    origin = pose.camera_center_mm
    hits = cast_rays(bundle.mesh, origin, d)
    hit = hits.hit.reshape(vv.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        back = np.where(d[:, 2] < 0, -origin[2] / d[:, 2], np.nan).reshape(vv.shape)
    return (v0, u0), hit, np.where(hit, hits.t.reshape(vv.shape), 0.0), back


def see_through_pixels(bundle: Bundle, pose: Pose, cloud: PixelCloud, pixels: np.ndarray, reach_px: float,
                       beyond_mm: float) -> int:
    """Pixels where the camera sees through a solid part of the pattern, farther than any blur explains.

    Parameters
    ----------
    bundle : Bundle
    pose : Pose
        The registration.
    cloud : PixelCloud
        The observed depth (an organised depth image).
    pixels : (n, 2) int
        The cropped points' pixels: the pattern's rectangle.
    reach_px : float, pixels
        The widest blur modelled (a Gaussian's sigma).
    beyond_mm : float, mm
        How far behind the backplate's back face a depth must lie.

    Returns
    -------
    int
        Pixels whose ray meets the reference mesh, with no opening of the
        mesh within 4 ``reach_px`` (so no lateral blur of the room seen
        through one can reach them), where the capture's depth lies more than
        ``beyond_mm`` behind both that surface and the back face (fixture
        z = 0): the capture sees
        the room where the bundle is solid.
    """
    pix = np.asarray(pixels, dtype=np.int64).reshape(-1, 2)
    if cloud.depth_mm is None or len(pix) == 0:
        return 0
    pad = math.ceil(4 * reach_px) + 1
    (v0, u0), hit, surface, back = _reference_depth(bundle, pose, cloud, pix, pad)
    z_seen = cloud.depth_mm[v0:v0 + hit.shape[0], u0:u0 + hit.shape[1]]
    open_near = max_filter((~hit).astype(np.uint8), 2 * pad - 1).astype(bool)
    with np.errstate(invalid="ignore"):  # behind the surface the ray meets, and behind the back face
        through = ~open_near & (z_seen > np.maximum(back, surface) + beyond_mm)
    return int(np.count_nonzero(through))


def max_filter(image: np.ndarray, size: int) -> np.ndarray:
    """The maximum over a ``size`` x ``size`` square about each pixel, over the pixels inside the image.

    ``scipy.ndimage.maximum_filter`` (or ``grey_dilation``) with any border mode that repeats the image's own
    values, with OpenCV's dilation.
    """
    return cv2.dilate(np.ascontiguousarray(image), np.ones((size, size), np.uint8), borderType=cv2.BORDER_REPLICATE)


def check_pattern(bundle: Bundle, pose: Pose, cloud: PixelCloud, abs_errors_mm: np.ndarray,
                  limits: MatchLimits | None = None, pixels: np.ndarray | None = None) -> PatternCheck:
    """Compare the pattern's errors with the camera's error on the backplate.

    Parameters
    ----------
    bundle : Bundle
    pose : Pose
        The registration.
    cloud : PixelCloud
        The observed depth.
    abs_errors_mm : (n,) float, mm
        ``|signed distance|`` of each cropped point to the reference mesh.
    limits : MatchLimits, optional
    pixels : (n, 2) int, optional
        The cropped points' pixels, in the order of ``abs_errors_mm``. With
        them (and a depth image), a point is also explained by the reference
        blurred by the camera's measured edge spread; without, by the sharp
        mesh only.

    Returns
    -------
    PatternCheck
        :attr:`PatternCheck.mismatch` says whether to refuse.

    Examples
    --------
    The right bundle explains its capture; a wrong pattern does not:

    >>> from depthfix.bundle import load_bundle
    >>> from depthfix.capture import read_capture
    >>> bundle, capture = load_bundle(bundle_path), read_capture(capture_path)
    >>> cloud = PixelCloud.from_depth(capture.depth_mm, capture.intrinsics)
    >>> check_pattern(bundle, capture.truth.pose, cloud, np.full(1000, 0.02)).mismatch
    False
    >>> wrong = check_pattern(bundle, capture.truth.pose, cloud, np.r_[np.full(600, 0.02), np.full(400, 3.0)])
    >>> wrong.mismatch, wrong.unexplained_fraction
    (True, 0.4)
    """
    lim = limits or MatchLimits()
    a = np.asarray(abs_errors_mm, dtype=float)
    control = np.abs(backplate_errors(bundle, pose, cloud, lim.max_rays))
    if len(control) < lim.min_control_pixels:
        return PatternCheck(lim, len(control), float("nan"), len(a), 0,
                            skipped=f"only {len(control)} pixels of the backplate have depth "
                                    f"(need {lim.min_control_pixels}) to measure the camera's error")
    c = float(np.quantile(control, lim.control_quantile))
    threshold = PatternCheck(lim, len(control), c, len(a), 0).threshold_mm
    beyond = a > threshold
    # A camera's spatial filter correlates its noise as it spreads its edges: the spread modelled is capped at
    # what the backplate's neighbouring errors show (when noise, not quantisation, dominates them).
    spreads = _spreads(lim)
    step_mm = cloud.intrinsics.depth_scale * 1000.0 if cloud.depth_mm is not None else 0.0
    if c > lim.floor_mm / 10:
        pairs = backplate_errors(bundle, pose, cloud, lim.max_rays, pair=True)
        cap = lim.spread_cap_factor * spatial_spread_px(pairs, step_mm**2 / 12)
        spreads = spreads[spreads <= cap + 1e-9]
    residuals = None
    if pixels is not None and len(spreads) > 1:
        residuals = blurred_depth_residuals(bundle, pose, cloud, pixels, spreads)
    if residuals is None:
        unexplained, best = np.array([np.count_nonzero(beyond)]), 0
    else:
        with np.errstate(invalid="ignore"):
            unexplained = np.count_nonzero(beyond[None, :] & ~(np.abs(residuals) <= threshold), axis=1)
        best = int(np.argmin(unexplained))  # the first, i.e. the smallest spread, among equals
    if pixels is None:
        return PatternCheck(lim, len(control), c, len(a), int(unexplained[best]))
    # Where the bundle is solid far from its openings, the room seen through the pattern is unexplained too.
    through = see_through_pixels(bundle, pose, cloud, pixels, float(spreads[-1]), threshold)
    return PatternCheck(lim, len(control), c, len(a) + through, int(unexplained[best]) + through,
                        edge_spread_px=float(spreads[best]))
