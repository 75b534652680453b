"""A bundle's analytic features as the generator fused them: which closed-form points are real surface.

The generator fuses the features with the pattern plate and with each other,
and the fusion removes every part of a surface that lies inside another solid
(a cylinder's ends against the window's walls, the joint where a sphere sinks
into its rod). So a closed-form closest point (:mod:`depthfix.evaluator.references.analytic`)
is only trusted when it is *exposed*: not inside, nor on, the window frame
(backplate and pattern plate) or another feature. The generator refuses
features outside the window, so near the pattern the frame is the solid
outside the window's opening, from the backplate's back face to the pattern
plate's front face (:class:`WindowFrame`).

A feature is only given a closed form when its parameters reproduce the mesh:
every vertex of its faces lies on the closed-form surface (within the
vertices' float precision) and every triangle centroid within the mesh's
measured sag. Otherwise, and for ``mesh`` features and features that overlap
one, the feature keeps the mesh (:attr:`AnalyticSurfaces.mesh_labels` says
why).

>>> from depthfix.bundle import load_bundle
>>> s = analytic_surfaces(load_bundle(bundle_path))
>>> [x.label for x in s.solids][:2], s.mesh_labels
(['cyl-r1', 'cyl-r2'], {})
>>> signed, closest, solid, exposed = s.closest(np.array([[-36.275, 0.0, 6.35 + 2.0 + 0.5]]))
>>> round(float(signed[0]), 9), s.solids[solid[0]].label, bool(exposed[0])
(0.5, 'cyl-r1', True)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from depthfix.bundle import Bundle, FeatureSpec
from depthfix.evaluator.references.analytic import AnalyticSolid, plate_y_candidates, solid_from_params
from depthfix.evaluator.references.cells import CellGrid

__all__ = ["BURIED_MM", "AnalyticSurfaces", "NearestCandidates", "WindowFrame", "analytic_surfaces"]

BURIED_MM = 1e-5
"""A closest point closer than this to the inside of another solid counts as buried, mm.

The generator fuses with a fuzzy tolerance of 1e-5 mm, so surfaces that touch
within it (a cylinder's end on the window's wall) were glued and removed.
"""

_VERTEX_SLACK_MM = 1e-4
"""Float32 storage of ``reference.ply`` and round-off: how far a vertex may sit off its exact surface, mm."""


def _unit(v: object) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(3)
    return a / np.linalg.norm(a)


@dataclass(frozen=True)
class WindowFrame:
    """The backplate and pattern plate around the window, as the pattern sees them.

    Attributes
    ----------
    window_min_mm, window_max_mm : (2,) float, mm
        The window's inner edge in x and y.
    z_min_mm, z_max_mm : float, mm
        The backplate's back face and the pattern plate's front face.
    """

    window_min_mm: np.ndarray
    window_max_mm: np.ndarray
    z_min_mm: float
    z_max_mm: float

    def holds(self, points_mm: np.ndarray, slack_mm: float = BURIED_MM) -> np.ndarray:
        """(n,) bool: points inside the frame or within ``slack_mm`` of it."""
        p = np.asarray(points_mm, dtype=float)
        lo, hi = self.window_min_mm + slack_mm, self.window_max_mm - slack_mm
        xy = (p[:, :2] > lo) & (p[:, :2] < hi)
        in_opening = xy[:, 0] & xy[:, 1]
        in_z = (p[:, 2] >= self.z_min_mm - slack_mm) & (p[:, 2] <= self.z_max_mm + slack_mm)
        return in_z & ~in_opening


@dataclass(frozen=True, eq=False)
class AnalyticSurfaces:
    """The closed-form features of a bundle and what can bury their surfaces.

    Attributes
    ----------
    solids : tuple of AnalyticSolid
        In ``fixture.json`` order.
    frame : WindowFrame
    neighbours : tuple of tuple of int
        For each solid, the other solids whose boxes touch its box (only they
        can bury part of its surface).
    mesh_labels : dict
        ``{face label: reason}`` of the features measured on the mesh instead.
    """

    solids: tuple[AnalyticSolid, ...]
    frame: WindowFrame
    neighbours: tuple[tuple[int, ...], ...]
    mesh_labels: dict[int, str] = field(default_factory=dict)

    @property
    def face_labels(self) -> np.ndarray:
        """(k,) int: the face label of each solid."""
        return np.array([s.face_label for s in self.solids], dtype=np.int64)

    def closest(self, points_mm: np.ndarray, candidates: NearestCandidates | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The nearest analytic surface of each point, and whether that nearest point is exposed.

        Parameters
        ----------
        points_mm : (n, 3) float, mm
        candidates : NearestCandidates, optional
            Which solids can be nearest where (speed only); default: try all.

        Returns
        -------
        signed_mm : (n,) float, mm
            To the nearest solid's surface, ``+`` outside it (inf without solids).
        closest_mm : (n, 3) float, mm
        solid : (n,) int
            Index into :attr:`solids` (-1 without solids).
        exposed : (n,) bool
            The closest point is on the fused body's surface (not buried in
            the frame or another feature).
        """
        p = np.asarray(points_mm, dtype=float)
        n = len(p)
        signed = np.full(n, np.inf)
        closest = np.zeros((n, 3))
        which = np.full(n, -1, dtype=np.int64)
        maybe = None if candidates is None else candidates.matrix(p)
        for i, s in enumerate(self.solids):
            sel = np.arange(n) if maybe is None else np.flatnonzero(maybe[:, i])
            if len(sel) == 0:
                continue
            d, c = s.query(p[sel])
            better = np.abs(d) < np.abs(signed[sel])
            k = sel[better]
            signed[k], closest[k], which[k] = d[better], c[better], i
        exposed = which >= 0
        exposed[exposed] = ~self.frame.holds(closest[exposed])
        for i in range(len(self.solids)):
            sel = np.flatnonzero(exposed & (which == i))
            for j in self.neighbours[i]:
                if len(sel) == 0:
                    break
                buried = self.solids[j].signed(closest[sel]) < BURIED_MM
                exposed[sel[buried]] = False
                sel = sel[~buried]
        return signed, closest, which, exposed


class NearestCandidates:
    """Which solids can be the nearest, memoised per cell of a grid (speed only).

    For a cell with centre c and half-diagonal h, every point of the cell is
    within ``min_i |d_i(c)| + h`` of some solid, and at least ``|d_j(c)| - h``
    from solid j; so solid j can only be a point's nearest when
    ``|d_j(c)| <= min_i |d_i(c)| + 2 h``.

    Parameters
    ----------
    surfaces : AnalyticSurfaces
    grid : CellGrid
    """

    def __init__(self, surfaces: AnalyticSurfaces, grid: CellGrid) -> None:
        self.surfaces = surfaces
        self.grid = grid
        k = len(surfaces.solids)
        self.known = np.zeros(grid.size, dtype=bool)
        self.packed = np.zeros((grid.size, (k + 7) // 8), dtype=np.uint8)

    def matrix(self, points_mm: np.ndarray) -> np.ndarray:
        """(n, k) bool: the solids that can be each point's nearest (all, outside the grid)."""
        k = len(self.surfaces.solids)
        flat, inside = self.grid.cells(points_mm)
        missing = np.unique(flat[inside & ~self.known[flat]])
        if len(missing):
            c = self.grid.centres(missing)
            d = np.abs(np.stack([s.signed(c) for s in self.surfaces.solids]))
            can = d <= d.min(axis=0) + 2 * self.grid.half_diagonal_mm
            self.packed[missing] = np.packbits(can.T, axis=1)
            self.known[missing] = True
        out = np.unpackbits(self.packed[flat], axis=1, count=k).astype(bool)
        out[~inside] = True
        return out


def _side_normals(normals: np.ndarray, areas: np.ndarray, n: np.ndarray) -> list[np.ndarray]:
    side = np.flatnonzero(np.abs(normals @ n) < 1e-3)
    if len(side) == 0:
        return []
    return [_unit(normals[side[int(np.argmax(areas[side]))]])]


def _fits(solid: AnalyticSolid, vertices: np.ndarray, centroids: np.ndarray, sag_mm: float) -> bool:
    return bool(np.all(np.abs(solid.signed(vertices)) <= _VERTEX_SLACK_MM)
                and np.all(np.abs(solid.signed(centroids)) <= sag_mm + _VERTEX_SLACK_MM))


def _solid_for(f: FeatureSpec, vertices: np.ndarray, centroids: np.ndarray, normals: np.ndarray,
               areas: np.ndarray, sag_mm: float) -> tuple[AnalyticSolid | None, str]:
    if f.kind == "mesh":
        return None, "a mesh feature"
    try:
        if f.kind == "plate":
            n = _unit(f.params["normal"])
            for y in plate_y_candidates(n, _side_normals(normals, areas, n)):
                solid = solid_from_params(f.kind, f.label, f.face_label, f.params, in_plane_y=y)
                if solid is not None and _fits(solid, vertices, centroids, sag_mm):
                    return solid, ""
            return None, "no orientation of the plate's size_mm fits its faces"
        solid = solid_from_params(f.kind, f.label, f.face_label, f.params)
    except (KeyError, TypeError, ValueError) as exc:
        return None, f"its params do not describe a {f.kind}: {exc}"
    if solid is None:
        return None, f"kind {f.kind!r} has no closed form"
    if not _fits(solid, vertices, centroids, sag_mm):
        return None, "its params do not reproduce its faces in reference.ply"
    return solid, ""


def _overlap(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray], slack: float) -> bool:
    return bool(np.all(a[0] <= b[1] + slack) and np.all(b[0] <= a[1] + slack))


def analytic_surfaces(bundle: Bundle) -> AnalyticSurfaces:
    """The closed-form features of ``bundle``, each checked against its faces in the reference mesh.

    Parameters
    ----------
    bundle : Bundle

    Returns
    -------
    AnalyticSurfaces
    """
    mesh = bundle.mesh
    labels = bundle.face_labels
    faces = np.asarray(mesh.faces)
    vertices = np.asarray(mesh.vertices, dtype=float)
    normals = np.asarray(mesh.face_normals, dtype=float)
    areas = np.asarray(mesh.area_faces, dtype=float)
    sag = float((bundle.meta.get("reference_mesh") or {}).get("max_sag_mm", 0.0) or 0.0)
    mesh_labels: dict[int, str] = {}
    candidates: list[AnalyticSolid] = []
    mesh_boxes = []
    for f in bundle.features:
        sel = labels == f.face_label
        if not sel.any():
            mesh_labels[f.face_label] = "it has no faces in reference.ply"
            continue
        tri = faces[sel]
        verts = vertices[np.unique(tri)]
        if f.kind == "mesh":
            mesh_labels[f.face_label] = "a mesh feature"
            mesh_boxes.append((verts.min(axis=0), verts.max(axis=0)))
            continue
        solid, reason = _solid_for(f, verts, vertices[tri].mean(axis=1), normals[sel], areas[sel], sag)
        if solid is None:
            mesh_labels[f.face_label] = reason
            mesh_boxes.append((verts.min(axis=0), verts.max(axis=0)))
        else:
            candidates.append(solid)
    # a solid a mesh-path feature may cover cannot be trusted: its buried parts are unknown here
    solids = []
    for s in candidates:
        box = s.bounds_mm()
        if any(_overlap(box, m, BURIED_MM) for m in mesh_boxes):
            mesh_labels[s.face_label] = "it touches a feature measured on the mesh"
        else:
            solids.append(s)
    boxes = [s.bounds_mm() for s in solids]
    neighbours = tuple(tuple(j for j in range(len(solids)) if j != i and _overlap(boxes[i], boxes[j], BURIED_MM))
                       for i in range(len(solids)))
    parts = bundle.parts
    part_sel = np.isin(labels, list(parts.values()))
    part_z = vertices[np.unique(faces[part_sel])][:, 2] if part_sel.any() else np.zeros(1)
    wlo, whi = bundle.window_mm
    frame = WindowFrame(wlo, whi, float(part_z.min()), float(part_z.max()))
    return AnalyticSurfaces(solids=tuple(solids), frame=frame, neighbours=neighbours, mesh_labels=mesh_labels)
