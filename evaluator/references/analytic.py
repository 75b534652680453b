"""Closed-form signed distances to a bundle's analytic features.

``fixture.json`` describes each feature of the test pattern exactly (see
:mod:`depthfix.generator.features`): a cylinder by its axis, radius and
length, a sphere by its centre and radius, and so on. The reference mesh is
that surface tessellated, up to ``reference_mesh.max_sag_mm`` inside it. This
module measures to the exact surface instead, one closed form per kind:

``sphere``
    ``|p - c| - r``.
``cylinder``, ``cone``
    Solids of revolution: the distance, in the half-plane through the axis
    and the point, to the profile's three edges (bottom disc, side, top disc).
``torus``
    ``sqrt((rho - R)^2 + t^2) - r`` in the same half-plane.
``box``, ``plate``
    The box distance in the box's own axes; a plate is a box whose front face
    is centred on ``center_mm`` with normal ``normal``, ``thickness_mm`` deep.

Signs follow the evaluator's convention: ``+`` outside the solid, along the
outward normal. Each solid's distance is to its *whole* surface; which parts
of it survive the generator's fusion is :mod:`depthfix.evaluator.references.surfaces`'s
business.

>>> s = Sphere(label="ball", face_label=7, center_mm=np.zeros(3), radius_mm=5.0)
>>> signed, closest = s.query(np.array([[0.0, 0.0, 8.0], [1.0, 0.0, 0.0]]))
>>> signed.tolist(), closest[0].tolist()
([3.0, -4.0], [0.0, 0.0, 5.0])
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["AnalyticSolid", "Box", "Revolved", "Sphere", "Torus", "plate_y_candidates", "solid_from_params"]

def _unit(v: Any) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(3)
    return a / np.linalg.norm(a)


def _perpendicular(axis: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to ``axis``."""
    helper = np.eye(3)[int(np.argmin(np.abs(axis)))]
    return _unit(np.cross(axis, helper))


@dataclass(frozen=True)
class AnalyticSolid:
    """A feature's solid with a closed-form signed distance.

    Attributes
    ----------
    label : str
        The feature's label.
    face_label : int
        Its faces' label in ``reference.ply``.
    """

    label: str
    face_label: int

    def query(self, points_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distances to the surface and the closest surface points.

        Parameters
        ----------
        points_mm : (n, 3) float, mm
            Fixture frame.

        Returns
        -------
        signed_mm : (n,) float, mm
            ``+`` outside the solid.
        closest_mm : (n, 3) float, mm
        """
        raise NotImplementedError

    def signed(self, points_mm: np.ndarray) -> np.ndarray:
        """(n,) float, mm: signed distances only."""
        return self.query(points_mm)[0]

    def bounds_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """(3,) min and (3,) max of the solid's axis-aligned bounding box, mm."""
        raise NotImplementedError


@dataclass(frozen=True)
class Sphere(AnalyticSolid):
    """A sphere.

    Attributes
    ----------
    center_mm : (3,) float, mm
    radius_mm : float, mm
    """

    center_mm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    radius_mm: float = 1.0

    def query(self, points_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """See :meth:`AnalyticSolid.query`."""
        v = np.asarray(points_mm, dtype=float) - self.center_mm
        r = np.sqrt(np.einsum("ij,ij->i", v, v))
        safe = np.where(r > 0, r, 1.0)
        direction = np.where((r > 0)[:, None], v / safe[:, None], _perpendicular(np.array([0.0, 0.0, 1.0])))
        return r - self.radius_mm, self.center_mm + self.radius_mm * direction

    def signed(self, points_mm: np.ndarray) -> np.ndarray:
        """See :meth:`AnalyticSolid.signed`."""
        v = np.asarray(points_mm, dtype=float) - self.center_mm
        return np.sqrt(np.einsum("ij,ij->i", v, v)) - self.radius_mm

    def bounds_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """See :meth:`AnalyticSolid.bounds_mm`."""
        return self.center_mm - self.radius_mm, self.center_mm + self.radius_mm


def _meridian(points_mm: np.ndarray, origin: np.ndarray, axis: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rho, t, e): distance from the axis, position along it and the unit radial direction."""
    v = np.asarray(points_mm, dtype=float) - origin
    t = v @ axis
    q = v - t[:, None] * axis
    rho = np.sqrt(np.einsum("ij,ij->i", q, q))
    on_axis = rho < 1e-12
    e = q / np.where(on_axis, 1.0, rho)[:, None]
    if on_axis.any():
        e[on_axis] = _perpendicular(axis)
    return rho, t, e


def _ring_bounds(center: np.ndarray, axis: np.ndarray, radius: float) -> np.ndarray:
    """(3,) half extent of a circle of ``radius`` about ``axis``."""
    return radius * np.sqrt(np.clip(1.0 - axis**2, 0.0, 1.0))


@dataclass(frozen=True)
class Revolved(AnalyticSolid):
    """A solid of revolution with a convex polygonal profile: a cylinder or a cone.

    The profile lives in the half-plane (rho >= 0, t) through the axis, t
    measured from ``origin`` along ``axis``; its vertices run counter-clockwise
    from ``(0, t0)`` to ``(0, t1)``, and the closing edge on the axis is not a
    surface.

    Attributes
    ----------
    origin_mm : (3,) float, mm
    axis : (3,) float, unit
    profile_mm : (k, 2) float, mm
        ``(rho, t)`` vertices.
    """

    origin_mm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    profile_mm: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    def query(self, points_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """See :meth:`AnalyticSolid.query`."""
        rho, t, e = _meridian(points_mm, self.origin_mm, self.axis)
        prof = self.profile_mm
        best = np.full(len(rho), np.inf)
        cr, ct = np.zeros(len(rho)), np.zeros(len(rho))
        inside = np.ones(len(rho), dtype=bool)
        for (ar, at), (br, bt) in itertools.pairwise(prof):
            dr, dt = br - ar, bt - at
            inside &= dr * (t - at) - dt * (rho - ar) >= 0
            length2 = dr * dr + dt * dt
            if length2 == 0:
                continue
            s = np.clip(((rho - ar) * dr + (t - at) * dt) / length2, 0.0, 1.0)
            pr, pt = ar + s * dr, at + s * dt
            d = np.hypot(rho - pr, t - pt)
            better = d < best
            best = np.where(better, d, best)
            cr, ct = np.where(better, pr, cr), np.where(better, pt, ct)
        closest = self.origin_mm + ct[:, None] * self.axis + cr[:, None] * e
        return np.where(inside, -best, best), closest

    def bounds_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """See :meth:`AnalyticSolid.bounds_mm`."""
        pts = []
        for r, t in self.profile_mm:
            c = self.origin_mm + t * self.axis
            half = _ring_bounds(c, self.axis, float(r))
            pts += [c - half, c + half]
        return np.min(pts, axis=0), np.max(pts, axis=0)


@dataclass(frozen=True)
class Torus(AnalyticSolid):
    """A ring torus.

    Attributes
    ----------
    center_mm : (3,) float, mm
    axis : (3,) float, unit
    major_radius_mm, minor_radius_mm : float, mm
    """

    center_mm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    major_radius_mm: float = 2.0
    minor_radius_mm: float = 1.0

    def query(self, points_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """See :meth:`AnalyticSolid.query`."""
        rho, t, e = _meridian(points_mm, self.center_mm, self.axis)
        dr = rho - self.major_radius_mm
        d = np.hypot(dr, t)
        safe = np.where(d > 0, d, 1.0)
        ur, ut = np.where(d > 0, dr / safe, 1.0), np.where(d > 0, t / safe, 0.0)
        cr = self.major_radius_mm + self.minor_radius_mm * ur
        ct = self.minor_radius_mm * ut
        return d - self.minor_radius_mm, self.center_mm + ct[:, None] * self.axis + cr[:, None] * e

    def bounds_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """See :meth:`AnalyticSolid.bounds_mm`."""
        half = _ring_bounds(self.center_mm, self.axis, self.major_radius_mm + self.minor_radius_mm)
        half = half + self.minor_radius_mm * np.abs(self.axis)
        return self.center_mm - half, self.center_mm + half


@dataclass(frozen=True)
class Box(AnalyticSolid):
    """A box (also a plate).

    Attributes
    ----------
    center_mm : (3,) float, mm
    axes : (3, 3) float
        Rows are the box's own x, y and z directions (orthonormal).
    half_mm : (3,) float, mm
        Half the size along each of them.
    """

    center_mm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    axes: np.ndarray = field(default_factory=lambda: np.eye(3))
    half_mm: np.ndarray = field(default_factory=lambda: np.ones(3))

    def query(self, points_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """See :meth:`AnalyticSolid.query`."""
        local = (np.asarray(points_mm, dtype=float) - self.center_mm) @ self.axes.T
        q = np.abs(local) - self.half_mm
        worst = q.max(axis=1)
        outside = worst > 0
        closest = np.clip(local, -self.half_mm, self.half_mm)
        inner = np.flatnonzero(~outside)
        if len(inner):
            k = np.argmax(q[inner], axis=1)
            closest[inner, k] = np.where(local[inner, k] < 0, -1.0, 1.0) * self.half_mm[k]
        gap = np.maximum(q, 0.0)
        signed = np.where(outside, np.sqrt(np.einsum("ij,ij->i", gap, gap)), worst)
        return signed, self.center_mm + closest @ self.axes

    def signed(self, points_mm: np.ndarray) -> np.ndarray:
        """See :meth:`AnalyticSolid.signed`."""
        local = (np.asarray(points_mm, dtype=float) - self.center_mm) @ self.axes.T
        q = np.abs(local) - self.half_mm
        worst = q.max(axis=1)
        gap = np.maximum(q, 0.0)
        return np.where(worst > 0, np.sqrt(np.einsum("ij,ij->i", gap, gap)), worst)

    def bounds_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """See :meth:`AnalyticSolid.bounds_mm`."""
        half = np.abs(self.axes.T) @ self.half_mm
        return self.center_mm - half, self.center_mm + half


def _cylinder(label: str, face_label: int, p: dict[str, Any]) -> Revolved:
    r, h = float(p["radius_mm"]), float(p["length_mm"]) / 2
    prof = np.array([[0.0, -h], [r, -h], [r, h], [0.0, h]])
    return Revolved(label, face_label, np.asarray(p["center_mm"], float), _unit(p["axis"]), prof)


def _cone(label: str, face_label: int, p: dict[str, Any]) -> Revolved:
    r1, r2, h = float(p["radius1_mm"]), float(p["radius2_mm"]), float(p["height_mm"])
    prof = np.array([[0.0, 0.0], [r1, 0.0], [r2, h], [0.0, h]])
    return Revolved(label, face_label, np.asarray(p["base_center_mm"], float), _unit(p["axis"]), prof)


def _plate_box(label: str, face_label: int, p: dict[str, Any], in_plane_y: np.ndarray) -> Box:
    n = _unit(p["normal"])
    v = _unit(in_plane_y - (in_plane_y @ n) * n)
    u = np.cross(v, n)
    w, h = (float(x) for x in p["size_mm"])
    t = float(p["thickness_mm"])
    center = np.asarray(p["center_mm"], float) - n * t / 2
    return Box(label, face_label, center, np.array([u, v, n]), np.array([w / 2, h / 2, t / 2]))


def solid_from_params(kind: str, label: str, face_label: int, params: dict[str, Any],
                      in_plane_y: np.ndarray | None = None) -> AnalyticSolid | None:
    """The closed-form solid of one feature, from its ``fixture.json`` params.

    Parameters
    ----------
    kind : str
        ``sphere``, ``cylinder``, ``cone``, ``torus``, ``box`` or ``plate``.
    label : str
    face_label : int
    params : dict
        The feature's params (see :mod:`depthfix.generator.features`).
    in_plane_y : (3,) float, optional
        A plate's own y direction (its ``size_mm[1]`` side), which the params
        leave open for a plate turned about its normal; default: the
        direction ``+z x normal`` of a plate turned about a line in the
        front plane, else ``+y``.

    Returns
    -------
    AnalyticSolid or None
        ``None`` for a kind without a closed form (``mesh``).

    >>> c = solid_from_params("cylinder", "c", 9, {"center_mm": [0, 0, 10], "axis": [0, 1, 0],
    ...                                             "radius_mm": 2.0, "length_mm": 40.0})
    >>> c.signed(np.array([[0.0, 5.0, 13.0], [0.0, 25.0, 10.0]])).round(9).tolist()
    [1.0, 5.0]
    """
    if kind == "sphere":
        return Sphere(label, face_label, np.asarray(params["center_mm"], float), float(params["radius_mm"]))
    if kind == "cylinder":
        return _cylinder(label, face_label, params)
    if kind == "cone":
        return _cone(label, face_label, params)
    if kind == "torus":
        return Torus(label, face_label, np.asarray(params["center_mm"], float), _unit(params["axis"]),
                     float(params["major_radius_mm"]), float(params["minor_radius_mm"]))
    if kind == "box":
        axes = np.asarray(params["axes"], float).reshape(3, 3)
        return Box(label, face_label, np.asarray(params["center_mm"], float),
                   axes / np.linalg.norm(axes, axis=1, keepdims=True), np.asarray(params["size_mm"], float) / 2)
    if kind == "plate":
        if in_plane_y is None:
            in_plane_y = plate_y_candidates(_unit(params["normal"]))[0]
        return _plate_box(label, face_label, params, in_plane_y)
    return None


def plate_y_candidates(n: np.ndarray, side_normals: Sequence[np.ndarray] = ()) -> list[np.ndarray]:
    """Directions a plate's own y (its ``size_mm[1]`` side) may take, likeliest first.

    Parameters
    ----------
    n : (3,) float, unit
        The plate's normal.
    side_normals : sequence of (3,) float
        Normals of the plate's side faces seen in the mesh, if any.

    Returns
    -------
    list of (3,) float
        ``+z x n`` (a plate turned about a line in the front plane, then
        about z), ``+y``, and each side normal and its turn by 90 deg.
    """
    out = []
    tilt = np.cross([0.0, 0.0, 1.0], n)
    if np.linalg.norm(tilt) > 1e-6:
        out.append(_unit(tilt))
    out.append(np.array([0.0, 1.0, 0.0]))
    for m in side_normals:
        out += [m, np.cross(n, m)]
    return [c for c in out if np.linalg.norm(c - (c @ n) * n) > 1e-6]
