import dataclasses
from typing import ClassVar

import numpy as np
import pytest
from registry_examples import noise_spec

from depthfix.bundle import load_bundle
from depthfix.errors import ParameterError
from depthfix.raycast import render_depth
from depthfix.simulator import render_capture
from depthfix.simulator.cameras import PRESETS
from depthfix.simulator.noise import (
    NOISE_MODELS,
    GaussianNoise,
    NoiseModel,
    NoNoise,
    SgbmNoise,
    StereoNoise,
    TofNoise,
    parse_noise,
)
from depthfix.simulator.scene import build_scene, visible_from

GAUSSIAN_STD_RTOL = 0.03  # the bound on the residual's standard deviation
STEREO_STD_RTOL = 0.03  # normalised stereo residual versus the z^2 law, quantisation included
Z2_LAW_RTOL = 0.10  # sigma(z) ratio between two distances versus (z1 / z2)^2
KEPT_SIGMAS = 5.0  # kept fraction against the model's expectation: binomial standard deviations
KEPT_ABS = 0.003  # plus the disparity-range and quantisation effects the expectation leaves out


def test_parse_noise_forms():
    assert parse_noise("none") == NoNoise()
    assert parse_noise("Gaussian:0.5") == GaussianNoise(sigma_mm=0.5)
    assert parse_noise("gaussian:sigma_mm=0.5") == GaussianNoise(sigma_mm=0.5)
    assert parse_noise("stereo") == StereoNoise()
    assert parse_noise("stereo:grazing_start_deg=60,occlusion=false") == StereoNoise(grazing_start_deg=60.0,
                                                                                     occlusion=False)
    assert parse_noise("sgbm:block_size_px=7") == SgbmNoise(block_size_px=7)
    assert parse_noise("tof:flying_pixels=no") == TofNoise(flying_pixels=False)
    model = StereoNoise(grazing_start_deg=60.0)
    assert parse_noise(model) is model


def test_every_registered_model_records_its_name_and_parameters():
    for name, cls in NOISE_MODELS.items():  # required parameters from each definition (fields without a default)
        model = parse_noise(noise_spec(name, cls))
        assert isinstance(model, cls)
        record = model.to_json()
        assert record["name"] == name
        assert set(record) == {"name"} | {f.name for f in dataclasses.fields(cls)}


def test_a_new_model_is_one_definition():
    @dataclasses.dataclass(frozen=True)
    class Offset(NoiseModel):
        offset_mm: float = 1.0
        name: ClassVar[str] = "offset-test"
        summary: ClassVar[str] = "constant offset (test)"

        def apply(self, rendering, rng):
            return rendering.cast.depth_mm + self.offset_mm

    try:
        assert parse_noise("offset-test:offset_mm=2.5") == Offset(offset_mm=2.5)
        assert parse_noise("offset-test").to_json() == {"name": "offset-test", "offset_mm": 1.0}
    finally:
        del NOISE_MODELS["offset-test"]


@pytest.mark.parametrize(("spec", "needle"), [
    ("gaussian", "needs sigma_mm"), ("gaussian:abc", "needs a float for sigma_mm"),
    ("gaussian:-1", "sigma_mm = -1 must be between 0 and 1000"), ("gaussian:nan", "sigma_mm = nan must be a finite"),
    ("gaussian:inf", "sigma_mm = inf"), ("gaussian:1e308", "sigma_mm = 1e+308"),
    ("stereo:3", "write grazing_start_deg=3"), ("none:3", "takes no positional parameter"),
    ("stereo:grazing_end_deg=120", "grazing_end_deg = 120"), ("sgbm:block_size_px=2.5", "needs a int"),
    ("stereo:colour=1", "has no parameter 'colour'"), ("perlin", "is not a known noise model"),
])
def test_bad_noise_is_a_parameter_error_naming_the_field(spec, needle):
    with pytest.raises(ParameterError) as err:
        parse_noise(spec)
    assert err.value.param == "noise"
    assert needle in str(err.value)
    assert "gaussian:SIGMA_MM" in str(err.value)


def test_gaussian_residual_along_the_ray(vertical_cylinders_bundle):
    sigma_mm = 1.0
    exact = render_capture(vertical_cylinders_bundle, noise="none", seed=4)
    noisy = render_capture(vertical_cylinders_bundle, noise=f"gaussian:{sigma_mm}", seed=4)
    intr = exact.intrinsics
    v, u = np.mgrid[0:intr.height, 0:intr.width]
    ray_len = np.sqrt(((u - intr.ppx) / intr.fx) ** 2 + ((v - intr.ppy) / intr.fy) ** 2 + 1.0)
    valid = np.isfinite(exact.depth_mm)
    np.testing.assert_array_equal(np.isfinite(noisy.depth_mm), valid)
    along_mm = ((noisy.depth_mm - exact.depth_mm) * ray_len)[valid]
    print(f"\ngaussian:{sigma_mm}: residual along the ray mean {along_mm.mean():+.4f} mm, "
          f"std {along_mm.std():.4f} mm over {along_mm.size} pixels")
    np.testing.assert_allclose(along_mm.std(), sigma_mm, rtol=GAUSSIAN_STD_RTOL)
    np.testing.assert_allclose(along_mm.mean(), 0.0, atol=0.01)


def _fixture_pixels(scene, cap):
    _, face = render_depth(scene.mesh, cap.intrinsics, cap.truth.pose)
    return face, (face >= 0) & (face < scene.n_fixture_faces)


def _expected_kept(scene, cam, model, cap, face, on_fixture):
    """The stereo model's keep probability, from the grazing ramp and the shadow tests, per fixture pixel."""
    pose = cap.truth.pose
    pts = pose.to_fixture(cap.intrinsics.deproject(cap.depth_mm)[on_fixture])
    left = pose.to_fixture(cam.left_mm[None, :])[0]
    view = left - pts
    normals = scene.mesh.face_normals[face[on_fixture]]
    cos = np.abs(np.einsum("ij,ij->i", normals, view)) / np.linalg.norm(view, axis=1)
    angle = np.degrees(np.arccos(np.clip(cos, 0, 1)))
    p_keep = 1 - np.clip((angle - model.grazing_start_deg) / (model.grazing_end_deg - model.grazing_start_deg), 0, 1)
    for target in (cam.left_mm, cam.right_mm, cam.projector):
        p_keep = p_keep * visible_from(scene, pts, pose.to_fixture(target[None, :])[0])
    return p_keep


@pytest.mark.slow
def test_stereo_noise_follows_the_z_squared_law_and_drops_what_the_model_says(vertical_cylinders_bundle):
    bundle = load_bundle(vertical_cylinders_bundle)
    scene = build_scene(bundle)
    cam = PRESETS["D415"]
    rig = cam.stereo
    expected_norm_std = np.sqrt(1.0 + rig.disparity_step_px**2 / (12.0 * rig.subpixel_sigma_px**2))
    sigmas = {}
    print()
    for distance_mm in (500.0, 610.0, 800.0):
        exact = render_capture(bundle, camera=cam, noise="none", distance_mm=distance_mm, seed=7)
        stereo = render_capture(bundle, camera=cam, noise="stereo", distance_mm=distance_mm, seed=7)
        face, fixture = _fixture_pixels(scene, exact)
        on_fixture = fixture & np.isfinite(stereo.depth_mm)
        z = exact.depth_mm[on_fixture]
        norm = (stereo.depth_mm[on_fixture] - z) / cam.depth_sigma_mm(z)
        front = on_fixture & (np.abs(exact.depth_mm - distance_mm) < 0.5)  # the backplate's front face
        sigmas[distance_mm] = float(np.std(stereo.depth_mm[front] - exact.depth_mm[front]))
        p_keep = _expected_kept(scene, cam, StereoNoise(), exact, face, fixture)
        kept = on_fixture.sum() / fixture.sum()
        expected = p_keep.mean()
        margin = KEPT_SIGMAS * np.sqrt(np.sum(p_keep * (1 - p_keep))) / len(p_keep) + KEPT_ABS
        print(f"stereo D415 at {distance_mm:.0f} mm: sigma_z on the front face {sigmas[distance_mm]:.3f} mm "
              f"(formula {cam.depth_sigma_mm(distance_mm):.3f} mm), normalised std {norm.std():.4f}, "
              f"fixture pixels kept {kept:.4f} (model {expected:.4f} +- {margin:.4f})")
        np.testing.assert_allclose(norm.std(), expected_norm_std, rtol=STEREO_STD_RTOL)
        np.testing.assert_allclose(kept, expected, atol=margin)
    np.testing.assert_allclose(sigmas[800.0] / sigmas[500.0], (800.0 / 500.0) ** 2, rtol=Z2_LAW_RTOL)


def _independent_visibility(mesh, points, target):
    """Shadow segments tested against every triangle (Moller-Trumbore, float64, not Embree): True where free."""
    tri = np.asarray(mesh.vertices)[np.asarray(mesh.faces)]
    v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    d = target - points
    free = np.ones(len(points), dtype=bool)
    for start in range(0, len(points), 100):
        o, dd = points[start:start + 100, None, :], d[start:start + 100, None, :]
        p = np.cross(dd, e2[None])
        det = np.einsum("ijk,jk->ij", p, e1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            s = o - v0[None]
            u = np.einsum("ijk,ijk->ij", s, p) * inv
            q = np.cross(s, e1[None])
            v = np.einsum("ijk,ijk->ij", dd, q) * inv
            t = np.einsum("jk,ijk->ij", e2, q) * inv
        hit = (np.abs(det) > 1e-12) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-5) & (t < 1 - 1e-5)
        free[start:start + 100] = ~hit.any(axis=1)
    return free


@pytest.mark.slow
def test_stereo_drops_exactly_the_pixels_the_other_imager_cannot_see(vertical_cylinders_bundle, rng):
    bundle = load_bundle(vertical_cylinders_bundle)
    exact = render_capture(bundle, noise="none", seed=2)
    stereo = render_capture(bundle, noise="stereo:grazing_start_deg=90,grazing_end_deg=90", seed=2)
    scene = build_scene(bundle)
    pose = exact.truth.pose
    pts_cam = exact.intrinsics.deproject(exact.depth_mm).reshape(-1, 3)
    ok = np.flatnonzero(np.isfinite(pts_cam[:, 2]))
    cam = PRESETS["D415"]
    fix = pose.to_fixture(pts_cam[ok])
    near = ok[(np.abs(fix[:, :2]).max(axis=1) < 95) & (fix[:, 2] < 30)]  # on and beside the fixture, in range
    sample = rng.choice(near, 2000, replace=False)
    pts = pose.to_fixture(pts_cam[sample])
    seen = np.ones(len(sample), dtype=bool)
    for target in (cam.left_mm, cam.right_mm, cam.projector):
        seen &= _independent_visibility(scene.fixture_mesh, pts, pose.to_fixture(target[None, :])[0])
    kept = np.isfinite(stereo.depth_mm.reshape(-1)[sample])
    print(f"\n{np.sum(~seen)} of {len(sample)} sampled pixels hidden from an imager or the projector "
          f"(independent ray cast); stereo dropped {np.sum(~kept)}")
    assert np.sum(~seen) > 30
    np.testing.assert_array_equal(kept, seen)


def test_visible_from_a_point_behind_the_fixture(vertical_cylinders_bundle):
    scene = build_scene(load_bundle(vertical_cylinders_bundle))
    behind = np.array([[60.0, 0.0, -50.0], [300.0, 0.0, -50.0]])  # behind the backplate; beside it
    vis = visible_from(scene, behind, np.array([60.0, 0.0, 600.0]))
    np.testing.assert_array_equal(vis, [False, True])


WINDOW_RTOL_SIGMAS = 5.0  # binomial standard deviations for the window model's planted-edge fractions


def _step(shape, axis, near=100.0, far=90.0):
    """A planted disparity image: ``near`` on the first half along ``axis``, ``far`` beyond."""
    d = np.full(shape, far)
    if axis == 0:
        d[: shape[0] // 2] = near
    else:
        d[:, : shape[1] // 2] = near
    return d


def _binomial_ok(count, n, p):
    return abs(count - n * p) <= WINDOW_RTOL_SIGMAS * np.sqrt(n * p * (1 - p)) + 1


def test_window_lock_across_a_horizontal_edge_survives_the_left_right_check():
    from depthfix.simulator.window import locked_disparity

    h, w, win = 40, 400, 7
    d = _step((h, w), axis=0)  # rows 0..19 near, 20.. far: a horizontal edge, disparity changes along y only
    locked, invalid = locked_disparity(d, win, 1.0, np.random.default_rng(3))
    assert not invalid.any()  # both matches share the row offset: the check cannot see a change along y
    locked = locked.reshape(h, w)
    assert set(np.unique(locked)) == {90.0, 100.0}
    # a pixel k rows below the edge (k = 0 is the first far row) locks on the near side with probability
    # (half - k) / win for k < half: the closed form of a uniform row offset in [-half, half]
    half = win // 2
    for k in range(half + 1):
        p = max(half - k, 0) / win
        assert _binomial_ok(int((locked[h // 2 + k] == 100.0).sum()), w, p), k


def test_window_lock_across_a_vertical_edge_is_caught_by_the_left_right_check():
    from depthfix.simulator.window import locked_disparity

    h, w, win = 400, 40, 7
    d = _step((h, w), axis=1)  # columns 0..19 near: a vertical edge, disparity changes along the baseline
    _, invalid = locked_disparity(d, win, 1.0, np.random.default_rng(4))
    invalid = invalid.reshape(h, w)
    half = win // 2
    # at column c, offsets ox and ox' land on different sides with probability 2 a (1 - a), a = P(near side)
    for c in range(w // 2 - half, w // 2 + half):
        a = sum(1 for o in range(-half, half + 1) if c + o < w // 2) / win
        assert _binomial_ok(int(invalid[:, c].sum()), h, 2 * a * (1 - a)), c
    assert not invalid[:, : w // 2 - half].any() and not invalid[:, w // 2 + half:].any()
    # with the check off (a camera without one), nothing is dropped and the fattened values survive
    locked0, invalid0 = locked_disparity(d, win, 0.0, np.random.default_rng(4))
    assert not invalid0.any() and (locked0.reshape(h, w)[:, w // 2] == 100.0).any()


def test_epipolar_texture_sees_a_horizontal_cylinder_along_y_only():
    from depthfix.simulator.window import epipolar_texture, texture_threshold

    h, w, r_px = 60, 80, 20.0
    y = np.arange(h) - h / 2
    ny = np.clip(y / r_px, -1, 1)  # a horizontal cylinder's normal turns in the y-z plane only
    normals = np.zeros((h, w, 3))
    normals[..., 1] = ny[:, None]
    normals[..., 2] = np.sqrt(1 - ny**2)[:, None]
    gx, gy = epipolar_texture(normals, 7)
    np.testing.assert_array_equal(gx, 0.0)
    # away from the borders the window sums 7 x 7 of |dn/dv|^2 ~ (1 / r)^2 near the axis
    assert gy[h // 2, w // 2] > texture_threshold(7) and gy[h // 2, w // 2] == pytest.approx(49 / r_px**2, rel=0.05)
    gx_t, gy_t = epipolar_texture(normals.transpose(1, 0, 2)[:, :, [1, 0, 2]], 7)  # the same cylinder, vertical
    np.testing.assert_array_equal(gy_t, 0.0)
    np.testing.assert_allclose(gx_t, gy.T, rtol=1e-12)
