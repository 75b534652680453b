"""VDI/VDE 2634 part 2 style least-squares fits of the pattern's analytic features.

Each fit takes fixture-frame points (mm) and returns the geometry with its
residuals. Orthogonal (geometric) least squares, as VDI/VDE 2634-2 uses:

sphere
    Minimise ``sum (|p_i - c| - r)^2`` over the centre c and a free radius
    r. Start: the algebraic fit ``|p|^2 = 2 c . p + (r^2 - |c|^2)`` (linear
    least squares).
cylinder
    Minimise ``sum (|(p_i - p0) x a| - r)^2`` over the axis (a point p0 and
    a unit direction a, 4 parameters) and r. Start: the axis along the points'
    first principal direction, then the algebraic (Kasa) circle fit of the
    points projected onto the plane across it.
plane
    Total least squares: the normal is the right singular vector of the
    centred points with the smallest singular value (closed form).

Solver (sphere and cylinder): Newton's method on the analytic residuals,
Levenberg-Marquardt where it fails, to round-off
(:func:`~depthfix.evaluator.metrology.fitsolver.minimise`); the cylinder is
re-parameterised about the current axis at every step (two turns of the axis
across it, two shifts of its point, the radius). A fit converged when the
solver did, with finite parameters.
Residuals are signed, + outside the sphere or cylinder (or in
front of the plane, along its normal).

Form and flatness (:func:`form_range`): up to ``floor(0.003 n)`` points with
the largest absolute residual are excluded (VDI/VDE 2634-2 allows up to
0.3 %, ``Tolerances.fit_form_exclusion_fraction``), the fit is repeated on
the rest, and the range ``max - min`` of the remaining residuals is the form
error (PF) or flatness (F). The size, centre, axis and angle come from the
same repeated fit.

Conditioning: from one viewpoint only a cap of a sphere (an arc of a
cylinder) is seen. The half-angle of the cap is the largest angle (99th
percentile) between a point's radial direction and their mean; under
``Tolerances.fit_min_arc_deg`` the radius cannot be told from the centre's
distance and the fit reports no size. The per-feature orchestration and the
figures VDI/VDE 2634-2 defines live in :mod:`depthfix.evaluator.metrology.featurefits`.

>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> u = rng.normal(size=(500, 3))
>>> u[:, 2] = np.abs(u[:, 2])   # the half facing +z
>>> pts = [1.0, 2.0, 3.0] + 5.0 * u / np.linalg.norm(u, axis=1, keepdims=True)
>>> s = fit_sphere(pts)
>>> s.converged, round(s.radius_mm, 9), np.round(s.center_mm, 9).tolist()
(True, 5.0, [1.0, 2.0, 3.0])
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from depthfix.evaluator.metrology.fitsolver import Model, minimise, standard_error
from depthfix.evaluator.quantiles import percentiles

__all__ = ["CylinderFit", "PlaneFit", "RadialFit", "SphereFit", "arc_half_angle_deg", "fit_cylinder", "fit_plane",
           "fit_sphere", "form_range", "orthonormal_basis"]



def _points(points_mm: Any, minimum: int) -> np.ndarray:
    p = np.asarray(points_mm, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points_mm must have shape (n, 3), got {p.shape}")
    if len(p) < minimum:
        raise ValueError(f"a fit needs at least {minimum} points, got {len(p)}")
    if not np.isfinite(p).all():
        raise ValueError("points_mm must be finite")
    return p


def _basis(a: np.ndarray) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """:func:`orthonormal_basis` in Python floats (a 3-vector's cross products cost less so than in NumPy)."""
    ax, ay, az = a.tolist()
    hx, hy = (1.0, 0.0) if abs(ax) < 0.9 else (0.0, 1.0)
    ux, uy, uz = -az * hy, az * hx, ax * hy - ay * hx  # a x (hx, hy, 0)
    norm = math.sqrt(ux * ux + uy * uy + uz * uz)
    ux, uy, uz = ux / norm, uy / norm, uz / norm
    return (ux, uy, uz), (ay * uz - az * uy, az * ux - ax * uz, ax * uy - ay * ux)


def orthonormal_basis(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors that complete unit ``a`` to a right-handed orthonormal basis ``(e1, e2, a)``."""
    e1, e2 = _basis(np.asarray(a, dtype=float))
    return np.array(e1), np.array(e2)


def _arc_deg(u: np.ndarray) -> float:
    """:func:`arc_half_angle_deg` of unit directions ``u`` (n, d)."""
    m = u.mean(axis=0)
    norm = float(np.linalg.norm(m))
    if norm < 1e-9:
        return 180.0
    cos = np.clip(u @ (m / norm), -1.0, 1.0)
    return float(np.degrees(np.arccos(float(percentiles(cos, (1,))[0]))))


def arc_half_angle_deg(radial: np.ndarray) -> float:
    """Half-angle of the cone (arc) that holds the radial directions, degrees (99th percentile).

    Parameters
    ----------
    radial : (n, 3) or (n, 2) float
        Directions from the centre (or axis) to the points; need not be unit.
    """
    u = np.asarray(radial, dtype=float)
    return _arc_deg(u / np.linalg.norm(u, axis=1, keepdims=True))


def form_range(residuals_mm: np.ndarray, exclusion_fraction: float) -> tuple[np.ndarray, int]:
    """The points kept for form and flatness, and how many were excluded.

    Parameters
    ----------
    residuals_mm : (n,) float, mm
    exclusion_fraction : float
        Up to ``floor(fraction * n)`` points with the largest |residual| go.

    Returns
    -------
    keep : (n,) bool
    excluded : int

    >>> keep, k = form_range(np.array([0.1, -0.2, 5.0] + [0.0] * 997), 0.003)
    >>> k, bool(keep[2]), bool(keep[1])
    (3, False, False)
    """
    r = np.abs(np.asarray(residuals_mm, dtype=float))
    n = len(r)
    k = math.floor(exclusion_fraction * n + 1e-9)
    keep = np.ones(n, dtype=bool)
    if k and not np.isfinite(r).all():
        keep[np.argsort(-r, kind="stable")[:k]] = False
    elif k:  # the k largest, ties to the lowest index (a stable sort's order), by one partition
        kth = np.partition(r, n - k)[n - k]
        above = r > kth
        keep[above] = False
        keep[np.flatnonzero(r == kth)[:k - int(np.count_nonzero(above))]] = False
    return keep, k


@dataclass(frozen=True, eq=False)
class RadialFit:
    """What a sphere and a cylinder fit share.

    Attributes
    ----------
    radius_mm : float, mm
    residuals_mm : (n,) float, mm
        Distance to the centre (axis) minus r, + outside.
    converged : bool
    message : str
        The optimiser's stopping reason.
    evaluations : int
        Evaluations of the residuals and their derivatives by the solver.
    radius_se_mm : float, mm
        Standard error of the radius from the Jacobian and the residual RMS
        (NaN without redundancy).
    arc_half_angle_deg : float, degrees
        Half-angle of the cap (the arc about the axis) the points cover.
    """

    radius_mm: float
    residuals_mm: np.ndarray = field(repr=False)
    converged: bool
    message: str
    evaluations: int
    radius_se_mm: float
    arc_half_angle_deg: float

    @property
    def rms_mm(self) -> float:
        """RMS of the residuals, mm."""
        return float(np.sqrt(np.mean(self.residuals_mm**2)))


@dataclass(frozen=True, eq=False)
class SphereFit(RadialFit):
    """A least-squares sphere (and the :class:`RadialFit` fields).

    Attributes
    ----------
    center_mm : (3,) float, mm
    """

    center_mm: np.ndarray = field(default_factory=lambda: np.zeros(3))


def _sphere_model(p: np.ndarray) -> Model:
    """Residuals ``|p - c| - r``, their Jacobian in ``(c, r)`` and ``sum f Hess(f)``, of a state ``(c, r)``."""
    def model(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d = p - x[:3]
        rho = np.sqrt(np.einsum("ij,ij->i", d, d))
        f = rho - x[3]
        u = d / np.maximum(rho, 1e-300)[:, None]
        j = np.empty((len(p), 4))
        j[:, :3] = -u
        j[:, 3] = -1.0
        w = f / np.maximum(rho, 1e-300)  # Hess |p - c| = (I - u u^T) / rho
        s2 = np.zeros((4, 4))
        s2[:3, :3] = float(w.sum()) * np.eye(3) - (u * w[:, None]).T @ u
        return f, j.T @ j, j.T @ f, s2
    return model


def fit_sphere(points_mm: Any, start: tuple[np.ndarray, float] | None = None) -> SphereFit:
    """Least-squares sphere with free centre and radius (see the module docstring).

    Parameters
    ----------
    points_mm : (n, 3) float, mm
        n >= 4, not coplanar.
    start : (centre (3,), radius), optional
        Start instead of the algebraic fit.

    Returns
    -------
    SphereFit
    """
    p = _points(points_mm, 4)
    if start is None:
        a = np.column_stack((2.0 * p, np.ones(len(p))))
        sol, *_ = np.linalg.lstsq(a, np.einsum("ij,ij->i", p, p), rcond=None)
        c0 = sol[:3]
        r0 = math.sqrt(max(float(sol[3] + c0 @ c0), 1e-12))
    else:
        c0, r0 = np.asarray(start[0], dtype=float), float(start[1])

    sol = minimise(_sphere_model(p), np.r_[c0, r0], lambda x, dx: x + dx, lambda x: float(np.linalg.norm(x)))
    c, r = sol.state[:3], float(sol.state[3])
    if r < 0:  # the same sphere; keep the radius positive
        r = -r
    ok = bool(sol.converged and np.isfinite(sol.state).all())
    resid = np.linalg.norm(p - c, axis=1) - r
    return SphereFit(center_mm=c, radius_mm=r, residuals_mm=resid, converged=ok, message=sol.message,
                     evaluations=sol.evaluations, radius_se_mm=standard_error(sol.jtj, sol.residuals, 3),
                     arc_half_angle_deg=arc_half_angle_deg(p - c))


@dataclass(frozen=True, eq=False)
class CylinderFit(RadialFit):
    """A least-squares cylinder (and the :class:`RadialFit` fields).

    Attributes
    ----------
    point_mm : (3,) float, mm
        The axis point nearest the points' centroid.
    axis : (3,) float
        Unit axis direction.
    """

    point_mm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))


def _circle_fit(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Algebraic (Kasa) circle ``x^2 + y^2 = 2 c . x + (r^2 - |c|^2)`` of centred points: ``(cx, cy, r)``.

    By its 3 x 3 normal equations (the points centred on their centroid keep them well conditioned;
    least squares where they are singular).
    """
    a = np.empty((3, len(x)))
    np.multiply(x, 2.0, out=a[0])
    np.multiply(y, 2.0, out=a[1])
    a[2] = 1.0
    b = x * x + y * y
    try:
        sol = np.linalg.solve(a @ a.T, a @ b)
    except np.linalg.LinAlgError:
        sol = np.linalg.lstsq(a.T, b, rcond=None)[0]
    cx, cy = float(sol[0]), float(sol[1])
    return cx, cy, math.sqrt(max(float(sol[2]) + cx * cx + cy * cy, 1e-12))


def _arc_rows_deg(u: np.ndarray) -> float:
    """:func:`arc_half_angle_deg` of unit directions given as rows ``u`` (d, n) (contiguous sums)."""
    m = u.mean(axis=1)
    norm = float(np.linalg.norm(m))
    if norm < 1e-9:
        return 180.0
    cos = np.clip((m / norm) @ u, -1.0, 1.0)
    return float(np.degrees(np.arccos(float(percentiles(cos, (1,))[0]))))


def _axis_frame(a: np.ndarray) -> np.ndarray:
    """``(3, 3)``: columns e1, e2, a (:func:`orthonormal_basis`)."""
    ax, ay, az = a.tolist()
    (e1x, e1y, e1z), (e2x, e2y, e2z) = _basis(a)
    return np.array([[e1x, e2x, ax], [e1y, e2y, ay], [e1z, e2z, az]])


_CylinderState = tuple[np.ndarray, np.ndarray, float, np.ndarray]  # axis point, unit axis, radius, _axis_frame(axis)


def _cylinder_model(p: np.ndarray) -> Model:
    """The cylinder's residuals about a state ``(p0, a, r, frame)``, in its local parameters.

    The parameters are ``(alpha, beta, s, t, r)``: the axis turned to
    ``a + alpha e1 + beta e2`` (normalised), its point moved to
    ``p0 + s e1 + t e2``. In the frame ``(e1, e2, a)`` at p0 a point has
    coordinates ``(X, Y, Z)``, and at zero parameters the distance to the axis
    is ``rho = hypot(X, Y)`` with gradient ``-(Z X, Z Y, X, Y) / rho`` and
    ``Hess(rho^2) / 2`` of entries ``Z^2 - X^2, Z^2 - Y^2, -X Y`` (turns),
    ``Z`` (turn with its shift) and ``1`` (shifts). The sums over the points
    are two matrix products: ``J^T (J, f, w J_4)`` (``w = f / rho``, J_4 the
    turns and shifts) and the w-weighted moments of ``(X, Y, Z, 1)``.
    """
    n = len(p)
    pt = np.ascontiguousarray(p.T)  # (3, n): a subtraction down a 3-wide axis costs four times a row's

    def model(state: _CylinderState) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        p0, _, r, frame = state
        t = np.empty((4, n))  # rows X, Y, Z, 1: every sum below runs along contiguous rows
        np.matmul(frame.T, pt - p0[:, None], out=t[:3])
        t[3] = 1.0
        x, y, z = t[0], t[1], t[2]
        rho = np.sqrt(x * x + y * y)
        minv = -1.0 / np.maximum(rho, 1e-300)
        f = rho - r
        w = -f * minv  # f / rho: sum f Hess(rho) = sum w (Hess(rho^2) / 2 - grad rho grad rho^T)
        k = np.empty((10, n))  # rows: J (5), f, w J_4 (4)
        zm = z * minv
        np.multiply(x, zm, out=k[0])
        np.multiply(y, zm, out=k[1])
        np.multiply(x, minv, out=k[2])
        np.multiply(y, minv, out=k[3])
        k[4] = -1.0
        k[5] = f
        np.multiply(k[:4], w, out=k[6:])
        big = k[:5] @ k.T
        (xx, xy, _, _), (_, yy, _, _), (_, _, zz, wz), (_, _, _, ws) = ((t * w) @ t.T).tolist()
        s2 = np.zeros((5, 5))
        s2[:4, :4] = np.array([[zz - xx, -xy, wz, 0.0], [-xy, zz - yy, 0.0, wz], [wz, 0.0, ws, 0.0],
                               [0.0, wz, 0.0, ws]]) - big[:4, 6:]
        return f, big[:, :5], big[:, 5], s2
    return model


def _cylinder_retract(state: _CylinderState, dx: np.ndarray) -> _CylinderState:
    """The axis turned to ``a + dx0 e1 + dx1 e2`` (normalised), its point moved by ``dx2 e1 + dx3 e2``."""
    p0, a, r, e = state
    d0, d1, d2, d3, d4 = dx.tolist()
    (e1x, e2x, _), (e1y, e2y, _), (e1z, e2z, _) = e.tolist()
    (ax, ay, az), (px, py, pz) = a.tolist(), p0.tolist()
    mx, my, mz = ax + d0 * e1x + d1 * e2x, ay + d0 * e1y + d1 * e2y, az + d0 * e1z + d1 * e2z
    norm = math.sqrt(mx * mx + my * my + mz * mz)
    turned = np.array([mx / norm, my / norm, mz / norm])
    moved = np.array([px + d2 * e1x + d3 * e2x, py + d2 * e1y + d3 * e2y, pz + d2 * e1z + d3 * e2z])
    return moved, turned, r + d4, _axis_frame(turned)


def fit_cylinder(points_mm: Any, start: tuple[np.ndarray, np.ndarray, float] | None = None) -> CylinderFit:
    """Least-squares cylinder with free axis and radius (see the module docstring).

    Parameters
    ----------
    points_mm : (n, 3) float, mm
        n >= 5.
    start : (axis point (3,), axis (3,), radius), optional
        Start instead of the principal-direction and circle fit.

    Returns
    -------
    CylinderFit

    >>> import numpy as np
    >>> t = np.linspace(-np.pi / 2, np.pi / 2, 40)
    >>> s = np.linspace(-20.0, 20.0, 30)
    >>> tt, ss = np.meshgrid(t, s)
    >>> pts = np.column_stack((2 * np.sin(tt).ravel(), ss.ravel(), 7 + 2 * np.cos(tt).ravel()))
    >>> c = fit_cylinder(pts)
    >>> c.converged, round(c.radius_mm, 9), np.round(np.abs(c.axis), 9).tolist()
    (True, 2.0, [0.0, 1.0, 0.0])
    """
    p = _points(points_mm, 5)
    centroid = (np.ones(len(p)) @ p) / len(p)  # a product: a mean down the short axis costs ten times more
    if start is None:
        q = p - centroid
        _, _, vt = np.linalg.svd(q, full_matrices=False)
        a0 = vt[0]
        e1, e2 = orthonormal_basis(a0)
        cx, cy, r0 = _circle_fit(q @ e1, q @ e2)
        p0 = centroid + cx * e1 + cy * e2
    else:
        p0, a0, r0 = np.asarray(start[0], float), np.asarray(start[1], float), float(start[2])
        a0 = a0 / np.linalg.norm(a0)
    sol = minimise(_cylinder_model(p), (p0, a0, r0, _axis_frame(a0)), _cylinder_retract, lambda st: abs(st[2]))
    q0, a, r, _ = sol.state
    r = abs(r)
    q0 = q0 + ((centroid - q0) @ a) * a  # the axis point nearest the centroid
    if a @ a0 < 0:
        a = -a
    ok = bool(sol.converged and np.isfinite(q0).all() and np.isfinite(a).all() and math.isfinite(r))
    xy = _axis_frame(a)[:, :2].T @ (p - q0).T  # (2, n): each point across the axis
    dist = np.sqrt(xy[0] * xy[0] + xy[1] * xy[1])
    return CylinderFit(point_mm=q0, axis=a, radius_mm=r, residuals_mm=dist - r, converged=ok, message=sol.message,
                       evaluations=sol.evaluations, radius_se_mm=standard_error(sol.jtj, sol.residuals, 4),
                       arc_half_angle_deg=_arc_rows_deg(xy / dist))


@dataclass(frozen=True, eq=False)
class PlaneFit:
    """A total-least-squares plane.

    Attributes
    ----------
    point_mm : (3,) float, mm
        The points' centroid.
    normal : (3,) float
        Unit normal (oriented toward ``toward`` when given).
    residuals_mm : (n,) float, mm
        Signed distances along the normal.
    """

    point_mm: np.ndarray
    normal: np.ndarray
    residuals_mm: np.ndarray = field(repr=False)

    @property
    def rms_mm(self) -> float:
        """RMS of the residuals, mm."""
        return float(np.sqrt(np.mean(self.residuals_mm**2)))

    @property
    def flatness_mm(self) -> float:
        """Range of the residuals, mm."""
        return float(self.residuals_mm.max() - self.residuals_mm.min())


def fit_plane(points_mm: Any, toward: np.ndarray | None = None) -> PlaneFit:
    """Total-least-squares plane (closed form, SVD).

    Parameters
    ----------
    points_mm : (n, 3) float, mm
        n >= 3, not collinear.
    toward : (3,) float, optional
        The normal is flipped to have a positive component along this.

    Returns
    -------
    PlaneFit

    >>> import numpy as np
    >>> f = fit_plane([[0, 0, 1.0], [1, 0, 1], [0, 1, 1], [1, 1, 1]], toward=[0, 0, 1])
    >>> np.round(f.normal, 12).tolist(), round(f.flatness_mm, 12)
    ([0.0, 0.0, 1.0], 0.0)
    """
    p = _points(points_mm, 3)
    c = p.mean(axis=0)
    _, s, vt = np.linalg.svd(p - c, full_matrices=False)
    if s[1] <= 1e-12 * max(s[0], 1e-300):
        raise ValueError("the points are collinear: no plane")
    n = vt[2]
    if toward is not None and n @ np.asarray(toward, dtype=float) < 0:
        n = -n
    return PlaneFit(point_mm=c, normal=n, residuals_mm=(p - c) @ n)
