"""Materials and their procedural texture: what a surface point's albedo is made of, before stickers.

Each face of a :class:`~depthfix.simulator.scene.Scene` has a :class:`Material`
(printed PLA, plywood, the wall, the table) with a :class:`SurfaceLook`: a
linear albedo, varied by a fixed, tileable texture (:data:`TEXTURE`, looked up
with :func:`sample_texture`) on the plane across the face's normal.
:func:`face_looks` gathers a scene's per-face table once, for
:mod:`depthfix.simulator.paint` to shade from.

>>> round(MATERIALS[Material.PRINT].texel_mm, 1)
0.4
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from depthfix.simulator.scene import Material, Scene

__all__ = ["MATERIALS", "TEXTURE", "FaceLooks", "SurfaceLook", "face_looks", "sample_texture"]


@dataclass(frozen=True)
class SurfaceLook:
    """Albedo and texture of a material.

    Attributes
    ----------
    rgb : (3,) float
        Linear albedo in [0, 1].
    texture_amplitude : float
        Relative albedo variation of the procedural texture (0 = uniform).
    texel_mm : float
        Size of one texture cell on the surface, mm.
    """

    rgb: tuple[float, float, float]
    texture_amplitude: float
    texel_mm: float


MATERIALS: dict[Material, SurfaceLook] = {
    Material.PRINT: SurfaceLook((0.80, 0.80, 0.78), 0.04, 0.4),
    Material.PLYWOOD: SurfaceLook((0.72, 0.58, 0.40), 0.12, 1.0),
    Material.WALL: SurfaceLook((0.85, 0.85, 0.82), 0.06, 3.0),
    Material.TABLE: SurfaceLook((0.45, 0.35, 0.25), 0.15, 2.0),
}


def _look_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(k, 3) albedo, (k,) texture amplitude and (k,) 1 / texel_mm, indexed by Material."""
    k = max(int(m) for m in MATERIALS) + 1
    rgb, amp, inv = np.zeros((k, 3)), np.zeros(k), np.ones(k)
    for m, look in MATERIALS.items():
        rgb[int(m)] = look.rgb
        amp[int(m)] = look.texture_amplitude
        inv[int(m)] = 1.0 / look.texel_mm
    return rgb, amp, inv


@dataclass(frozen=True, eq=False)
class FaceLooks:
    """What shading needs of each of a scene's m faces, gathered once: a point then takes its face's row.

    Attributes
    ----------
    normals : (m, 3) float
        Unit face normals.
    axis : (m,) int
        The axis the normal is closest to; the texture lies on the plane across it.
    rgb : (m, 3) float
        Linear albedo of the face's material.
    amplitude : (m,) float
        Its texture amplitude.
    inv_texel : (m,) float
        1 / its ``texel_mm``, per mm.
    front : (m,) bool
        A fixture face turned toward +z (the backplate's front face, where the stickers lie).
    """

    normals: np.ndarray
    axis: np.ndarray
    rgb: np.ndarray
    amplitude: np.ndarray
    inv_texel: np.ndarray
    front: np.ndarray


_LOOKS: weakref.WeakKeyDictionary[Scene, FaceLooks] = weakref.WeakKeyDictionary()


def face_looks(scene: Scene) -> FaceLooks:
    """The scene's :class:`FaceLooks`, built on its first use and kept while the scene lives.

    Parameters
    ----------
    scene : Scene

    Returns
    -------
    FaceLooks
    """
    look = _LOOKS.get(scene)
    if look is None:
        normals = np.ascontiguousarray(scene.mesh.face_normals, dtype=float)
        rgb, amp, inv = _look_tables()
        mats = scene.materials
        look = FaceLooks(normals=normals, axis=np.argmax(np.abs(normals), axis=1), rgb=rgb[mats],
                         amplitude=amp[mats], inv_texel=inv[mats],
                         front=(normals[:, 2] > 0.999) & (np.arange(len(normals)) < scene.n_fixture_faces))
        _LOOKS[scene] = look
    return look


def _noise_texture(size: int = 512, seed: int = 20240611) -> np.ndarray:
    """(size, size) float in about [-1, 1]: fixed, tileable, smoothed random texture."""
    rng = np.random.default_rng(seed)
    base = rng.standard_normal((size, size))
    spectrum = np.fft.fft2(base)
    f = np.fft.fftfreq(size)
    k2 = f[:, None] ** 2 + f[None, :] ** 2
    smooth = np.real(np.fft.ifft2(spectrum * np.exp(-k2 / (2 * 0.12**2))))
    return smooth / (3.0 * smooth.std())


TEXTURE = _noise_texture()
"""(512, 512) float: the materials' texture, tileable; its side is a power of two (:func:`sample_texture`)."""


def sample_texture(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Bilinear, wrapped lookup of :data:`TEXTURE` at texel coordinates (a, b): column a, row b.

    The texture's side is a power of two, so wrapping an index is a mask
    (two's complement: the same as ``% n`` for negative indices too), and the
    four corners are taken from the flattened texture.

    Parameters
    ----------
    a, b : (n,) float
        Texel coordinates (a surface coordinate over the material's ``texel_mm``).

    Returns
    -------
    (n,) float
        The texture there, about [-1, 1].

    Examples
    --------
    >>> n = TEXTURE.shape[0]
    >>> bool(sample_texture(np.array([3.0 - n]), np.array([2.0 + n]))[0] == TEXTURE[2, 3])
    True
    """
    n = TEXTURE.shape[0]
    a0 = np.floor(a)
    b0 = np.floor(b)
    fa, fb = a - a0, b - b0
    i0 = a0.astype(np.int64)
    i0 &= n - 1
    r0 = b0.astype(np.int64)
    r0 &= n - 1
    i1 = i0 + 1
    i1 &= n - 1
    r1 = r0 + 1
    r1 &= n - 1
    r0 *= n
    r1 *= n
    t = TEXTURE.ravel()
    ga, gb = 1 - fa, 1 - fb
    return ((t.take(r0 + i0) * ga + t.take(r0 + i1) * fa) * gb
            + (t.take(r1 + i0) * ga + t.take(r1 + i1) * fa) * fb)
