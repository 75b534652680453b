import dataclasses

import cv2
import numpy as np
import pytest

from depthfix.bundle import load_bundle
from depthfix.raycast import render_depth
from depthfix.simulator import render_capture
from depthfix.simulator.cameras import PRESETS, CameraModel, StereoRig
from depthfix.simulator.scene import build_scene
from depthfix.simulator.sgbm import DOT_SIGMA_PX, disparity_to_output_depth, dot_pattern

EXACT_MM = 1e-9
DOT_PEAKS_RTOL = 0.03  # local maxima of the dot image against the count of dots that do not merge
BAD_PIXEL_MM = 5.0
PLATE_THICKNESS_MM = 3.0  # the pattern plate's top face stands this far in front of the backplate


def test_dot_pattern_is_fixed_and_has_the_dots_it_was_asked_for():
    w, h, k = 2560, 1440, 20000  # the D415's projector image and the model's dot count
    a = dot_pattern(w, h, k)
    assert a.shape == (h, w) and a is dot_pattern(w, h, k)  # one fixed physical pattern
    np.testing.assert_allclose(a.max(), 1.0, rtol=1e-6)
    peaks = int(((a == cv2.dilate(a, np.ones((3, 3), np.float32))) & (a > 0.3)).sum())
    # k uniform dots over w*h pixels: distinct positions w h (1 - exp(-k / (w h))), less one peak for each pair
    # of dots closer than 2 sigma, where two Gaussian blobs merge into one maximum (k^2 pi (2 sigma)^2 / (2 w h)).
    density = k / (w * h)
    expected = w * h * (1 - np.exp(-density)) - k * density * np.pi * (2 * DOT_SIGMA_PX) ** 2 / 2
    print(f"\n{peaks} dot peaks, {expected:.0f} expected")
    np.testing.assert_allclose(peaks, expected, rtol=DOT_PEAKS_RTOL)


def test_constant_disparity_gives_a_fronto_parallel_plane():
    cam = CameraModel(name="t", kind="active-stereo", width=160, height=120, fx=150.0, fy=150.0, min_depth_mm=100.0,
                      max_depth_mm=10_000.0, stereo=StereoRig(baseline_mm=50.0, ir_focal_px=150.0,
                                                              subpixel_sigma_px=0.1))
    disparity = np.full((120, 160), 12.5)
    disparity[:, :20] = np.nan  # SGBM's invalid left band
    depth = disparity_to_output_depth(disparity, cam, cam.intrinsics())
    z = 150.0 * 50.0 / 12.5
    np.testing.assert_allclose(depth[:, 20:], z, atol=EXACT_MM)
    assert np.isnan(depth[:, :20]).all()


def _pattern_errors(bundle_dir, camera):
    bundle = load_bundle(bundle_dir)
    exact = render_capture(bundle, camera=camera, noise="none", seed=5)
    sgbm = render_capture(bundle, camera=camera, noise="sgbm", seed=5)
    scene = build_scene(bundle)
    _, face = render_depth(scene.mesh, exact.intrinsics, exact.truth.pose)
    labels = np.where(face >= 0, scene.labels[np.maximum(face, 0)], -99)
    pattern = np.isin(labels, bundle.feature_face_labels)
    err = (sgbm.depth_mm - exact.depth_mm)[pattern]
    matched = np.isfinite(err)
    e = err[matched]
    return {"rmse_mm": float(np.sqrt(np.mean(e**2))), "median_abs_mm": float(np.median(np.abs(e))),
            "bad_fraction": float(np.mean(np.abs(e) > BAD_PIXEL_MM)), "matched_fraction": float(matched.mean()),
            "good_fraction": float(np.mean(np.abs(err[matched]) <= BAD_PIXEL_MM) * matched.mean())}


@pytest.mark.slow
def test_passive_sgbm_is_worse_on_horizontal_cylinders(vertical_cylinders_bundle, horizontal_cylinders_bundle):
    # the ZED Mini in its HD720 mode (the preset is HD1080): SGBM's cost grows with pixels x disparities, and the
    # weakness on horizontal structure is per pixel
    zed = PRESETS["ZEDM"]
    hd720 = dataclasses.replace(zed, width=1280, height=720, fx=700.0, fy=700.0,
                                stereo=dataclasses.replace(zed.stereo, ir_focal_px=700.0))
    vert = _pattern_errors(vertical_cylinders_bundle, hd720)
    horiz = _pattern_errors(horizontal_cylinders_bundle, hd720)
    print("\nsgbm ZEDM (HD720) on pattern pixels, 610 mm:")
    for name, r in (("vertical", vert), ("horizontal", horiz)):
        print(f"  {name:10s} RMSE {r['rmse_mm']:.2f} mm, median |error| {r['median_abs_mm']:.2f} mm, "
              f"mismatches {r['bad_fraction']:.3f}, matched {r['matched_fraction']:.3f}, "
              f"good {r['good_fraction']:.3f}")
    assert horiz["rmse_mm"] > 2.0 * vert["rmse_mm"]
    assert horiz["bad_fraction"] > 2.0 * vert["bad_fraction"]
    assert horiz["good_fraction"] < vert["good_fraction"]


@pytest.mark.slow
def test_active_sgbm_noise_grows_with_distance(vertical_cylinders_bundle):
    bundle = load_bundle(vertical_cylinders_bundle)
    cam = PRESETS["D415"]
    spread = {}
    print()
    for distance_mm in (500.0, 800.0):
        exact = render_capture(bundle, camera=cam, noise="none", distance_mm=distance_mm, seed=6)
        sgbm = render_capture(bundle, camera=cam, noise="sgbm", distance_mm=distance_mm, seed=6)
        plate_z = distance_mm - PLATE_THICKNESS_MM
        plate = np.abs(exact.depth_mm - plate_z) < 0.5  # the pattern plate's flat printed top face
        err = (sgbm.depth_mm - exact.depth_mm)[plate]
        err = err[np.isfinite(err) & (np.abs(err) < BAD_PIXEL_MM)]
        spread[distance_mm] = float(np.sqrt(np.mean(err**2)))
        print(f"sgbm D415 at {distance_mm:.0f} mm: RMS error on the pattern plate {spread[distance_mm]:.3f} mm "
              f"(bias {err.mean():+.3f} mm) over {err.size} pixels; analytic stereo sigma "
              f"{cam.depth_sigma_mm(plate_z):.3f} mm")
    # (800 / 500)^2 = 2.56; SGBM's sub-pixel interpolation (pixel locking) makes the growth uneven
    assert spread[800.0] > 1.5 * spread[500.0]
