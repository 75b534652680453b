"""The simulated scene: the bundle's reference mesh, a wall behind it and a table under it.

As in the published photos, the fixture stands upright on a table in front of
a wall, so a capture holds more than the fixture and cropping has real work
to do. Every face carries a label: the fixture's faces keep their
``reference.ply`` ``feature`` label, the wall's faces are :data:`WALL_LABEL`
and the table's :data:`TABLE_LABEL`. Every face also carries a material
(:class:`Material`) that :mod:`depthfix.simulator.paint` shades.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np
import trimesh

from depthfix.bounds import check_number
from depthfix.bundle import Bundle
from depthfix.raycast import cast_rays

__all__ = ["TABLE_LABEL", "WALL_LABEL", "Material", "Scene", "SceneLayout", "build_scene", "visible_from"]

WALL_LABEL = -1
TABLE_LABEL = -2


class Material(enum.IntEnum):
    """Surface kinds, each with its own albedo and texture in :mod:`~depthfix.simulator.paint`."""

    PRINT = 0
    PLYWOOD = 1
    WALL = 2
    TABLE = 3


@dataclass(frozen=True)
class SceneLayout:
    """Where the wall and table are.

    Attributes
    ----------
    wall_gap_mm : float
        Distance from the backplate's back face (z = 0) to the wall, mm.
    half_size_mm : float
        Half the side of the wall and of the table, mm.
    """

    wall_gap_mm: float = 150.0
    half_size_mm: float = 5000.0

    def __post_init__(self) -> None:
        check_number("wall_gap_mm", self.wall_gap_mm, low=0.0, high=100_000.0, low_open=True)
        check_number("half_size_mm", self.half_size_mm, low=0.0, high=1_000_000.0, low_open=True)


@dataclass(frozen=True, eq=False)
class Scene:
    """Everything a ray can hit, in the fixture frame, mm.

    Attributes
    ----------
    mesh : trimesh.Trimesh
        Everything: the fixture's faces first (in ``reference.ply`` order), then the
        wall's, then the table's.
    fixture_mesh : trimesh.Trimesh
        The reference mesh alone (the only thing that can shadow a point of
        the scene from a camera or projector in front of it).
    labels : (m,) int
        Face labels: the fixture's ``feature`` labels, :data:`WALL_LABEL`,
        :data:`TABLE_LABEL`.
    materials : (m,) int
        :class:`Material` of each face.
    n_fixture_faces : int
        The first ``n_fixture_faces`` faces are the reference mesh's.
    front_z_mm : float
        z of the backplate's front face.
    table_y_mm : float
        y of the table top (the fixture's lowest point).
    """

    mesh: trimesh.Trimesh = field(repr=False)
    fixture_mesh: trimesh.Trimesh = field(repr=False)
    labels: np.ndarray = field(repr=False)
    materials: np.ndarray = field(repr=False)
    n_fixture_faces: int
    front_z_mm: float
    table_y_mm: float


def _quad(corners: np.ndarray) -> trimesh.Trimesh:
    return trimesh.Trimesh(vertices=np.asarray(corners, dtype=float),
                           faces=np.array([[0, 1, 2], [0, 2, 3]]), process=False)


def build_scene(bundle: Bundle, layout: SceneLayout | None = None) -> Scene:
    """Put the bundle's reference mesh in front of a wall and on a table.

    Parameters
    ----------
    bundle : Bundle
        Its ``reference`` mesh and ``face_labels`` are used as they are.
    layout : SceneLayout, optional

    Returns
    -------
    Scene
    """
    layout = layout or SceneLayout()
    ref = bundle.reference
    labels = bundle.face_labels
    lo, _hi = np.asarray(ref.bounds[0]), np.asarray(ref.bounds[1])
    h = layout.half_size_mm
    zw = min(float(lo[2]), 0.0) - layout.wall_gap_mm
    yt = float(lo[1])
    # Wall faces +z (toward the camera); table top faces +y.
    wall = _quad([[-h, -h, zw], [h, -h, zw], [h, h, zw], [-h, h, zw]])
    table = _quad([[-h, yt, zw], [-h, yt, h], [h, yt, h], [h, yt, zw]])
    mesh = trimesh.Trimesh(
        vertices=np.vstack((ref.vertices, wall.vertices, table.vertices)),
        faces=np.vstack((ref.faces, wall.faces + len(ref.vertices),
                         table.faces + len(ref.vertices) + len(wall.vertices))),
        process=False,
    )
    plywood = {v for k, v in bundle.parts.items() if k.startswith(("backplate", "marker"))}
    fixture_mat = np.where(np.isin(labels, sorted(plywood)), Material.PLYWOOD, Material.PRINT)
    materials = np.concatenate((fixture_mat, [Material.WALL] * 2, [Material.TABLE] * 2)).astype(np.int64)
    all_labels = np.concatenate((labels, [WALL_LABEL] * 2, [TABLE_LABEL] * 2)).astype(np.int64)
    return Scene(mesh=mesh, fixture_mesh=ref, labels=all_labels, materials=materials, n_fixture_faces=len(ref.faces),
                 front_z_mm=bundle.front_z_mm, table_y_mm=yt)


_SHADOW_T_MIN_MM = 0.01


def visible_from(scene: Scene, points_mm: np.ndarray, target_mm: np.ndarray) -> np.ndarray:
    """Whether the segment from each point to a target is free of the fixture.

    Only the fixture can come between a point of the scene and a camera or
    projector in front of it (the wall and table are planes the target is in
    front of), so only segments that cross the fixture's bounding box are
    ray cast.

    Parameters
    ----------
    scene : Scene
    points_mm : (n, 3) float, mm
        Points on surfaces, fixture frame.
    target_mm : (3,) float, mm
        An imager's, projector's or emitter's centre, fixture frame.

    Returns
    -------
    (n,) bool
        True where nothing lies between the point and the target.
    """
    p = np.asarray(points_mm, dtype=float)
    target = np.asarray(target_mm, dtype=float)
    lo, hi = scene.fixture_mesh.bounds
    # Slab test of the segment p + s (target - p), s in [0, 1], against the grown box.
    s_lo = np.zeros(len(p))
    s_hi = np.ones(len(p))
    pt = np.ascontiguousarray(p.T)  # each coordinate contiguous: the same arithmetic, a third less time
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(3):
            pk = pt[k]
            inv = np.subtract(target[k], pk)
            np.divide(1.0, inv, out=inv)
            a = np.subtract(lo[k] - 0.1, pk)
            a *= inv
            b = np.subtract(hi[k] + 0.1, pk)
            b *= inv
            np.fmax(s_lo, np.fmin(a, b), out=s_lo)
            np.fmin(s_hi, np.fmax(a, b), out=s_hi)
    cand = np.flatnonzero(s_lo <= s_hi)
    visible = np.ones(len(p), dtype=bool)
    if len(cand):
        p_cand = np.take(p, cand, axis=0)  # rows by np.take: the same values as p[cand], several times faster
        d = target[None, :] - p_cand
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        u = d / np.maximum(length, 1e-12)[:, None]
        hits = cast_rays(scene.fixture_mesh, p_cand, u, t_min=_SHADOW_T_MIN_MM)
        visible[cand] = ~(hits.hit & (hits.t < length - _SHADOW_T_MIN_MM))
    return visible
