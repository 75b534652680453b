"""The simulator's surface colour (``depthfix.simulator.materials`` and ``paint``) against closed forms.

Oracles: the texture's own texels at integer coordinates (a bilinear lookup there is the texel, wrapped
with the texture's period), the materials table (``MATERIALS``) for a face's albedo, and the marker's
dictionary bits (``depthfix.aruco.marker_cells``) for a sticker's cells.
"""

from __future__ import annotations

import numpy as np
import pytest

from depthfix.aruco import marker_cells
from depthfix.bundle import load_bundle
from depthfix.simulator.materials import MATERIALS, TEXTURE, sample_texture
from depthfix.simulator.paint import STICKER_BLACK, STICKER_WHITE, albedo, marker_stickers
from depthfix.simulator.scene import Material, build_scene

N = TEXTURE.shape[0]


def test_the_texture_at_a_texel_is_that_texel_wrapped_with_its_period():
    """At integer coordinates the bilinear weights are 1 and 0: the lookup is the texel at (a mod n, b mod n)."""
    rng = np.random.default_rng(5)
    a = np.concatenate((rng.integers(-5 * N, 5 * N, 2000), [0, N - 1, N, -1, -N, -N - 1])).astype(float)
    b = np.concatenate((rng.integers(-5 * N, 5 * N, 2000), [0, N, N - 1, -N, -1, 2 * N + 3])).astype(float)
    got = sample_texture(a, b)
    np.testing.assert_array_equal(got, TEXTURE[b.astype(int) % N, a.astype(int) % N])  # row b, column a


def test_the_texture_between_texels_is_their_bilinear_mean_across_the_wrap():
    """Half-way between columns n - 1 and 0 (and rows), the lookup is the mean of the texels either side.

    Exact: the weights 1/2, 1/4 and 3/4 are exact, a product with 0 or 1 adds nothing, so the lookup and
    the expectation round the same sum once.
    """
    i = np.array([N - 1, -1, 3, 2 * N - 1])
    j = np.array([7, N - 1, -1, 0])
    half = sample_texture(i + 0.5, j.astype(float))
    np.testing.assert_array_equal(half, (TEXTURE[j % N, i % N] + TEXTURE[j % N, (i + 1) % N]) / 2)
    quarter = sample_texture(i.astype(float), j + 0.25)
    np.testing.assert_array_equal(quarter, 0.75 * TEXTURE[j % N, i % N] + 0.25 * TEXTURE[(j + 1) % N, i % N])


@pytest.fixture(scope="module")
def scene_and_stickers(vertical_cylinders_bundle):
    bundle = load_bundle(vertical_cylinders_bundle)
    return build_scene(bundle), marker_stickers(bundle), bundle


def test_a_face_takes_its_materials_albedo_and_texture(scene_and_stickers):
    """A point on any face: ``rgb * (1 + amplitude * texture)`` of its face's material, textured on the plane
    across the normal's largest component (the materials table and the texture: no sticker)."""
    scene, _, _ = scene_and_stickers
    rng = np.random.default_rng(2)
    faces = rng.integers(0, len(scene.mesh.faces), 3000)
    w = rng.dirichlet(np.ones(3), len(faces))
    points = np.einsum("ij,ijk->ik", w, scene.mesh.triangles[faces])  # on the faces
    got = albedo(scene, [], points, faces)
    normals = scene.mesh.face_normals[faces]
    for k in range(0, len(faces), 97):
        look = MATERIALS[Material(int(scene.materials[faces[k]]))]
        axis = int(np.argmax(np.abs(normals[k])))  # textured on the plane across it: (y, z), (x, z) or (x, y)
        ua, ub = (1, 2) if axis == 0 else ((0, 1) if axis == 2 else (0, 2))
        tex = sample_texture(points[k:k + 1, ua] / look.texel_mm, points[k:k + 1, ub] / look.texel_mm)[0]
        # rtol: the oracle divides by texel_mm where the code multiplies by its inverse, an ulp apart in a
        # coordinate of up to 1e4 texels (1e-12 texel), times the texture's slope (under 1 a texel)
        np.testing.assert_allclose(got[k], np.array(look.rgb) * (1 + look.texture_amplitude * tex), rtol=1e-12)
    assert {Material(int(m)) for m in scene.materials[faces]} >= {Material.PRINT, Material.PLYWOOD}


def test_a_sticker_cell_is_black_or_white_as_its_dictionary_bit(scene_and_stickers):
    """The centre of each cell of every marker, on the backplate's front face, has the cell's bit's colour."""
    scene, stickers, bundle = scene_and_stickers
    for st, m in zip(stickers, bundle.markers, strict=True):
        cells = marker_cells(bundle.dictionary, m.id)
        k = len(cells)
        rows, cols = np.mgrid[0:k, 0:k]
        s, t = (cols.ravel() + 0.5) / k * st.size_mm, (rows.ravel() + 0.5) / k * st.size_mm
        points = st.origin_mm + s[:, None] * st.ex + t[:, None] * st.ey
        front = np.flatnonzero((scene.mesh.face_normals[:, 2] > 0.999)
                               & (np.abs(scene.mesh.triangles_center[:, 2] - scene.front_z_mm) < 1e-6))
        got = albedo(scene, stickers, points, np.full(len(points), front[0]))
        expect = np.where(cells.ravel(), STICKER_WHITE, STICKER_BLACK)
        np.testing.assert_array_equal(got, np.repeat(expect[:, None], 3, axis=1))
        # the same points on the wall (it faces +z too, but is no fixture face) keep the wall's own albedo
        wall = np.full(len(points), scene.n_fixture_faces)
        assert Material(int(scene.materials[wall[0]])) is Material.WALL
        np.testing.assert_array_equal(albedo(scene, stickers, points, wall), albedo(scene, [], points, wall))
        assert not np.isin(albedo(scene, stickers, points, wall)[:, 0], (STICKER_WHITE, STICKER_BLACK)).any()
