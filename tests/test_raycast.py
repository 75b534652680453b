import numpy as np
import pytest
import trimesh

from depthfix.camera import Intrinsics
from depthfix.raycast import cast_rays, pixel_rays, render_depth

EXACT_MM = 1e-9


def _box() -> trimesh.Trimesh:
    box = trimesh.creation.box((20.0, 10.0, 4.0))
    box.apply_translation((0.0, 0.0, 2.0))  # z from 0 to 4
    return box


def test_cast_rays_hits_misses_and_exact_t(rng):
    box = _box()
    xy = rng.uniform(-9.0, 9.0, (500, 2)) * [1.0, 0.5]
    origins = np.column_stack((xy, np.full(len(xy), 100.0)))
    directions = np.tile([0.0, 0.0, -2.0], (len(xy), 1))  # not unit: t is in these units
    hits = cast_rays(box, origins, directions)
    assert hits.hit.all()
    np.testing.assert_allclose(hits.t, 48.0, atol=EXACT_MM)
    np.testing.assert_allclose(hits.points(origins, directions)[:, 2], 4.0, atol=EXACT_MM)
    assert np.all(box.face_normals[hits.face][:, 2] > 0.99)
    miss = cast_rays(box, np.array([[50.0, 0.0, 100.0]]), np.array([[0.0, 0.0, -1.0]]))
    assert not miss.hit[0] and miss.face[0] == -1 and np.isinf(miss.t[0])


def test_cast_rays_single_origin_matches_broadcast(rng):
    box = _box()
    d = np.column_stack((rng.uniform(-0.05, 0.05, (300, 2)), -np.ones(300)))
    origin = np.array([0.0, 0.0, 200.0])
    a = cast_rays(box, origin, d)
    b = cast_rays(box, np.tile(origin, (300, 1)), d)
    np.testing.assert_array_equal(a.face, b.face)
    np.testing.assert_allclose(a.t, b.t, atol=EXACT_MM)


def test_t_min_skips_the_starting_surface():
    box = _box()
    start = np.array([[0.0, 0.0, 4.0]])  # on the top face, shooting down through the box
    hits = cast_rays(box, start, np.array([[0.0, 0.0, -1.0]]), t_min=0.01)
    assert hits.hit[0]
    np.testing.assert_allclose(hits.t[0], 4.0, atol=EXACT_MM)  # the bottom face


def test_render_depth_of_a_tilted_plane_is_exact():
    plane = trimesh.Trimesh(vertices=[[-500, -500, 0], [500, -500, 100], [500, 500, 100], [-500, 500, 0]],
                            faces=[[0, 1, 2], [0, 2, 3]], process=False)
    intr = Intrinsics(width=64, height=48, fx=60.0, fy=60.0, ppx=31.5, ppy=23.5)
    R = np.diag([1.0, -1.0, -1.0])  # camera looking down -z of the mesh frame
    t = -R @ np.array([0.0, 0.0, 400.0])
    depth, face = render_depth(plane, intr, R, t)
    assert (face >= 0).all()
    d_cam = pixel_rays(intr)
    d_fix = d_cam @ R
    origin = np.array([0.0, 0.0, 400.0])
    # plane z = 0.1 (x + 500): origin_z + s d_z = 0.1 (origin_x + s d_x + 500)
    s = (0.1 * 500.0 - origin[2]) / (d_fix[:, 2] - 0.1 * d_fix[:, 0])
    np.testing.assert_allclose(depth.ravel(), s, atol=1e-9, rtol=0)


def test_cast_rays_rejects_bad_shapes():
    with pytest.raises(ValueError, match="shape"):
        cast_rays(_box(), np.zeros((3, 3)), np.zeros((4, 3)))
