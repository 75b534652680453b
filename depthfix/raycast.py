"""Ray casting against triangle meshes, with exact hit distances.

Embree (through ``embreex``, the engine of ``trimesh.ray.ray_pyembree``)
finds which triangle each ray hits first; it works in float32, so the hit distance is then
recomputed in float64 as the intersection of the ray with that triangle's
plane. A depth rendered with :func:`render_depth` is therefore the exact z of
the ray hit at each pixel centre (to float64 rounding), which is what the
simulator's ``none`` model promises and what occlusion tests need.

A camera's rays go through its lens (:meth:`depthfix.camera.Intrinsics.rays`):
a distorted camera is rendered correctly, each pixel centre seeing along its
undistorted ray. Used by the simulator (depth and colour rendering, stereo
occlusion), the evaluator (occlusion-aware completeness) and the generator
(previews).

>>> import trimesh
>>> from depthfix.pose import Pose
>>> wall = trimesh.creation.box((2000.0, 2000.0, 1.0))
>>> k = Intrinsics(width=4, height=3, fx=4.0, fy=4.0, ppx=1.5, ppy=1.0)
>>> depth, face = render_depth(wall, k, Pose(np.eye(3), np.array([0.0, 0.0, 500.5])))
>>> float(depth[1, 2]), bool((face >= 0).all())
(500.0, True)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh

from depthfix.camera import Intrinsics
from depthfix.meshrecord import MeshRecord
from depthfix.pose import Pose

if TYPE_CHECKING:
    import trimesh

    Mesh = trimesh.Trimesh | MeshRecord

__all__ = ["PixelCast", "RayHits", "Spheres", "cast_pixels", "cast_rays", "cast_spheres", "hit_window", "pixel_rays",
           "render_depth"]


@dataclass(frozen=True)
class RayHits:
    """The first hit of each of n rays.

    Attributes
    ----------
    hit : (n,) bool
        The ray hits the mesh.
    t : (n,) float
        Ray parameter of the hit, in units of the ray's direction vector (for
        unit directions, the distance in mesh units, mm); ``inf`` where the ray
        misses.
    face : (n,) int
        Index of the face hit, ``-1`` where the ray misses.
    """

    hit: np.ndarray = field(repr=False)
    t: np.ndarray = field(repr=False)
    face: np.ndarray = field(repr=False)

    def points(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """Hit points ``origins + t * directions``.

        Parameters
        ----------
        origins : (n, 3) or (3,) float
            The rays' origins, as cast.
        directions : (n, 3) float
            The rays' directions, as cast.

        Returns
        -------
        (n, 3) float
            Hit points in mesh units; NaN where the ray misses.
        """
        t = np.where(self.hit, self.t, np.nan)
        return np.asarray(origins, dtype=float) + t[:, None] * np.asarray(directions, dtype=float)


_CACHE_KEY = "depthfix.raycast.embree"


def _cached(mesh: Mesh, key: str) -> Any:
    """What the mesh's cache holds under ``key`` (``None``: nothing).

    A :class:`~depthfix.meshrecord.MeshRecord`'s dict, or trimesh's per-mesh
    cache, which trimesh clears when the mesh's vertices or faces change.
    """
    return mesh.cache.get(key) if isinstance(mesh, MeshRecord) else mesh._cache[key]


def _store(mesh: Mesh, key: str, value: Any) -> None:
    (mesh.cache if isinstance(mesh, MeshRecord) else mesh._cache)[key] = value


def _embree(mesh: Mesh) -> tuple[np.ndarray, rtcore_scene.EmbreeScene]:
    """Return the mesh's Embree scene and the centre it is shifted by, built once.

    The scene lives in the mesh's cache (:func:`_cached`). Vertices are centred
    before the float32 conversion, so Embree's resolution is relative to the
    mesh's size.
    """
    cached = _cached(mesh, _CACHE_KEY)
    if cached is None:
        centre = np.asarray(mesh.bounds, dtype=np.float64).mean(axis=0)
        scene = rtcore_scene.EmbreeScene()
        TriangleMesh(scene=scene, vertices=(np.asarray(mesh.vertices) - centre).astype(np.float32),
                     indices=np.asarray(mesh.faces).astype(np.int32))
        cached = (centre, scene)
        _store(mesh, _CACHE_KEY, cached)
    return cached


def cast_rays(mesh: Mesh, origins: np.ndarray, directions: np.ndarray,
              *, t_min: float = 0.0) -> RayHits:
    """Cast rays and return the first hit of each.

    Parameters
    ----------
    mesh : trimesh.Trimesh or MeshRecord
        The mesh, in any length unit (mm throughout depthfix).
    origins : (n, 3) or (3,) float
        Ray origins, mesh units; a single (3,) origin is shared by all rays
        (a camera), which is faster.
    directions : (n, 3) float
        Ray directions; need not be unit length. ``t`` is returned in units of
        these vectors, so a camera ray scaled to z = 1 gives t = depth z.
    t_min : float
        Hits with a ray parameter at or below this are ignored and the ray is
        continued past them (use a small positive value for shadow rays that
        start on a surface).

    Returns
    -------
    RayHits
        ``t`` is exact in float64: the ray's intersection with the plane of
        the face Embree reports.
    """
    d = np.ascontiguousarray(directions, dtype=np.float64)
    o = np.asarray(origins, dtype=np.float64)
    single = o.shape == (3,)
    if d.ndim != 2 or d.shape[1] != 3 or not (single or o.shape == d.shape):
        raise ValueError(f"origins must have shape (n, 3) or (3,) and directions (n, 3); "
                         f"got {o.shape} and {d.shape}")
    n = len(d)
    face = np.full(n, -1, dtype=np.int64)
    t = np.full(n, np.inf)
    fd = np.isfinite(d)
    finite = fd[:, 0] & fd[:, 1] & fd[:, 2]  # np.all(axis=1), faster on three columns
    finite &= np.isfinite(o).all() if single else np.isfinite(o).all(axis=1)
    if not finite.all():  # a pixel the lens model cannot map: a miss, never a ray Embree is handed
        sub = cast_rays(mesh, o if single else o[finite], d[finite], t_min=t_min)
        face[finite], t[finite] = sub.face, sub.t
        return RayHits(hit=face >= 0, t=t, face=face)
    if n == 0 or len(mesh.faces) == 0:
        return RayHits(hit=face >= 0, t=t, face=face)
    centre, scene = _embree(mesh)
    normals, offsets = _planes(mesh)
    eps = 1e-6 * max(float(mesh.scale), 1.0)  # above Embree's float32 resolution
    d32 = d.astype(np.float32)
    if single:  # every row is the same (o - centre) in float32: computed once, copied down
        o32 = np.empty(d.shape, dtype=np.float32)
        o32[:] = (o - centre).astype(np.float32)
    else:
        o32 = (o - centre).astype(np.float32)
    todo: np.ndarray | None = None  # None: all rays, in order
    # Embree is float32; a shadow ray from a surface may re-hit its own face, so
    # rays whose hit lies at or below t_min are restarted just past it.
    for _ in range(8):
        if todo is None:
            f = np.asarray(scene.run(o32, d32), dtype=np.int64)
            rays = np.flatnonzero(f >= 0)
            faces = f[rays]
        else:
            f = np.asarray(scene.run(np.take(o32, todo, axis=0), np.take(d32, todo, axis=0)), dtype=np.int64)
            got = f >= 0
            rays, faces = todo[got], f[got]
        tt = _plane_t(normals, offsets, faces, rays, o, d)
        ok = np.isfinite(tt) & (tt > t_min)
        face[rays[ok]] = faces[ok]
        t[rays[ok]] = tt[ok]
        retry = rays[~ok]
        if len(retry) == 0:
            break
        d_retry = np.take(d, retry, axis=0)
        length = np.linalg.norm(d_retry, axis=1)
        step = np.where(np.isfinite(tt[~ok]), np.maximum(tt[~ok], t_min), t_min)
        o_retry = o if single else np.take(o, retry, axis=0)
        o32[retry] = (o_retry + (step + eps / length)[:, None] * d_retry - centre).astype(np.float32)
        todo = retry
    return RayHits(hit=face >= 0, t=t, face=face)


def _plane_t(normals: np.ndarray, offsets: np.ndarray, faces: np.ndarray, rays: np.ndarray, o: np.ndarray,
             d: np.ndarray) -> np.ndarray:
    """(k,) float: ``t`` where rays ``rays`` (sorted numbers) meet the planes of ``faces``; inf or NaN where parallel.

    ``o`` is (3,), one origin, or (n, 3); ``d`` is (n, 3). Rows are gathered with ``np.take`` (the same values as
    fancy indexing, several times faster), and not at all where every ray hit.
    """
    nf = np.take(normals, faces, axis=0)
    o_dot = nf @ o if o.ndim == 1 else np.einsum("ij,ij->i", nf, np.take(o, rays, axis=0))
    d_rays = d if len(rays) == len(d) else np.take(d, rays, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return (np.take(offsets, faces) - o_dot) / np.einsum("ij,ij->i", nf, d_rays)


def _planes(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """(m, 3) unit face normals and (m,) plane offsets ``n . v0``, cached on the mesh."""
    key = _CACHE_KEY + ".planes"
    cached = _cached(mesh, key)
    if cached is None:
        normals = np.asarray(mesh.face_normals, dtype=np.float64)
        v0 = np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces)[:, 0]]
        cached = (normals, np.einsum("ij,ij->i", normals, v0))
        _store(mesh, key, cached)
    return cached


def pixel_rays(intrinsics: Intrinsics, uv: np.ndarray | None = None) -> np.ndarray:
    """Camera-frame ray directions through pixels, through the lens, scaled to z = 1.

    Parameters
    ----------
    intrinsics : Intrinsics
    uv : (n, 2) float, px, optional
        Pixel positions (OpenCV centre convention). Default: every pixel
        centre in row-major order, ``n = width * height`` (cached per
        intrinsics, read-only).

    Returns
    -------
    (n, 3) float
        :meth:`Intrinsics.rays <depthfix.camera.Intrinsics.rays>`: ideal
        ``(x, y, 1)``, distortion removed; NaN where the lens has no inverse.
    """
    if uv is None:
        return intrinsics.ray_map().reshape(-1, 3)
    return intrinsics.rays(uv)


@dataclass(frozen=True, eq=False)
class PixelCast:
    """One camera's pixel-centre rays cast into a mesh.

    Attributes
    ----------
    intrinsics : Intrinsics
    pose : Pose
        The camera's pose, ``p_camera = R @ p_fixture + t``.
    rays_camera : (h * w, 3) float
        Camera-frame rays of the pixel centres, scaled to z = 1, row-major.
    rays_fixture : (h * w, 3) float
        The same rays in the fixture frame (``R.T @ ray``).
    hits : RayHits
        Their first hits; ``hits.t`` is z in the camera frame, mm.
    """

    intrinsics: Intrinsics
    pose: Pose
    rays_camera: np.ndarray = field(repr=False)
    rays_fixture: np.ndarray = field(repr=False)
    hits: RayHits = field(repr=False)

    @property
    def origin_mm(self) -> np.ndarray:
        """(3,) float, mm: the camera centre in the fixture frame."""
        return self.pose.camera_center_mm

    @property
    def depth_mm(self) -> np.ndarray:
        """(h, w) float, mm: z of the first hit, NaN where the ray misses."""
        k = self.intrinsics
        return np.where(self.hits.hit, self.hits.t, np.nan).reshape(k.height, k.width)

    @property
    def face(self) -> np.ndarray:
        """(h, w) int: face hit, -1 where the ray misses."""
        return self.hits.face.reshape(self.intrinsics.height, self.intrinsics.width)

    def points_mm(self, index: np.ndarray | None = None) -> np.ndarray:
        """(n, 3) float, mm: hit points in the fixture frame (of rays ``index``, default all); NaN for misses.

        ``index``: (n,) int, ray numbers (a boolean mask is refused).
        """
        if index is None:
            t, rays = np.where(self.hits.hit, self.hits.t, np.nan), self.rays_fixture
        else:
            index = np.asarray(index)
            if index.dtype == bool:
                raise TypeError("index must be ray numbers (np.flatnonzero of a mask), not a boolean mask")
            t = np.where(self.hits.hit[index], self.hits.t[index], np.nan)
            rays = np.take(self.rays_fixture, index, axis=0)
        return self.origin_mm + t[:, None] * rays


def cast_pixels(mesh: Mesh, intrinsics: Intrinsics, pose: Pose) -> PixelCast:
    """Cast one ray through every pixel centre of a camera.

    Parameters
    ----------
    mesh : trimesh.Trimesh or MeshRecord
        The scene in the fixture frame, mm.
    intrinsics : Intrinsics
        The camera; rays go through its lens model.
    pose : Pose
        ``p_camera = R @ p_fixture + t``.

    Returns
    -------
    PixelCast
    """
    d_cam = pixel_rays(intrinsics)
    d_fix = np.einsum("ij,jk->ik", d_cam, pose.R_camera_from_fixture)  # rows R.T @ d; einsum: no BLAS threads
    hits = cast_rays(mesh, pose.camera_center_mm, d_fix)
    return PixelCast(intrinsics=intrinsics, pose=pose, rays_camera=d_cam, rays_fixture=d_fix, hits=hits)


def hit_window(face: np.ndarray) -> tuple[int, int, int, int]:
    """The smallest rectangle of a rendering that holds every hit.

    Parameters
    ----------
    face : (h, w) int
        The face per pixel, -1 where the ray misses (:func:`render_depth`).

    Returns
    -------
    v0, v1, u0, u1 : int
        Rows ``v0:v1`` and columns ``u0:u1``; all zero when nothing is hit.

    >>> face = np.full((4, 6), -1)
    >>> face[1, 2] = face[2, 4] = 7
    >>> hit_window(face), hit_window(np.full((2, 2), -1))
    ((1, 3, 2, 5), (0, 0, 0, 0))
    """
    hit = np.asarray(face) >= 0
    rows = np.flatnonzero(hit.any(axis=1))
    if not len(rows):
        return 0, 0, 0, 0
    cols = np.flatnonzero(hit[rows[0]:rows[-1] + 1].any(axis=0))
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1


def render_depth(mesh: Mesh, intrinsics: Intrinsics, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """Render a depth image of a mesh, one ray per pixel centre, through the lens.

    Parameters
    ----------
    mesh : trimesh.Trimesh or MeshRecord
        The scene in the fixture frame, mm.
    intrinsics : Intrinsics
        The camera (its lens model is applied).
    pose : Pose
        ``p_camera = R @ p_fixture + t``.

    Returns
    -------
    depth_mm : (height, width) float, mm
        z of the first hit at each pixel centre; NaN where the ray misses.
    face_index : (height, width) int
        Index of the face hit, ``-1`` where the ray misses.
    """
    if not isinstance(pose, Pose):
        raise TypeError(f"render_depth needs a depthfix.pose.Pose, not {type(pose).__name__}")
    cast = cast_pixels(mesh, intrinsics, pose)
    return cast.depth_mm, cast.face


@dataclass(frozen=True, eq=False)
class Spheres:
    """Spheres, ray-cast in closed form (:func:`cast_spheres`): exact, with no tessellation to build or search.

    Attributes
    ----------
    centers_mm : (k, 3) float, mm
    radii_mm : (k,) float, mm
    """

    centers_mm: np.ndarray
    radii_mm: np.ndarray

    @property
    def top_z_mm(self) -> float:
        """The highest z of any sphere, mm (``-inf`` for none)."""
        return float((self.centers_mm[:, 2] + self.radii_mm).max()) if len(self.radii_mm) else -math.inf


def cast_spheres(spheres: Spheres, origin: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """The ray parameter of each ray's first hit on any of the spheres, from one origin outside them all.

    The nearer root of ``|o + t d - c|² = r²``, in the form that does not
    cancel (``q = -(b + sign(b) sqrt(b² - 4ac)) / 2``, roots ``q / a`` and
    ``c / q``), for each sphere; the least positive one over the spheres.

    Parameters
    ----------
    spheres : Spheres
    origin : (3,) float, mm
        The rays' common origin (a camera centre), outside every sphere.
    directions : (n, 3) float
        Need not be unit length: ``t`` is in their units (a camera ray scaled
        to z = 1 gives the depth).

    Returns
    -------
    (n,) float
        ``t`` of the first hit; ``inf`` where a ray meets no sphere.

    Examples
    --------
    A ray through the centre meets the sphere a radius short of it; one
    that passes it by, never:

    >>> s = Spheres(np.array([[0.0, 0.0, 10.0]]), np.array([2.0]))
    >>> cast_spheres(s, np.zeros(3), np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]])).tolist()
    [8.0, inf]
    """
    d = np.asarray(directions, dtype=np.float64)
    best = np.full(len(d), np.inf)
    a = np.einsum("ij,ij->i", d, d)
    for c, r in zip(np.asarray(spheres.centers_mm, dtype=float), np.asarray(spheres.radii_mm, dtype=float),
                    strict=True):
        oc = np.asarray(origin, dtype=float) - c
        b = 2.0 * (d @ oc)
        cc = float(oc @ oc) - r * r
        disc = b * b - 4.0 * a * cc
        meets = disc >= 0
        with np.errstate(invalid="ignore", divide="ignore"):
            q = -0.5 * (b + np.copysign(np.sqrt(np.where(meets, disc, 0.0)), b))
            t = np.minimum(np.where(q != 0, cc / q, np.inf), q / a)  # both roots are positive from outside
        best = np.where(meets & (t > 0) & (t < best), t, best)
    return best
