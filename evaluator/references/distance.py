"""Signed distances from the registered points to the fixture's surface.

This is the evaluator's one distance entry point, :func:`signed_distances`.
Each point gets the distance to its closest surface, signed ``+`` in front of
it (outside the solid, along the outward normal), and that surface's face
label. Two ways to measure, which agree within the reference mesh's measured
sag (``reference_mesh.max_sag_mm``):

``analytic`` (the default)
    Every feature with a closed form (cylinder, sphere, cone, torus, box,
    plate: :mod:`depthfix.evaluator.references.analytic`) is measured to its exact
    surface. The mesh is kept for everything else: ``mesh`` features and the
    faces outside any feature (the window's walls, the plates), found with
    libigl's AABB tree. A point whose nearest closed-form point lies where the
    fusion removed that surface (inside the window frame or another feature,
    at a joint: :mod:`depthfix.evaluator.references.surfaces`) takes the whole mesh's
    answer instead.
``mesh``
    libigl's closest point on the whole reference mesh (an AABB tree), as the
    paper measures, signed by the pseudonormal of the closest face, edge or
    vertex. It is what a bare mesh gets, and can be forced for a bundle
    (``method="mesh"``).

A bundle's surfaces (closed forms checked against the mesh, AABB trees,
pseudonormals, and lower bounds on the distance to the mesh-only faces,
memoised on a grid of cells) are prepared once and kept with the
:class:`~depthfix.bundle.Bundle` (:func:`reference_surfaces`), so a session of
frames pays for them once; a bare mesh's are kept while it is unchanged.

>>> from depthfix.bundle import load_bundle
>>> b = load_bundle(bundle_path)
>>> p = np.array([[-0.745, 0.0, 6.35 + 4.0 + 4.5]])    # 0.5 mm above the r = 4 mm cylinder
>>> d = signed_distances(p, b)
>>> round(float(d.signed_mm[0]), 9), [f.label for f in b.features if f.face_label == d.label[0]]
(0.5, ['cyl-r4'])
>>> abs(float(signed_distances(p, b, method="mesh").signed_mm[0]) - 0.5) < 0.002
True
"""

from __future__ import annotations

import functools
import weakref
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from depthfix.bundle import Bundle
from depthfix.evaluator.cropping import CropBox
from depthfix.evaluator.references.cells import CellGrid
from depthfix.evaluator.references.surfaces import AnalyticSurfaces, NearestCandidates, analytic_surfaces

if TYPE_CHECKING:
    import trimesh

    from depthfix.meshrecord import MeshRecord

__all__ = ["DISTANCE_METHODS", "GRID_CELL_MM", "Distances", "LowerBounds", "ReferenceSurfaces", "reference_surfaces",
           "signed_distances"]

DISTANCE_METHODS = ("analytic", "mesh")
"""``analytic``: closed forms where the bundle has them, the mesh elsewhere; ``mesh``: the reference mesh only."""

GRID_CELL_MM = 2.0
"""Side of the cells on which the distance speed-ups are memoised, mm.

Speed only, see :mod:`depthfix.evaluator.references.cells`.
"""


@dataclass(frozen=True)
class Distances:
    """Per-point distances to the reference surface.

    Attributes
    ----------
    signed_mm : (n,) float, mm
        Distance to the closest point, + in front of the surface.
    closest_mm : (n, 3) float, mm
        The closest points, fixture frame.
    face : (n,) int
        Index of the closest mesh face; -1 where the distance is to a
        closed-form surface.
    label : (n,) int
        Face label of the closest surface.
    analytic : (n,) bool or None
        Where the distance is to a closed-form surface (``None``: nowhere).
    """

    signed_mm: np.ndarray = field(repr=False)
    closest_mm: np.ndarray = field(repr=False)
    face: np.ndarray = field(repr=False)
    label: np.ndarray = field(repr=False)
    analytic: np.ndarray | None = field(default=None, repr=False)

    @property
    def abs_mm(self) -> np.ndarray:
        """(n,) float, mm: unsigned distances."""
        return np.abs(self.signed_mm)


class _FaceIndex:
    """libigl's AABB tree over some faces of a mesh, built once."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, face_ids: np.ndarray) -> None:
        self.vertices = vertices
        self.face_ids = np.asarray(face_ids, dtype=np.int64)
        self.faces = np.ascontiguousarray(faces[self.face_ids])
        import igl  # when a tree is built, not when the module is imported: only an evaluation needs it

        self.tree = igl.AABB()
        if len(self.faces):
            self.tree.init(self.vertices, self.faces)

    def query(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        sq, idx, closest = self.tree.squared_distance(self.vertices, self.faces, np.ascontiguousarray(points))
        return np.asarray(sq), self.face_ids[np.asarray(idx, dtype=np.int64)], np.asarray(closest)


class LowerBounds:
    """Lower bounds of the distance to a face set, memoised per cell of a grid.

    A distance function changes by at most the distance moved, so the
    distance at a cell's centre less the cell's half-diagonal bounds it from
    below everywhere in the cell.
    """

    def __init__(self, index: _FaceIndex, grid: CellGrid) -> None:
        self.index = index
        self.grid = grid
        self.values = np.full(grid.size, np.nan)

    def lower(self, points: np.ndarray) -> np.ndarray:
        """(n,) float, mm: a lower bound of each point's distance to the faces."""
        flat, inside = self.grid.cells(points)
        missing = np.unique(flat[inside & np.isnan(self.values[flat])])
        if len(missing):
            sq, _, _ = self.index.query(self.grid.centres(missing))
            self.values[missing] = np.sqrt(np.maximum(sq, 0.0)) - self.grid.half_diagonal_mm
        return np.where(inside, self.values[flat], -np.inf)


@dataclass(frozen=True, eq=False)
class ReferenceSurfaces:
    """A reference mesh, its face labels and its closed-form features, ready to measure against.

    Build it with :func:`reference_surfaces` (for a bundle, kept with it) or
    directly from a mesh (``analytic=None``: the mesh alone).

    Attributes
    ----------
    mesh : trimesh.Trimesh or MeshRecord
        Fixture frame, mm.
    face_labels : (m,) int
    analytic : AnalyticSurfaces or None
    """

    mesh: trimesh.Trimesh | MeshRecord
    face_labels: np.ndarray = field(repr=False)
    analytic: AnalyticSurfaces | None = None
    _memo: dict[tuple[float, ...], tuple[LowerBounds, NearestCandidates | None]] = field(
        default_factory=dict, init=False, repr=False)

    @functools.cached_property
    def _vertices(self) -> np.ndarray:
        return np.ascontiguousarray(self.mesh.vertices, dtype=np.float64)

    @functools.cached_property
    def _faces(self) -> np.ndarray:
        return np.ascontiguousarray(self.mesh.faces, dtype=np.int64)

    @functools.cached_property
    def _normals(self) -> np.ndarray:
        return np.asarray(self.mesh.face_normals, dtype=np.float64)

    @functools.cached_property
    def _all_faces(self) -> _FaceIndex:
        return _FaceIndex(self._vertices, self._faces, np.arange(len(self._faces)))

    @functools.cached_property
    def _mesh_only(self) -> _FaceIndex:
        keep = ~np.isin(self.face_labels, self.analytic.face_labels if self.analytic else [])
        return _FaceIndex(self._vertices, self._faces, np.flatnonzero(keep))

    def cells(self, box: CropBox) -> tuple[LowerBounds, NearestCandidates | None]:
        """The speed-ups memoised per cell of ``box``, made on first use.

        Returns
        -------
        LowerBounds
            Of the distance to the mesh-only faces.
        NearestCandidates or None
            Which closed-form features can be nearest (``None`` without any).
        """
        key = tuple(np.concatenate((box.min_mm, box.max_mm)).tolist())
        found = self._memo.get(key)
        if found is None:
            if len(self._memo) >= 8:
                self._memo.clear()
            grid = CellGrid(box.min_mm, box.max_mm, GRID_CELL_MM)
            nearest = NearestCandidates(self.analytic, grid) if self.analytic and self.analytic.solids else None
            found = self._memo[key] = (LowerBounds(self._mesh_only, grid), nearest)
        return found

    @functools.cached_property
    def _edge_normals(self) -> tuple[np.ndarray, np.ndarray]:
        import igl

        normals, _, emap = igl.per_edge_normals(self._vertices, self._faces,
                                                igl.PER_EDGE_NORMALS_WEIGHTING_TYPE_UNIFORM)
        return np.asarray(normals), np.asarray(emap)

    @functools.cached_property
    def _vertex_normals(self) -> np.ndarray:
        import igl

        return np.asarray(igl.per_vertex_normals(self._vertices, self._faces,
                                                 igl.PER_VERTEX_NORMALS_WEIGHTING_TYPE_ANGLE))

    def _signed(self, points: np.ndarray, sq: np.ndarray, face: np.ndarray, closest: np.ndarray) -> np.ndarray:
        """Distances signed by the pseudonormal of the closest feature: face, edge or vertex.

        A face's own normal signs a point whose closest point lies inside the
        face; on an edge or a vertex the sign needs the edge's (uniform) or the
        vertex's (angle-weighted) pseudonormal (Baerentzen and Aanaes 2005),
        or points beside a convex edge get the wrong side.
        """
        normal = self._normals[face].copy()
        tri = self._vertices[self._faces[face]]
        bary = _barycentric(closest, tri)
        zero = bary <= _BARY_EPS
        n_zero = zero.sum(axis=1)
        edge = np.flatnonzero(n_zero == 1)
        if len(edge):
            corner = np.argmax(zero[edge], axis=1)
            normals, emap = self._edge_normals
            normal[edge] = normals[emap[face[edge] + corner * len(self._faces)]]
        vertex = np.flatnonzero(n_zero >= 2)
        if len(vertex):
            corner = np.argmax(bary[vertex], axis=1)
            normal[vertex] = self._vertex_normals[self._faces[face[vertex], corner]]
        side = np.einsum("ij,ij->i", points - closest, normal)
        return np.sqrt(np.maximum(sq, 0.0)) * np.where(side < 0, -1.0, 1.0)

    def distances(self, points_mm: np.ndarray, box: CropBox | None = None, method: str = "analytic") -> Distances:
        """Signed distances of fixture-frame points (see :func:`signed_distances`)."""
        p = _points(points_mm)
        labels = np.asarray(self.face_labels, dtype=np.int64)
        if len(p) == 0:
            return _empty()
        solids = self.analytic.solids if self.analytic is not None else ()
        if method == "mesh" or not solids:
            sq, face, closest = self._all_faces.query(p)
            return Distances(self._signed(p, sq, face, closest), closest, face, labels[face])
        bounds, nearest = self.cells(box) if box is not None else (None, None)
        signed, closest, which, exposed = self.analytic.closest(p, nearest)  # type: ignore[union-attr]
        label = self.analytic.face_labels[np.maximum(which, 0)]  # type: ignore[union-attr]
        face = np.full(len(p), -1, dtype=np.int64)
        buried = np.flatnonzero(~exposed)
        if len(buried):
            sq, f, c = self._all_faces.query(p[buried])
            signed[buried], closest[buried], face[buried], label[buried] = self._signed(p[buried], sq, f, c), c, f, \
                labels[f]
        if len(self._mesh_only.face_ids):
            cand = np.flatnonzero(exposed)
            if bounds is not None:
                cand = cand[bounds.lower(p[cand]) < np.abs(signed[cand])]
            if len(cand):
                sq, f, c = self._mesh_only.query(p[cand])
                nearer = np.sqrt(np.maximum(sq, 0.0)) < np.abs(signed[cand])
                k, f, c = cand[nearer], f[nearer], c[nearer]
                signed[k], closest[k], face[k], label[k] = self._signed(p[k], sq[nearer], f, c), c, f, labels[f]
                exposed[k] = False
        return Distances(signed, closest, face, label, analytic=exposed)


_BARY_EPS = 1e-9


def _barycentric(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(n, 3) barycentric coordinates of (n, 3) points in (n, 3, 3) triangles."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    v0, v1, v2 = b - a, c - a, p - a
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    den = d00 * d11 - d01 * d01
    den = np.where(den > 0, den, 1.0)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    return np.column_stack((1.0 - v - w, v, w))


def _points(points_mm: np.ndarray) -> np.ndarray:
    p = np.ascontiguousarray(points_mm, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points_mm must have shape (n, 3), got {p.shape}")
    return p


def _empty() -> Distances:
    return Distances(np.zeros(0), np.zeros((0, 3)), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))


_BY_BUNDLE: weakref.WeakKeyDictionary[Bundle, ReferenceSurfaces] = weakref.WeakKeyDictionary()


def reference_surfaces(bundle: Bundle) -> ReferenceSurfaces:
    """The bundle's :class:`ReferenceSurfaces`, prepared on first use and kept while the bundle lives.

    Parameters
    ----------
    bundle : Bundle

    Returns
    -------
    ReferenceSurfaces
    """
    found = _BY_BUNDLE.get(bundle)
    if found is None:
        found = _BY_BUNDLE[bundle] = ReferenceSurfaces(bundle.mesh, bundle.face_labels,
                                                       analytic_surfaces(bundle))
    return found


_BY_MESH: weakref.WeakKeyDictionary[trimesh.Trimesh, tuple[int, bytes, ReferenceSurfaces]] = \
    weakref.WeakKeyDictionary()


def _bare_surfaces(mesh: trimesh.Trimesh, labels: np.ndarray) -> ReferenceSurfaces:
    """A bare mesh's :class:`ReferenceSurfaces`, kept while the mesh lives and is unchanged."""
    key = hash(mesh), labels.tobytes()
    found = _BY_MESH.get(mesh)
    if found is None or found[:2] != key:
        found = _BY_MESH[mesh] = (*key, ReferenceSurfaces(mesh, labels))
    return found[2]


def signed_distances(points_mm: np.ndarray, reference: Bundle | ReferenceSurfaces | trimesh.Trimesh,
                     face_labels: np.ndarray | None = None, box: CropBox | None = None, *,
                     method: str = "analytic") -> Distances:
    """Signed distances of fixture-frame points to the fixture's surface.

    Parameters
    ----------
    points_mm : (n, 3) float, mm
        Registered points, fixture frame.
    reference : Bundle, ReferenceSurfaces or trimesh.Trimesh
        A bundle (closed forms for its analytic features, the mesh for the
        rest; prepared once per bundle), prepared surfaces, or a bare mesh
        (fixture frame, mm: the mesh path).
    face_labels : (m,) int, optional
        Label of each face; required with a bare mesh, ignored otherwise.
    box : CropBox, optional
        A box that holds every point; enables the memoised lower bounds of
        the distance to the mesh-only faces.
    method : {"analytic", "mesh"}
        ``mesh`` forces the reference mesh for a bundle too.

    Returns
    -------
    Distances
    """
    if method not in DISTANCE_METHODS:
        raise ValueError(f"method must be one of {DISTANCE_METHODS}, got {method!r}")
    p = _points(points_mm)
    if box is not None and len(p) and not box.contains(p).all():
        raise ValueError("every point must lie inside box")
    if isinstance(reference, Bundle):
        reference = reference_surfaces(reference)
    if isinstance(reference, ReferenceSurfaces):
        return reference.distances(p, box, method)
    if face_labels is None:
        raise ValueError("face_labels is required with a bare mesh")
    labels = np.asarray(face_labels, dtype=np.int64)
    if labels.shape != (len(reference.faces),):
        raise ValueError(f"face_labels must have shape ({len(reference.faces)},), got {labels.shape}")
    return _bare_surfaces(reference, labels).distances(p, box, "mesh")
