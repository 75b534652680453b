"""Surface colour: ArUco stickers and shading, over the materials of :mod:`depthfix.simulator.materials`.

The colour image is rendered by ray casting. Each pixel is first sampled at its
centre; pixels whose neighbourhood changes (a face label or a marker sticker)
are then supersampled with 9 samples, one in each cell of a 3 x 3 grid, at
distinct x and y offsets (:func:`supersample_offsets`; OpenCV pixel-centre
convention), and the samples are averaged in linear intensity, so edges are
anti-aliased like in a real camera and unbiased for corner refinement.

Markers are painted from ``fixture.json`` corners and the dictionary bits of
:func:`depthfix.aruco.marker_cells`: a point on the backplate's front face
inside a marker's square (grown by a one-cell white quiet zone) takes the
colour of its cell. Nothing about a marker is hard-coded here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from depthfix.aruco import marker_cells
from depthfix.bundle import Bundle
from depthfix.camera import Intrinsics
from depthfix.pose import Pose
from depthfix.raycast import PixelCast, RayHits, cast_rays, pixel_rays
from depthfix.simulator.materials import face_looks, sample_texture
from depthfix.simulator.scene import Scene

__all__ = [
    "Lighting",
    "MarkerSticker",
    "albedo",
    "cast_subpixels",
    "marker_stickers",
    "render_color",
    "render_image",
    "shade",
    "supersample_offsets",
    "to_uint8",
]

SUPERSAMPLE = 3
_CHUNK_POINTS = 1 << 19  # surface points shaded at once (bounds the memory of a large camera's render)


def supersample_offsets(n: int = SUPERSAMPLE) -> np.ndarray:
    """Sub-pixel sample offsets of an n x n stratified ("n-rooks") pattern.

    Each of the n x n cells of the pixel gets one sample, and the n**2 samples
    have distinct x and distinct y offsets, ``(k + 0.5) / n**2 - 0.5``. An
    edge aligned with the pixel grid is then covered in steps of 1 / n**2
    instead of 1 / n, which keeps the corner bias of a 3 x 3 grid
    (up to 1/6 px) down to 1/18 px.

    Returns
    -------
    (n * n, 2) float, px
        (du, dv) offsets from the pixel centre, in [-0.5, 0.5).
    """
    a, b = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    du = (a * n + b + 0.5) / (n * n) - 0.5
    dv = (b * n + a + 0.5) / (n * n) - 0.5
    return np.column_stack((du.ravel(), dv.ravel()))
_ON_PLANE_MM = 1e-3


STICKER_WHITE = 0.90
STICKER_BLACK = 0.04


@dataclass(frozen=True)
class Lighting:
    """A point light near the camera plus ambient light.

    Attributes
    ----------
    light_offset_mm : (3,) float, mm
        Light position in the camera frame (x right, y down): default above
        and left of the lens, as a room light would be.
    ambient : float
        Ambient fraction of the light.
    diffuse : float
        Lambertian fraction of the light.
    color_noise_dn : float
        Standard deviation of the sensor noise added to the 8-bit image, DN.
    gamma : float
        Encoding gamma of ``color.png``. 1 (default) stores linear radiance,
        as a linear sensor does; anti-aliased edges then sit where they are.
        2.2 looks like a webcam's sRGB, but its non-linearity moves every
        partly covered edge pixel and biases marker corners by a tenth of a
        pixel or more.
    """

    light_offset_mm: tuple[float, float, float] = (-250.0, -400.0, 0.0)
    ambient: float = 0.25
    diffuse: float = 0.75
    color_noise_dn: float = 1.0
    gamma: float = 1.0


@dataclass(frozen=True)
class MarkerSticker:
    """One marker, prepared for painting.

    Attributes
    ----------
    origin_mm : (3,) float, mm
        The marker's own top-left corner, fixture frame.
    ex, ey : (3,) float
        Unit vectors from the top-left corner toward top-right and bottom-left.
    size_mm : float
        Side of the black square, mm.
    cells : (k, k) bool
        True where the cell is white (border included).
    quiet_cells : float
        Width of the white quiet zone around the square, in cells.
    """

    origin_mm: np.ndarray = field(repr=False)
    ex: np.ndarray = field(repr=False)
    ey: np.ndarray = field(repr=False)
    size_mm: float
    cells: np.ndarray = field(repr=False)
    quiet_cells: float = 1.0

    def outline_mm(self) -> np.ndarray:
        """(4, 3) float, mm: the sticker's outer corners (square plus quiet zone)."""
        q = self.quiet_cells * self.size_mm / len(self.cells)
        a, b = -q, self.size_mm + q
        return np.array([self.origin_mm + s * self.ex + t * self.ey for s, t in ((a, a), (b, a), (b, b), (a, b))])


def marker_stickers(bundle: Bundle) -> list[MarkerSticker]:
    """The bundle's markers as stickers, from ``fixture.json`` corners and dictionary bits."""
    out = []
    for m in bundle.markers:
        c = m.corners_mm
        ex = (c[1] - c[0]) / np.linalg.norm(c[1] - c[0])
        ey = (c[3] - c[0]) / np.linalg.norm(c[3] - c[0])
        out.append(MarkerSticker(origin_mm=c[0].copy(), ex=ex, ey=ey, size_mm=m.size_mm,
                                 cells=marker_cells(bundle.dictionary, m.id)))
    return out


def albedo(scene: Scene, stickers: list[MarkerSticker], points_mm: np.ndarray,
           faces: np.ndarray) -> np.ndarray:
    """Return the linear albedo of surface points, texture and stickers included.

    Parameters
    ----------
    scene : Scene
    stickers : list of MarkerSticker
    points_mm : (n, 3) float, mm
        Points on the scene's faces, fixture frame.
    faces : (n,) int
        The faces they lie on (all >= 0).

    Returns
    -------
    (n, 3) float
        Linear RGB albedo in about [0, 1].
    """
    look = face_looks(scene)
    p = points_mm
    axis = look.axis[faces]  # texture on the plane the face is closest to
    ua = np.where(axis == 0, p[:, 1], p[:, 0])
    ub = np.where(axis == 2, p[:, 1], p[:, 2])
    inv_texel = look.inv_texel[faces]
    tex = sample_texture(ua * inv_texel, ub * inv_texel)
    rgb = np.take(look.rgb, faces, axis=0) * (1.0 + look.amplitude[faces] * tex)[:, None]  # take: rows, fast
    on_front = (np.abs(points_mm[:, 2] - scene.front_z_mm) < _ON_PLANE_MM) & look.front[faces]
    idx = np.flatnonzero(on_front)
    front = np.take(points_mm, idx, axis=0)
    for st in stickers:
        if len(idx) == 0:
            break
        rel = front - st.origin_mm
        s = rel @ st.ex / st.size_mm
        t = rel @ st.ey / st.size_mm
        k = len(st.cells)
        q = st.quiet_cells / k
        inside = (s >= -q) & (s < 1 + q) & (t >= -q) & (t < 1 + q)
        if not inside.any():
            continue
        si, ti = s[inside], t[inside]
        in_square = (si >= 0) & (si < 1) & (ti >= 0) & (ti < 1)
        col = np.clip(np.floor(si * k).astype(np.int64), 0, k - 1)
        row = np.clip(np.floor(ti * k).astype(np.int64), 0, k - 1)
        white = ~in_square | st.cells[row, col]
        rgb[idx[inside]] = np.where(white, STICKER_WHITE, STICKER_BLACK)[:, None]
    return rgb


def shade(scene: Scene, stickers: list[MarkerSticker], points_mm: np.ndarray, faces: np.ndarray,
          directions: np.ndarray, light_mm: np.ndarray, lighting: Lighting,
          surface_albedo: np.ndarray | None = None) -> np.ndarray:
    """Shade hit points with the Lambertian room light.

    Parameters
    ----------
    scene : Scene
    stickers : list of MarkerSticker
    points_mm : (n, 3) float, mm
        Hit points, fixture frame.
    faces : (n,) int
        Faces hit (all >= 0).
    directions : (n, 3) float
        The rays that hit them, fixture frame (any length).
    light_mm : (3,) float, mm
        Light position, fixture frame.
    lighting : Lighting
    surface_albedo : (n, 3) float, optional
        The points' :func:`albedo`, if already computed.

    Returns
    -------
    (n, 3) float
        Linear radiance in about [0, 1].
    """
    rgb = albedo(scene, stickers, points_mm, faces) if surface_albedo is None else surface_albedo
    normals = np.take(face_looks(scene).normals, faces, axis=0)
    facing = np.where(np.einsum("ij,ij->i", normals, directions) > 0, -1.0, 1.0)
    to_light = light_mm - points_mm
    inv_len = 1.0 / np.sqrt(np.einsum("ij,ij->i", to_light, to_light))
    lambert = np.clip(np.einsum("ij,ij->i", normals, to_light) * facing * inv_len, 0.0, 1.0)
    return rgb * (lighting.ambient + lighting.diffuse * lambert)[:, None]


def _edge_mask(labels: np.ndarray) -> np.ndarray:
    """(h, w) bool: pixels whose label differs from a 4-neighbour's."""
    m = np.zeros(labels.shape, dtype=bool)
    dx = labels[:, 1:] != labels[:, :-1]
    dy = labels[1:, :] != labels[:-1, :]
    m[:, 1:] |= dx
    m[:, :-1] |= dx
    m[1:, :] |= dy
    m[:-1, :] |= dy
    return m


def _sticker_mask(stickers: list[MarkerSticker], intrinsics: Intrinsics, pose: Pose) -> np.ndarray:
    """(h, w) bool: pixels within the projected bounding box of any sticker, grown by 2 px."""
    h, w = intrinsics.height, intrinsics.width
    m = np.zeros((h, w), dtype=bool)
    for st in stickers:
        pc = pose.to_camera(st.outline_mm())
        if (pc[:, 2] <= 0).any():
            continue
        uv = intrinsics.project(pc)
        if not np.isfinite(uv).all():
            continue
        u0, v0 = np.floor(uv.min(axis=0)).astype(int) - 2
        u1, v1 = np.ceil(uv.max(axis=0)).astype(int) + 2
        m[max(v0, 0):max(min(v1 + 1, h), 0), max(u0, 0):max(min(u1 + 1, w), 0)] = True
    return m


def cast_subpixels(scene: Scene, cast: PixelCast, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, RayHits]:
    """Cast the :func:`supersample_offsets` sub-pixel rays of pixels ``(u, v)`` of a camera.

    Parameters
    ----------
    scene : Scene
    cast : PixelCast
        The camera (its intrinsics, lens and pose).
    u, v : (k,) int
        The pixels.

    Returns
    -------
    directions : (k * 9, 3) float
        Fixture-frame rays, pixel by pixel, 9 samples each.
    hits : RayHits
    """
    offs = supersample_offsets()
    su = (u[:, None] + offs[None, :, 0]).ravel()
    sv = (v[:, None] + offs[None, :, 1]).ravel()
    d = np.einsum("ij,jk->ik", pixel_rays(cast.intrinsics, np.column_stack((su, sv))), cast.pose.R_camera_from_fixture)
    return d, cast_rays(scene.mesh, cast.origin_mm, d)


def render_image(scene: Scene, cast: PixelCast, radiance: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
                 channels: int, extra_mask: np.ndarray | None = None, background: float = 0.0) -> np.ndarray:
    """Render an anti-aliased linear image of the scene.

    Parameters
    ----------
    scene : Scene
    cast : PixelCast
        The camera's pixel-centre rays and hits, already cast by the caller
        (for the depth image).
    radiance : callable
        ``radiance(points_mm (n, 3), faces (n,), directions (n, 3)) -> (n, channels)``:
        linear radiance of hit points, all in the fixture frame.
    channels : int
        Number of image channels.
    extra_mask : (h, w) bool, optional
        More pixels to supersample, besides those where the face label changes.
    background : float
        Radiance where a ray hits nothing.

    Returns
    -------
    (h, w, channels) float
        Linear radiance.
    """
    h, w = cast.intrinsics.height, cast.intrinsics.width
    origin = cast.origin_mm
    d_fix = cast.rays_fixture
    centre_face = cast.hits.face
    img = np.full((h * w, channels), background)
    hit = centre_face >= 0
    idx = np.flatnonzero(hit)
    for start in range(0, len(idx), _CHUNK_POINTS):  # in blocks: shading's temporaries stay small
        k = idx[start:start + _CHUNK_POINTS]
        dk = np.take(d_fix, k, axis=0)  # rows by np.take: the same values as d_fix[k], several times faster
        img[k] = radiance(origin + cast.hits.t[k, None] * dk, centre_face[k], dk)
    labels = np.where(hit, scene.labels[np.maximum(centre_face, 0)], -(10**9)).reshape(h, w)
    need = _edge_mask(labels)
    if extra_mask is not None:
        need |= extra_mask
    v, u = np.nonzero(need)
    if len(v):
        d, hits = cast_subpixels(scene, cast, u, v)
        sub = np.full((len(d), channels), background)
        ok = np.flatnonzero(hits.hit)
        for start in range(0, len(ok), _CHUNK_POINTS):
            k = ok[start:start + _CHUNK_POINTS]
            dk = np.take(d, k, axis=0)
            sub[k] = radiance(origin + hits.t[k, None] * dk, hits.face[k], dk)
        img[v * w + u] = sub.reshape(len(v), SUPERSAMPLE * SUPERSAMPLE, channels).mean(axis=1)
    return img.reshape(h, w, channels)


def render_color(scene: Scene, stickers: list[MarkerSticker], cast: PixelCast, lighting: Lighting) -> np.ndarray:
    """The linear RGB image of the output camera, markers supersampled.

    Parameters
    ----------
    scene : Scene
    stickers : list of MarkerSticker
    cast : PixelCast
        The output camera's pixel-centre cast.
    lighting : Lighting
        The light sits at ``lighting.light_offset_mm`` in this camera's frame.

    Returns
    -------
    (h, w, 3) float
        Linear radiance.
    """
    light = cast.pose.to_fixture(np.asarray(lighting.light_offset_mm, dtype=float)[None, :])[0]

    def radiance(p: np.ndarray, f: np.ndarray, d: np.ndarray) -> np.ndarray:
        return shade(scene, stickers, p, f, d, light, lighting)

    return render_image(scene, cast, radiance, 3, extra_mask=_sticker_mask(stickers, cast.intrinsics, cast.pose))


def to_uint8(linear: np.ndarray, rng: np.random.Generator, noise_dn: float,
             gamma: float = 2.2) -> np.ndarray:
    """Encode linear radiance as 8-bit values with sensor noise.

    Parameters
    ----------
    linear : (h, w) or (h, w, 3) float
        Linear radiance, about [0, 1].
    rng : numpy.random.Generator
    noise_dn : float
        Standard deviation of additive noise, DN.
    gamma : float
        Display gamma of the encoding (2.2 for colour, 1 for linear IR).

    Returns
    -------
    same shape, uint8
    """
    enc = 255.0 * np.clip(linear, 0.0, 1.0) ** (1.0 / gamma)
    if noise_dn > 0:
        enc = enc + rng.normal(0.0, noise_dn, size=enc.shape)
    return np.clip(np.rint(enc), 0, 255).astype(np.uint8)
