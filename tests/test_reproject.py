"""depthfix.sources.align.reproject: planes against closed form, lens models against OpenCV, rs.align against
librealsense, and the compiled passes against the vectorised ones they replaced (tests/reproject_oracle.py)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from ros_recordings import plane_depth, tilt
from scipy.ndimage import binary_dilation
from scipy.spatial.transform import Rotation

from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError
from depthfix.pose import Pose
from depthfix.sources.align.medians import median32, span_median
from depthfix.sources.align.reproject import DepthReprojector, ReprojectParams, reproject_depth

UNIT_MM = 0.01  # depth_scale 1e-5 m: 10 um units, so the rounding of the input and output is visible, not dominant
LENS_PX = 1e-6  # lens round trips, px

MODELS = {
    "none": ("none", (0.0,) * 5),
    "brown_conrady": ("brown_conrady", (0.05, -0.02, 0.001, -0.0005, 0.003)),
    "inverse_brown_conrady": ("inverse_brown_conrady", (-0.04, 0.03, 0.0005, 0.0002, -0.01)),
    "rational_polynomial": ("rational_polynomial", (0.4, 0.07, 0.001, -0.0008, 0.004, 0.77, 0.15, 0.02)),
    "kannala_brandt4": ("kannala_brandt4", (0.02, -0.01, 0.003, -0.001)),
}


def _k(w, h, f, model="none", scale=1e-5, **kw):
    name, coeffs = MODELS[model]
    return Intrinsics(w, h, f, f * 1.002, (w - 1) / 2 + 0.3, (h - 1) / 2 - 0.2, depth_scale=scale, model=name,
                      coeffs=coeffs, **kw)


def _grid(k):
    u, v = np.meshgrid(np.arange(k.width, dtype=float), np.arange(k.height, dtype=float))
    return np.column_stack((u.ravel(), v.ravel()))


def _plane_z(k, normal, d_mm):
    """z of the plane normal . p = d at every pixel centre, through the lens model."""
    xy = k.normalized(_grid(k))
    return (d_mm / (normal[0] * xy[:, 0] + normal[1] * xy[:, 1] + normal[2])).reshape(k.height, k.width)


@pytest.mark.parametrize("model", list(MODELS))
def test_lens_models_against_opencv(model):
    k = _k(320, 240, 300.0, model)
    uv = _grid(k)[::37]
    xy = k.normalized(uv)
    np.testing.assert_allclose(k.project_normalized(xy), uv, atol=LENS_PX)
    pts = np.column_stack((xy, np.ones(len(xy)))).reshape(-1, 1, 3)
    rvec = tvec = np.zeros(3)
    if model in ("brown_conrady", "rational_polynomial"):
        ref, _ = cv2.projectPoints(pts, rvec, tvec, k.matrix, np.asarray(k.coeffs))
        np.testing.assert_allclose(ref.reshape(-1, 2), uv, atol=LENS_PX)
    elif model == "kannala_brandt4":
        ref, _ = cv2.fisheye.projectPoints(pts, rvec, tvec, k.matrix, np.asarray(k.coeffs))
        np.testing.assert_allclose(ref.reshape(-1, 2), uv, atol=LENS_PX)
    # inverse_brown_conrady is checked against pyrealsense2 itself in tests/test_lens.py


def test_identity_is_a_copy(rng):
    k = _k(64, 48, 60.0, scale=0.001)
    depth = rng.integers(0, 3000, (48, 64)).astype(np.uint16)
    depth[depth < 300] = 0
    np.testing.assert_array_equal(reproject_depth(depth, k, k, Pose.identity()), depth)


@pytest.mark.parametrize(("depth_model", "color_model"), [("none", "none"), ("brown_conrady", "inverse_brown_conrady"),
                                                          ("rational_polynomial", "kannala_brandt4")])
@pytest.mark.parametrize("angles", [(0, 0), (15, -30)])
def test_plane_is_exact_wherever_valid(depth_model, color_model, angles):
    kd = _k(160, 120, 150.0, depth_model)
    kc = _k(200, 150, 190.0, color_model)
    R = Rotation.from_euler("xyz", [1.0, -2.0, 0.5], degrees=True).as_matrix()
    pose = Pose(R, np.array([-15.0, 0.3, 1.2]))
    n_d = tilt(*angles)
    z_d = _plane_z(kd, n_d, 400.0)
    raw = np.rint(z_d / UNIT_MM)
    raw = np.where(raw <= 65535, raw, 0).astype(np.uint16)
    n_c = R @ n_d
    truth = _plane_z(kc, n_c, 400.0 + n_c @ pose.t_camera_from_fixture_mm)
    out = reproject_depth(raw, kd, kc, pose)
    valid = out > 0
    assert valid.mean() > 0.6
    err = out[valid] * UNIT_MM - truth[valid]
    # Input and output are each rounded to half a unit; the tangents come from rounded neighbours.
    assert np.abs(err).max() <= 2 * UNIT_MM
    assert np.sqrt(np.mean(err ** 2)) <= 0.5 * UNIT_MM
    if angles != (0, 0):  # the rs.align rule writes the sample's own z wherever its rectangle reaches
        rs = reproject_depth(raw, kd, kc, pose, method="rs_align")
        ok = rs > 0
        assert np.abs(rs[ok] * UNIT_MM - truth[ok]).max() > 50 * UNIT_MM


def test_noise_is_kept_and_rs_align_biases_it(rng):
    """A noisy plane: each target pixel carries one sample, corrected to its ray; the rs.align rule copies each
    sample's own depth half a pixel off on average (its corners are truncated), and the nearest of overlapping
    footprints wins where the depth image is the coarser."""
    sigma_mm = 1.0
    pose = Pose(np.eye(3), np.array([15.0, 0.0, 0.0]))
    for kd, kc in ((_k(320, 240, 300.0, scale=0.0001),) * 2, (_k(160, 120, 150.0, scale=0.0001),
                                                              _k(320, 240, 300.0, scale=0.0001))):
        for n in (tilt(0, 0), tilt(10, 30)):
            noisy = plane_depth(kd, n, 600.0) + rng.normal(0.0, sigma_mm, (kd.height, kd.width))
            raw = np.rint(noisy / 0.1).astype(np.uint16)
            truth = plane_depth(kc, n, 600.0 + n @ pose.t_camera_from_fixture_mm)
            out = reproject_depth(raw, kd, kc, pose)
            e = out[out > 0] * 0.1 - truth[out > 0]
            assert abs(e.mean()) < 0.02
            np.testing.assert_allclose(e.std(), sigma_mm, rtol=0.03)  # within 3 %: the end-to-end figure needs it
            if kd.width < kc.width or n[2] < 1:  # overlapping footprints, or a slope: biased toward the camera
                rs = reproject_depth(raw, kd, kc, pose, method="rs_align")
                assert (rs[rs > 0] * 0.1 - truth[rs > 0]).mean() < -0.5


def test_occlusion_keeps_the_front_surface():
    k = _k(120, 90, 100.0, scale=0.001)
    depth = np.full((90, 120), 900, np.uint16)
    depth[30:60, 40:70] = 500  # a box 400 mm in front of a wall
    pose = Pose(np.eye(3), np.array([-40.0, 0.0, 0.0]))  # colour camera 40 mm to the depth camera's right
    out = reproject_depth(depth, k, k, pose)
    # The box moves left by f * b / z = 8 px, the wall by 4.4 px: the wall's pixels behind the box never win.
    np.testing.assert_array_equal(out[35:55, 34:60], 500)
    shadow = out[35:55, 62:65]  # seen by colour, hidden from depth behind the box: no data, not box or wall
    assert (shadow == 0).all()
    assert (out[35:55, 70:110] == 900).all()


def _naive_rs_align(depth, kd, kc, pose):
    """librealsense's x86 (SSE) align_z_to_other, written out per pixel in float32 as src/proc/sse/sse-align.cpp
    computes it: the top-left corner alone when the depth image has at least the target's pixels per degree, else
    the rectangle to the bottom-right corner; corners truncated after adding 0.5; clipped to the image."""
    f32 = np.float32

    def ppd(k):
        fov = [(np.arctan2(f32(pp) + f32(0.5), f32(f)) + np.arctan2(f32(n) - (f32(pp) + f32(0.5)), f32(f)))
               * f32(57.2957795) for n, f, pp in ((k.width, k.fx, k.ppx), (k.height, k.fy, k.ppy))]
        return f32(k.width) / fov[0], f32(k.height) / fov[1]

    rect = any(a < b for a, b in zip(ppd(kd), ppd(kc), strict=True))
    R, t = pose.R_camera_from_fixture.astype(f32), (pose.t_camera_from_fixture_mm / 1000.0).astype(f32)
    out = np.zeros((kc.height, kc.width), np.int64)
    for v in range(kd.height):
        for u in range(kd.width):
            if not depth[v, u]:
                continue
            d = f32(depth[v, u]) * f32(kd.depth_scale)
            corners = []
            for off in (-0.5, 0.5) if rect else (-0.5,):
                x, y = (f32(u) + f32(off) - f32(kd.ppx)) / f32(kd.fx), (f32(v) + f32(off) - f32(kd.ppy)) / f32(kd.fy)
                p = (d * x, d * y, d)
                q = [R[i, 0] * p[0] + (R[i, 1] * p[1] + (R[i, 2] * p[2] + t[i])) for i in range(3)]
                corners.append((int((q[0] / q[2]) * f32(kc.fx) + f32(kc.ppx) + f32(0.5)),
                                int((q[1] / q[2]) * f32(kc.fy) + f32(kc.ppy) + f32(0.5))))
            (x0, y0), (x1, y1) = corners[0], corners[-1]
            for yy in range(max(y0, 0), min(y1, kc.height - 1) + 1):
                for xx in range(max(x0, 0), min(x1, kc.width - 1) + 1):
                    out[yy, xx] = min(out[yy, xx], depth[v, u]) if out[yy, xx] else depth[v, u]
    return out


@pytest.mark.parametrize("color_f", [36.0, 24.0])  # depth coarser (rectangles), depth finer (corners alone)
def test_rs_align_rule_matches_its_naive_loop(rng, color_f):
    kd = _k(32, 24, 30.0, scale=0.001)
    kc = _k(40, 30, color_f, scale=0.001)
    pose = Pose(Rotation.from_euler("xyz", [0.5, 1.0, -0.3], degrees=True).as_matrix(), np.array([15.0, 0.4, 1.5]))
    depth = np.rint(plane_depth(kd, tilt(20, 30), 600.0) + rng.normal(0, 3.0, (24, 32))).astype(np.uint16)
    depth[5:9, 5:9] = 0
    r = DepthReprojector(kd, kc, pose, ReprojectParams("rs_align"))
    naive = _naive_rs_align(depth, kd, kc, pose).astype(np.uint16)
    np.testing.assert_array_equal(r(depth), r.target_z(naive))


def test_target_z_converts_depth_camera_z_exactly_on_the_colour_ray():
    k = Intrinsics(8, 6, 10.0, 11.0, 3.5, 2.5, 0.0001)
    R = Rotation.from_euler("xyz", [1.0, -2.0, 0.5], degrees=True).as_matrix()
    t = np.array([15.0, -0.3, 2.0])
    z_c = 600.0  # mm: a fronto-parallel plane in the colour camera
    v, u = np.mgrid[0:6, 0:8]
    p_c = np.stack(((u - k.ppx) / k.fx * z_c, (v - k.ppy) / k.fy * z_c, np.full(u.shape, z_c)), -1)
    z_d = ((p_c - t) @ R)[..., 2]  # p_d = R^T (p_c - t)
    r = DepthReprojector(k, k, Pose(R, t), ReprojectParams("rs_align"))
    np.testing.assert_allclose(r.target_z(np.rint(z_d / 0.1).astype(np.uint16)), z_c / 0.1, atol=1.0)
    fine = DepthReprojector(k, k, Pose(R, t), ReprojectParams("rs_align"), output_depth_scale=0.00001)
    np.testing.assert_allclose(fine.target_z(np.rint(z_d / 0.1).astype(np.uint16)), z_c / 0.01, atol=5.5)


def test_medians_are_numpys_bit_for_bit(rng):
    for n in (1, 2, 101, 1000, 4096):
        x = np.abs(rng.normal(1.0, 0.01, n)).astype(np.float32)
        x[rng.random(n) < 0.1] = 0.0
        assert median32(x) == np.median(x)
        minus = np.abs(rng.normal(0.5, 0.01, (n, 3))).astype(np.float32)
        plus = np.abs(rng.normal(0.5, 0.01, (n, 3))).astype(np.float32)
        minus[rng.random((n, 3)) < 0.2] = 0.0
        both = (plus > 0) & (minus > 0)
        assert span_median(minus, plus) == np.median((plus + minus)[both])


def test_bad_arguments():
    k = _k(8, 6, 10.0, scale=0.001)
    with pytest.raises(DepthfixError, match="unknown alignment method"):
        ReprojectParams("bilinear")
    with pytest.raises(DepthfixError, match="uint16 8x6"):
        DepthReprojector(k, k, Pose.identity())(np.zeros((5, 8), np.uint16))
    with pytest.raises(DepthfixError, match="unknown lens distortion model 'ftheta'"):
        reproject_depth(np.zeros((6, 8), np.uint16), Intrinsics(8, 6, 10.0, 10.0, 3.5, 2.5, model="ftheta",
                                                                coeffs=(0.1,)), k, Pose.identity())


# -- librealsense's rs.align as the oracle ----------------------------------------------------------

def rs_align_oracle(depth, kd, kc, pose):
    """rs.align(rs.stream.color) on a software_device with the given streams and extrinsics."""
    rs = pytest.importorskip("pyrealsense2")
    dev = rs.software_device()
    sensors = (dev.add_sensor("Depth"), dev.add_sensor("Color"))

    def stream(k, kind, fmt, bpp, uid):
        i = rs.intrinsics()
        i.width, i.height, i.fx, i.fy, i.ppx, i.ppy = k.width, k.height, k.fx, k.fy, k.ppx, k.ppy
        i.model, i.coeffs = getattr(rs.distortion, k.model), list(k.coeffs)
        s = rs.video_stream()
        s.type, s.width, s.height, s.fps, s.bpp, s.fmt, s.intrinsics, s.index, s.uid = (
            kind, k.width, k.height, 30, bpp, fmt, i, 0, uid)
        return s

    dp = sensors[0].add_video_stream(stream(kd, rs.stream.depth, rs.format.z16, 2, 1))
    cp = sensors[1].add_video_stream(stream(kc, rs.stream.color, rs.format.rgb8, 3, 2))
    sensors[0].add_read_only_option(rs.option.depth_units, kd.depth_scale)
    ex = rs.extrinsics()
    ex.rotation = list(pose.R_camera_from_fixture.T.ravel())  # column-major
    ex.translation = list(pose.t_camera_from_fixture_mm / 1000.0)
    dp.register_extrinsics_to(cp, ex)
    sync = rs.syncer()
    for s, p in zip(sensors, (dp, cp), strict=True):
        s.open(p)
        s.start(sync)
    align = rs.align(rs.stream.color)
    out = None
    try:
        for i in range(5):
            for s, p, img, bpp in ((sensors[0], dp, depth, 2),
                                   (sensors[1], cp, np.zeros((kc.height, kc.width, 3), np.uint8), 3)):
                f = rs.software_video_frame()
                f.stride, f.bpp, f.timestamp, f.frame_number = img.shape[1] * bpp, bpp, i * 33.3, i
                f.pixels, f.domain, f.profile = np.ascontiguousarray(img), rs.timestamp_domain.hardware_clock, \
                    p.as_video_stream_profile()
                s.on_video_frame(f)
            fs = sync.wait_for_frames()
            if fs.get_depth_frame() and fs.get_color_frame():
                out = np.asanyarray(align.process(fs).get_depth_frame().get_data()).copy()
                break
    finally:
        for s in sensors:
            s.stop()
            s.close()
    assert out is not None
    return out


@pytest.mark.parametrize("color_f", [70.0, 45.0])  # depth coarser than colour (rectangles), finer (corners alone)
@pytest.mark.parametrize("angles", [(0, 0), (20, 30)])
def test_agrees_with_librealsense_rs_align(rng, angles, color_f):
    kd = Intrinsics(64, 48, 58.0, 58.5, 31.2, 23.9, depth_scale=0.001)
    kc = Intrinsics(80, 60, color_f, color_f, 39.6, 29.4, depth_scale=0.001)
    pose = Pose(Rotation.from_euler("xyz", [0.05, -0.3, 0.1], degrees=True).as_matrix(), np.array([15.0, 0.2, 0.4]))
    depth = np.rint(plane_depth(kd, tilt(*angles), 600.0)).astype(np.uint16)
    ref = rs_align_oracle(depth, kd, kc, pose)
    r = DepthReprojector(kd, kc, pose, ReprojectParams("rs_align"))
    # The same footprints and values as librealsense's x86 build, bit for bit (both then in colour-camera z),
    # on the plane, the slope, and noisy depth with holes.
    np.testing.assert_array_equal(r(depth), r.target_z(ref))
    noisy = np.rint(plane_depth(kd, tilt(*angles), 600.0) + rng.normal(0.0, 2.0, depth.shape)).astype(np.uint16)
    noisy[rng.random(depth.shape) < 0.05] = 0
    np.testing.assert_array_equal(r(noisy), r.target_z(rs_align_oracle(noisy, kd, kc, pose)))
    if color_f < 58:
        return
    # The nearest rule against rs.align, within one pixel, with the cameras parallel (at the edge of the depth
    # camera's view a rotated rs.align footprint holds only nearer samples, off by more than the roundings).
    pose = Pose(np.eye(3), np.array([15.0, 0.2, 0.4]))
    r = DepthReprojector(kd, kc, pose, ReprojectParams("rs_align"))
    ref = r.target_z(rs_align_oracle(depth, kd, kc, pose))  # colour-camera z, as ours
    ours = reproject_depth(depth, kd, kc, pose)
    a, b = ours > 0, ref > 0
    one_px = np.ones((3, 3), bool)
    assert not (a & ~binary_dilation(b, one_px)).any() and not (b & ~binary_dilation(a, one_px)).any()
    both = a & b
    # Within one pixel: our value lies within the reference's values over its 3 x 3 neighbourhood, give or take
    # the two roundings (the sample's to 1 mm, and ours of the plane's z at the pixel centre).
    pad = np.pad(np.where(b, ref, np.nan).astype(float), 1, constant_values=np.nan)
    stack = np.stack([pad[dy:dy + 60, dx:dx + 80] for dy in range(3) for dx in range(3)])
    with np.errstate(all="ignore"):
        lo, hi = np.nanmin(np.where(np.isnan(stack), np.inf, stack), axis=0), np.nanmax(
            np.where(np.isnan(stack), -np.inf, stack), axis=0)
    assert np.all((ours[both] >= lo[both] - 2) & (ours[both] <= hi[both] + 2))
    n_d = tilt(*angles)
    n_c = pose.R_camera_from_fixture @ n_d
    truth = _plane_z(kc, n_c, 600.0 + n_c @ pose.t_camera_from_fixture_mm)
    assert np.abs(ours[a] - truth[a]).max() <= 1.5  # mm: exact but for the roundings
    if angles != (0, 0):  # rs.align copies each sample's z over its rectangle: tens of mm off on this slope
        assert np.abs(ref[b] - truth[b]).max() > 10


def test_librealsense_projects_these_colour_lenses_as_pinholes():
    """Why the RealSense readers align distorted colour streams themselves: pyrealsense2's rs.align gives, for an
    inverse_brown_conrady or brown_conrady colour lens, our rule on the pinhole camera, not on the real one (a
    modified_brown_conrady lens it does apply)."""
    kd = Intrinsics(64, 48, 58.0, 58.5, 31.2, 23.9, depth_scale=0.001)
    coeffs = (0.12, -0.05, 0.002, -0.001, 0.01)
    pose = Pose(np.eye(3), np.array([15.0, 0.2, 0.0]))
    depth = np.rint(plane_depth(kd, tilt(20, 30), 600.0)).astype(np.uint16)
    pinhole = Intrinsics(80, 60, 70.0, 70.0, 39.6, 29.4, depth_scale=0.001)
    for model in ("inverse_brown_conrady", "brown_conrady", "modified_brown_conrady"):
        kc = Intrinsics(80, 60, 70.0, 70.0, 39.6, 29.4, depth_scale=0.001, model=model, coeffs=coeffs)
        ref = rs_align_oracle(depth, kd, kc, pose)
        as_pinhole = DepthReprojector(kd, pinhole, pose, ReprojectParams("rs_align"))
        with_lens = DepthReprojector(kd, kc, pose, ReprojectParams("rs_align"))
        same_as_pinhole = np.array_equal(as_pinhole(depth), as_pinhole.target_z(ref))
        same_with_lens = np.array_equal(with_lens(depth), with_lens.target_z(ref))
        assert (same_as_pinhole, same_with_lens) == ((False, True) if model == "modified_brown_conrady" else
                                                     (True, False)), model


# -- the compiled passes against the vectorised implementation they replaced --------------------------------------

def _scene(kd, rng, sigma_units):
    """A tilted plane with noise, a box in front of it, holes, and lone valid pixels in a hole."""
    z = plane_depth(kd, tilt(12, -25), 600.0 / (kd.depth_scale * 1000.0))
    z = z + rng.normal(0.0, sigma_units, z.shape)
    h, w = z.shape
    z[h // 3:h // 2, w // 3:w // 2] *= 0.7
    z[rng.random(z.shape) < 0.02] = 0
    z[h // 2 + 5:h // 2 + 15, 10:30] = 0
    z[h // 2 + 8, 14:30:4] = 600.0 / (kd.depth_scale * 1000.0)  # lone samples: no neighbour on any side
    return np.where(z <= 65535, np.rint(z), 0).astype(np.uint16)


ORACLE_CASES = {
    "same size, finer output": (_k(160, 120, 150.0, scale=0.001), _k(160, 120, 146.0, scale=0.001), 0.0001, 1.0),
    "depth coarser": (_k(96, 72, 90.0, scale=0.001), _k(200, 150, 190.0, scale=0.001), None, 1.0),
    "depth finer": (_k(200, 150, 190.0, scale=0.0001), _k(96, 72, 90.0, scale=0.0001), None, 10.0),
    "lenses": (_k(160, 120, 150.0, "brown_conrady"), _k(200, 150, 190.0, "kannala_brandt4"), None, 100.0),
    "librealsense lenses": (_k(160, 120, 150.0, "inverse_brown_conrady"), _k(160, 120, 150.0, "rational_polynomial"),
                            None, 100.0),
}


@pytest.mark.parametrize("case", list(ORACLE_CASES))
def test_compiled_passes_equal_the_vectorised_oracle(rng, case):
    from reproject_oracle import OracleReprojector

    kd, kc, out_scale, sigma_units = ORACLE_CASES[case]
    pose = Pose(Rotation.from_euler("xyz", [0.5, -1.0, 0.3], degrees=True).as_matrix(), np.array([-15.0, 0.4, 1.2]))
    depth = _scene(kd, rng, sigma_units)
    fast = DepthReprojector(kd, kc, pose, output_depth_scale=out_scale)(depth)
    slow = OracleReprojector(kd, kc, pose, output_depth_scale=out_scale)(depth)
    assert (slow > 0).mean() > 0.3  # a real test: most of the target is filled
    np.testing.assert_array_equal(fast, slow)


def test_compiled_passes_equal_the_oracle_on_simulated_stereo_depth(vertical_cylinders_bundle):
    """A simulated D415 frame of vertical cylinders (stereo noise, dropouts, depth edges), seen by a colour
    camera 15 mm beside it with another focal length."""
    from reproject_oracle import OracleReprojector

    from depthfix.simulator import render_capture

    cap = render_capture(vertical_cylinders_bundle, camera="D415", distance_mm=610, noise="stereo", seed=2,
                         depth_scale=0.001)
    kd = cap.intrinsics
    raw = np.where(np.isfinite(cap.depth_mm), np.rint(cap.depth_mm), 0).astype(np.uint16)
    kc = Intrinsics(kd.width, kd.height, kd.fx * 0.97, kd.fy * 0.97, kd.ppx + 3.2, kd.ppy - 1.7, depth_scale=0.001)
    pose = Pose(Rotation.from_euler("xyz", [0.05, -0.1, 0.02], degrees=True).as_matrix(), np.array([15.0, 0.1, 0.2]))
    fast = DepthReprojector(kd, kc, pose, output_depth_scale=0.0001)(raw)
    slow = OracleReprojector(kd, kc, pose, output_depth_scale=0.0001)(raw)
    assert (slow > 0).mean() > 0.5
    np.testing.assert_array_equal(fast, slow)


def test_identity_with_finer_units_is_the_depth_rescaled(rng):
    k = _k(64, 48, 60.0, scale=0.001)
    depth = rng.integers(300, 3000, (48, 64)).astype(np.uint16)
    depth[rng.random((48, 64)) < 0.1] = 0
    r = DepthReprojector(k, k, Pose.identity(), output_depth_scale=0.0001)
    assert r.is_identity and r.to_json()["method"] == "none"
    np.testing.assert_array_equal(r(depth), depth.astype(np.int64) * 10)
