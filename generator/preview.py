"""A rendered picture of the assembled fixture (``preview.png``).

The reference mesh is ray cast (Embree, through :mod:`depthfix.raycast`) from
a camera above and to the right of the front, shaded with a fixed light
(Lambertian plus ambient), each part or feature in its own colour and each
marker sticker painted in black and white from its dictionary cells, with
its white quiet zone.

Antialiasing is adaptive 2 x 2 supersampling: one ray per pixel first, then
four rays (at the pixel's quarter points, averaged) for every pixel whose
neighbourhood changes part, sticker cell or surface orientation; flat
interiors, where the four samples would agree, keep their single sample.
This gives the edges of full 2 x 2 supersampling at about a fifth of the rays.

The PNG is written by OpenCV without metadata, so the same mesh gives the
same bytes.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import trimesh

from depthfix.aruco import marker_cells
from depthfix.generator.params import FixtureParams
from depthfix.generator.stickers import QUIET_ZONE_CELLS
from depthfix.raycast import cast_rays

__all__ = [
    "BACKGROUND_RGB",
    "FEATURE_PALETTE_RGB",
    "PATTERN_PLATE_RGB",
    "PLYWOOD_RGB",
    "PreviewCamera",
    "part_colors_for",
    "preview_camera",
    "render_preview",
    "write_preview",
]

DEFAULT_SIZE_PX = (1200, 800)
"""Default picture size (width, height), px."""

ELEVATION_DEG = 25.0
"""The camera looks down on the fixture from this far above its front normal, degrees."""

AZIMUTH_DEG = 30.0
"""The camera sits this far to the fixture's right (+x) of its front normal, degrees."""

DISTANCE_FACTOR = 4.0
"""Camera distance from the fixture's centre, in bounding-sphere radii (mild perspective)."""

FRAME_MARGIN = 0.05
"""Blank border around the fixture, as a fraction of the picture's size on each side."""

LIGHT_DIRECTION = (-0.35, 0.55, 1.0)
"""Direction toward the light in the fixture frame (front, upper left); normalised on use."""

AMBIENT = 0.3
"""Share of the light that reaches every surface regardless of its orientation."""

BACKGROUND_RGB = (236, 238, 242)
"""Colour of pixels that see no part."""

PLYWOOD_RGB = (203, 166, 118)
"""Backplate colour (plywood tan)."""

PATTERN_PLATE_RGB = (150, 153, 158)
"""Pattern plate colour (grey filament)."""

FEATURE_PALETTE_RGB = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (188, 189, 34), (23, 190, 207),
)
"""Colours of the pattern's features, in feature order (repeating)."""

UNKNOWN_PART_RGB = (128, 128, 128)
"""Colour of faces whose label has no colour."""

STICKER_WHITE_RGB = (246, 246, 242)
"""Sticker paper."""

STICKER_BLACK_RGB = (18, 18, 18)
"""Marker ink."""

STICKER_PLANE_MM = 0.05
"""A hit this close to a marker's plane, inside its sticker, is painted, mm."""

CREASE_COS = float(np.cos(np.radians(20.0)))
"""Neighbouring pixels whose normals differ by more than 20 degrees get supersampled."""

SUBSAMPLE_OFFSETS_PX = ((-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.25, 0.25))
"""2 x 2 supersampling positions within a pixel, px."""

CHANNEL_MAX = 255
"""Largest 8-bit channel value."""

_BACKGROUND_KEY = -1
_PAINT_NONE, _PAINT_BLACK, _PAINT_WHITE = 0, 1, 2
_PAINT_KINDS = 3


@dataclass(frozen=True)
class PreviewCamera:
    """A pinhole camera in the fixture frame, image axes as OpenCV (x right, y down).

    Attributes
    ----------
    eye_mm : (3,) float, mm
        Camera centre.
    right, down, forward : (3,) float
        Unit vectors of the image x, image y and viewing directions.
    focal_px : float
        Focal length, px.
    cx_px, cy_px : float
        Principal point, px (integer pixels are pixel centres).
    size_px : (int, int)
        Picture (width, height), px.
    """

    eye_mm: np.ndarray
    right: np.ndarray
    down: np.ndarray
    forward: np.ndarray
    focal_px: float
    cx_px: float
    cy_px: float
    size_px: tuple[int, int]

    def project(self, points_mm: np.ndarray) -> np.ndarray:
        """Project fixture points ``(n, 3)`` mm to pixels ``(n, 2)`` (u, v), px."""
        rel = np.asarray(points_mm, dtype=float).reshape(-1, 3) - self.eye_mm
        z = rel @ self.forward
        return np.column_stack((self.focal_px * (rel @ self.right) / z + self.cx_px,
                                self.focal_px * (rel @ self.down) / z + self.cy_px))

    def rays(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Return unit ray directions ``(n, 3)`` through pixel positions ``u``, ``v`` (px)."""
        d = (self.forward[None, :] + ((u - self.cx_px) / self.focal_px)[:, None] * self.right
             + ((v - self.cy_px) / self.focal_px)[:, None] * self.down)
        return d / np.linalg.norm(d, axis=1, keepdims=True)


def preview_camera(mesh: trimesh.Trimesh,
                   size_px: tuple[int, int] = DEFAULT_SIZE_PX) -> PreviewCamera:
    """Frame ``mesh`` from :data:`ELEVATION_DEG` above and :data:`AZIMUTH_DEG` to the right.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The assembly in the fixture frame, mm.
    size_px : (int, int)
        Picture (width, height), px.

    Returns
    -------
    PreviewCamera
        Looking at the centre of the mesh's bounding box, with the focal
        length and principal point chosen so that the whole mesh fills the
        picture less :data:`FRAME_MARGIN` on each side.
    """
    lo, hi = mesh.bounds
    target = (lo + hi) / 2
    radius = float(np.linalg.norm(hi - lo)) / 2
    el, az = np.radians(ELEVATION_DEG), np.radians(AZIMUTH_DEG)
    back = np.array([np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)])
    eye = target + DISTANCE_FACTOR * radius * back
    forward = -back
    right = np.cross(forward, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    width, height = size_px
    unit = PreviewCamera(eye, right, down, forward, 1.0, 0.0, 0.0, size_px)
    uv = unit.project(np.asarray(mesh.vertices))
    span = uv.max(axis=0) - uv.min(axis=0)
    usable = (1 - 2 * FRAME_MARGIN) * np.array([width, height], dtype=float)
    focal = float(np.min(usable / span))
    mid = (uv.max(axis=0) + uv.min(axis=0)) / 2
    return PreviewCamera(eye, right, down, forward, focal, cx_px=(width - 1) / 2 - focal * mid[0],
                         cy_px=(height - 1) / 2 - focal * mid[1], size_px=size_px)


@dataclass(frozen=True)
class _Sticker:
    """A marker's sticker: black square frame and cells."""

    origin: np.ndarray  # (3,) the marker's own top-left corner, mm
    ex: np.ndarray  # (3,) top-left -> top-right, mm
    ey: np.ndarray  # (3,) top-left -> bottom-left, mm
    normal: np.ndarray  # (3,) unit
    cells: np.ndarray  # (n, n) bool, True = white


def _stickers(marker_quads: Sequence[tuple[np.ndarray, np.ndarray]]) -> list[_Sticker]:
    out = []
    for corners, cells in marker_quads:
        c = np.asarray(corners, dtype=float)
        cells = np.asarray(cells, dtype=bool)
        if c.shape != (4, 3):
            raise ValueError(f"marker corners must have shape (4, 3), got {c.shape}")
        if cells.ndim != 2 or cells.shape[0] != cells.shape[1]:
            raise ValueError(f"marker cells must be a square bool array, got shape {cells.shape}")
        ex, ey = c[1] - c[0], c[3] - c[0]
        n = np.cross(ex, ey)
        out.append(_Sticker(c[0], ex, ey, n / np.linalg.norm(n), cells))
    return out


def _samples(mesh: trimesh.Trimesh, face_labels: np.ndarray, colors: np.ndarray,
             stickers: list[_Sticker], cam: PreviewCamera, u: np.ndarray,
             v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shade rays through (u, v) px.

    Returns
    -------
    rgb : (n, 3) float in [0, 1]
    key : (n,) int
        What decides the colour: background, or part label and sticker paint.
    normal : (n, 3) float
        Unit surface normal facing the camera (zero for background).
    """
    d = cam.rays(u, v)
    origins = np.broadcast_to(cam.eye_mm, d.shape)
    hits = cast_rays(mesh, origins, d)
    n = len(u)
    rgb = np.tile(np.asarray(BACKGROUND_RGB, dtype=float) / CHANNEL_MAX, (n, 1))
    key = np.full(n, _BACKGROUND_KEY, dtype=np.int64)
    normal = np.zeros((n, 3))
    idx = np.flatnonzero(hits.hit)
    if len(idx) == 0:
        return rgb, key, normal
    faces = hits.face[idx]
    nrm = np.asarray(mesh.face_normals, dtype=float)[faces]
    nrm *= -np.sign(np.einsum("ij,ij->i", nrm, d[idx]))[:, None]  # two-sided: face the camera
    light = np.asarray(LIGHT_DIRECTION, dtype=float)
    light /= np.linalg.norm(light)
    shade = AMBIENT + (1 - AMBIENT) * np.clip(nrm @ light, 0.0, None)
    labels = face_labels[faces]
    base = colors[labels]
    paint = np.full(len(idx), _PAINT_NONE)
    points = cam.eye_mm + hits.t[idx, None] * d[idx]
    for s in stickers:
        rel = points - s.origin
        on_plane = np.abs(rel @ s.normal) < STICKER_PLANE_MM
        cells_n = s.cells.shape[0]
        a = rel @ s.ex / (s.ex @ s.ex)  # 0..1 across the black square, left to right
        b = rel @ s.ey / (s.ey @ s.ey)  # 0..1 down the black square, top to bottom
        quiet = QUIET_ZONE_CELLS / cells_n
        in_sticker = on_plane & (a >= -quiet) & (a < 1 + quiet) & (b >= -quiet) & (b < 1 + quiet)
        in_square = in_sticker & (a >= 0) & (a < 1) & (b >= 0) & (b < 1)
        col = np.clip(np.floor(a * cells_n).astype(int), 0, cells_n - 1)
        row = np.clip(np.floor(b * cells_n).astype(int), 0, cells_n - 1)
        white = np.where(in_square, s.cells[row, col], True)
        paint = np.where(in_sticker, np.where(white, _PAINT_WHITE, _PAINT_BLACK), paint)
    white_rgb = np.asarray(STICKER_WHITE_RGB) / CHANNEL_MAX
    black_rgb = np.asarray(STICKER_BLACK_RGB) / CHANNEL_MAX
    base = np.where((paint == _PAINT_WHITE)[:, None], white_rgb, base)
    base = np.where((paint == _PAINT_BLACK)[:, None], black_rgb, base)
    rgb[idx] = base * shade[:, None]
    key[idx] = labels.astype(np.int64) * _PAINT_KINDS + paint
    normal[idx] = nrm
    return rgb, key, normal


def _edges(key: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """(h, w) bool: pixels whose 4-neighbourhood changes key or bends by more than a crease."""
    edge = np.zeros(key.shape, dtype=bool)
    for axis in (0, 1):
        a = [slice(None), slice(None)]
        b = [slice(None), slice(None)]
        a[axis], b[axis] = slice(1, None), slice(None, -1)
        ta, tb = tuple(a), tuple(b)
        both_hit = (key[ta] != _BACKGROUND_KEY) & (key[tb] != _BACKGROUND_KEY)
        bend = both_hit & (np.einsum("ijk,ijk->ij", normal[ta], normal[tb]) < CREASE_COS)
        differ = (key[ta] != key[tb]) | bend
        edge[ta] |= differ
        edge[tb] |= differ
    return edge


def render_preview(mesh: trimesh.Trimesh, face_labels: np.ndarray,
                   part_colors: dict[int, tuple[int, int, int]],
                   marker_quads: Sequence[tuple[np.ndarray, np.ndarray]],
                   path: str | os.PathLike[str],
                   size_px: tuple[int, int] = DEFAULT_SIZE_PX) -> None:
    """Render the assembly and write it as a PNG.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The assembly in the fixture frame, mm (e.g. the reference mesh).
    face_labels : (m,) int
        Part or feature label of each face, ``m = len(mesh.faces)``.
    part_colors : dict
        ``{label: (r, g, b)}``, 0-255; labels without a colour are grey.
    marker_quads : sequence of (corners, cells)
        Each marker's black square as ``(4, 3)`` float corners in mm, in OpenCV
        order (its own top-left, top-right, bottom-right, bottom-left), and its
        ``(k + 2, k + 2)`` bool cells (True = white, row 0 = top edge), as
        from :func:`depthfix.aruco.marker_cells`. Painted with a white quiet
        zone of :data:`~depthfix.generator.stickers.QUIET_ZONE_CELLS` cells.
    path : path-like
        Output PNG; it is overwritten.
    size_px : (int, int)
        Picture (width, height), px.

    Notes
    -----
    The camera is :func:`preview_camera`. Rendering a 200k-triangle mesh at
    1200 x 800 casts about 0.8 M rays (one per pixel inside the fixture's projected
    box, four per edge pixel) and takes about 1 s with the BVH build
    (``benchmarks/preview.py``).
    """
    labels = np.asarray(face_labels)
    if labels.shape != (len(mesh.faces),):
        raise ValueError(f"face_labels must have shape ({len(mesh.faces)},), got {labels.shape}")
    width, height = (int(s) for s in size_px)
    top = int(labels.max(initial=0)) + 1
    colors = np.tile(np.asarray(UNKNOWN_PART_RGB, dtype=float) / CHANNEL_MAX, (top, 1))
    for label, rgb in part_colors.items():
        if 0 <= int(label) < top:
            colors[int(label)] = np.asarray(rgb, dtype=float) / CHANNEL_MAX
    stickers = _stickers(marker_quads)
    cam = preview_camera(mesh, (width, height))

    image = np.tile(np.asarray(BACKGROUND_RGB, dtype=float) / CHANNEL_MAX, (height, width, 1))
    key = np.full((height, width), _BACKGROUND_KEY, dtype=np.int64)
    normal = np.zeros((height, width, 3))
    # One ray per pixel centre, inside the mesh's projected box (plus a pixel).
    uv = cam.project(np.asarray(mesh.vertices))
    u0, v0 = np.maximum(np.floor(uv.min(axis=0)).astype(int) - 1, 0)
    u1 = min(int(np.ceil(uv[:, 0].max())) + 1, width - 1)
    v1 = min(int(np.ceil(uv[:, 1].max())) + 1, height - 1)
    vv, uu = np.mgrid[v0:v1 + 1, u0:u1 + 1]
    rgb, k, nrm = _samples(mesh, labels, colors, stickers, cam, uu.ravel().astype(float),
                           vv.ravel().astype(float))
    image[vv, uu] = rgb.reshape(*vv.shape, 3)
    key[vv, uu] = k.reshape(vv.shape)
    normal[vv, uu] = nrm.reshape(*vv.shape, 3)
    # Four rays per edge pixel, averaged.
    ev, eu = np.nonzero(_edges(key, normal))
    if len(ev):
        sub_u = np.concatenate([eu + du for du, _ in SUBSAMPLE_OFFSETS_PX]).astype(float)
        sub_v = np.concatenate([ev + dv for _, dv in SUBSAMPLE_OFFSETS_PX]).astype(float)
        sub, _, _ = _samples(mesh, labels, colors, stickers, cam, sub_u, sub_v)
        image[ev, eu] = sub.reshape(len(SUBSAMPLE_OFFSETS_PX), len(ev), 3).mean(axis=0)
    out = np.clip(np.rint(image * CHANNEL_MAX), 0, CHANNEL_MAX).astype(np.uint8)
    if not cv2.imwrite(os.fspath(path), cv2.cvtColor(out, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}")


def part_colors_for(labels: dict[str, int]) -> dict[int, tuple[int, int, int]]:
    """Colours by face label for a bundle's ``{part or feature: label}`` map.

    The backplate and its marker faces are plywood, the pattern plate grey,
    and the features take :data:`FEATURE_PALETTE_RGB` in label order.
    """
    colors: dict[int, tuple[int, int, int]] = {}
    features = 0
    for name, label in sorted(labels.items(), key=lambda item: item[1]):
        if name == "backplate" or name.startswith("marker-"):
            colors[label] = PLYWOOD_RGB
        elif name == "pattern-plate":
            colors[label] = PATTERN_PLATE_RGB
        else:
            colors[label] = FEATURE_PALETTE_RGB[features % len(FEATURE_PALETTE_RGB)]
            features += 1
    return colors


def write_preview(params: FixtureParams, labels: Mapping[str, int], mesh: trimesh.Trimesh, face_labels: np.ndarray,
                  path: str | os.PathLike[str], size_px: tuple[int, int] = DEFAULT_SIZE_PX) -> None:
    """Render a built fixture's ``preview.png``.

    Parameters
    ----------
    params : FixtureParams
        The built fixture's parameters: the marker dictionary, ids and corners.
    labels : mapping
        ``{part or feature label: face label}`` (``BuiltFixture.labels``).
    mesh : trimesh.Trimesh
        Its reference mesh (fixture frame, mm).
    face_labels : (m,) int
        The mesh's face labels.
    path : path-like
        Output PNG.
    size_px : (int, int)
        Picture (width, height), px.
    """
    quads = [(np.asarray(c, dtype=float), marker_cells(params.marker_dictionary, i))
             for i, c in zip(params.marker_ids, params.marker_corners_mm(), strict=True)]
    render_preview(mesh, face_labels, part_colors_for(labels), quads, path, size_px)
