"""depthfix plan: predicted marker pixels and feature densities agree with simulated captures."""

from __future__ import annotations

import re

import cv2
import igl
import numpy as np
import pytest

from depthfix.bundle import load_bundle
from depthfix.cli import main
from depthfix.errors import DepthfixError
from depthfix.simulator import render_capture
from depthfix.simulator.plan import plan_bundle
from depthfix.tolerances import DEFAULT_TOLERANCES

AGREE = 0.05  # a plan's predicted marker size agrees with the detected one within 5 %
PIXELS_RTOL = 0.005  # feature pixels: plan against a capture's pixels labelled by their closest surface
ON_SURFACE_MM = 0.01
LIMIT_PX = DEFAULT_TOLERANCES.plan_min_marker_px


def _detected_sides_px(image, dictionary):
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX  # subpixel corners, as the evaluator uses
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary)), params)
    corners, ids, _ = det.detectMarkers(gray)
    assert ids is not None
    return {int(i): np.linalg.norm(c[0] - np.roll(c[0], -1, axis=0), axis=1)
            for c, i in zip(corners, ids.ravel(), strict=True)}


@pytest.mark.slow
@pytest.mark.parametrize(("camera", "distance_mm"), [("D415", 610.0), ("D435", 450.0)])
def test_predicted_marker_size_matches_detection(vertical_cylinders_bundle, camera, distance_mm):
    b = load_bundle(vertical_cylinders_bundle)
    plan = plan_bundle(b, camera=camera, distance_mm=distance_mm)
    cap = render_capture(b, camera=camera, distance_mm=distance_mm, noise="none")
    seen = _detected_sides_px(cap.color, b.dictionary)
    assert set(seen) == {m.id for m in plan.markers}
    for m in plan.markers:
        rel = abs(seen[m.id].mean() - m.side_px) / seen[m.id].mean()
        print(f"{camera} {distance_mm:g} mm marker {m.id}: plan {m.side_px:.2f} px, detected "
              f"{seen[m.id].mean():.2f} px ({100 * rel:.2f} %)")
        assert rel <= AGREE


def test_predicted_pixels_per_feature_match_a_capture(vertical_cylinders_bundle):
    """Each pixel of a noise-free capture is labelled by the closest reference surface (libigl), not a ray cast."""
    b = load_bundle(vertical_cylinders_bundle)
    plan = plan_bundle(b, camera="D415", distance_mm=610.0)
    cap = render_capture(b, camera="D415", distance_mm=610.0, noise="none")
    pts = cap.truth.pose.to_fixture(cap.points())
    mesh = b.reference
    d2, face, _ = igl.point_mesh_squared_distance(pts, np.asarray(mesh.vertices, np.float64),
                                                  np.asarray(mesh.faces, np.int64))
    labels = b.face_labels[face[d2 < ON_SURFACE_MM**2]]
    face_label = {f.label: f.face_label for f in b.features}
    for f in plan.features:
        seen = int(np.sum(labels == face_label[f.label]))
        print(f"{f.label}: plan {f.pixels} px, capture {seen} px")
        np.testing.assert_allclose(f.pixels, seen, rtol=PIXELS_RTOL)


@pytest.mark.slow
def test_the_suggested_marker_size_reaches_the_limit_in_a_capture(vertical_cylinders_bundle, tmp_path):
    """Re-plan with the suggested size and show the detected markers of a simulated capture reach 20 px."""
    from depthfix.generator import build_bundle

    distance_mm = 900.0
    small = plan_bundle(vertical_cylinders_bundle, camera="D435", distance_mm=distance_mm)
    assert all(not m.ok for m in small.markers)
    assert any(f"below the {LIMIT_PX:g} px" in w and "marker_size_mm=" in w for w in small.warnings)
    size = small.suggested_marker_size_mm
    bigger = build_bundle("vertical-cylinders", tmp_path, [f"marker_size_mm={size:g}"])
    plan = plan_bundle(bigger, camera="D435", distance_mm=distance_mm)
    assert plan.suggested_marker_size_mm is None and all(m.ok for m in plan.markers)
    from depthfix.evaluator.markers import detect_markers  # the detector whose corners the limit is for

    cap = render_capture(bigger, camera="D435", distance_mm=distance_mm, noise="none")
    found = detect_markers(cap.color, load_bundle(bigger)).markers
    seen = {m.id: np.linalg.norm(m.corners_px - np.roll(m.corners_px, -1, axis=0), axis=1) for m in found}
    smallest = min(float(s.min()) for s in seen.values())
    print(f"\nD435 at {distance_mm:g} mm: {size:g} mm markers are {smallest:.2f} px at their shortest side")
    assert len(seen) == len(plan.markers)
    assert smallest >= LIMIT_PX


def test_working_range_edges_hold_and_break(vertical_cylinders_bundle):
    b = load_bundle(vertical_cylinders_bundle)
    far = plan_bundle(b, camera="D435", distance_mm=1500.0)
    assert far.fits and all(not m.ok for m in far.markers)
    near, farthest = far.working_range_mm
    assert near < farthest < 1500.0
    assert min(m.min_side_px for m in plan_bundle(b, camera="D435", distance_mm=farthest).markers) >= LIMIT_PX
    assert min(m.min_side_px for m in plan_bundle(b, camera="D435", distance_mm=farthest + 5).markers) < LIMIT_PX
    close = plan_bundle(b, camera="D415", distance_mm=300.0)
    assert not close.fits and "depth range" in close.fit_problem


def test_plan_command_prints_the_plan(vertical_cylinders_bundle, capsys):
    assert main(["plan", str(vertical_cylinders_bundle), "--camera", "D415", "--distance", "610"]) == 0
    out = capsys.readouterr().out
    plan = plan_bundle(vertical_cylinders_bundle, camera="D415", distance_mm=610.0)
    assert out.splitlines()[0] == "vertical-cylinders seen by D415 at 610 mm (frontal)"
    assert "fits the field of view: yes" in out
    rows = {int(m.group(1)): (float(m.group(2)), float(m.group(3)))
            for m in re.finditer(r"^(\d+)\s+\S+\s+\S+\s+([\d.]+)\s+([\d.]+)$", out, flags=re.M)}
    assert rows == {m.id: (round(m.side_px, 1), round(m.min_side_px, 1)) for m in plan.markers}
    for f in plan.features:
        assert re.search(rf"^{re.escape(f.label)}\s+{f.pixels}\s", out, flags=re.M), f.label
    near, far = plan.working_range_mm
    assert f"works (fits, in depth range, markers >= 20 px) from {near:g} to {far:g} mm" in out


@pytest.mark.parametrize("value", ["1e308", "nan", "inf", "-1", "0"])
def test_plan_distance_is_checked(vertical_cylinders_bundle, capsys, value):
    assert main(["plan", str(vertical_cylinders_bundle), "--distance", value]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: --distance {float(value):g} must") and "Traceback" not in err


def test_plan_refuses_an_oversized_camera(vertical_cylinders_bundle, tmp_path):
    import json

    from depthfix.simulator import PRESETS

    path = tmp_path / "huge.json"
    path.write_text(json.dumps(PRESETS["D415"].to_json() | {"width": 20000, "height": 20000}), encoding="utf-8")
    with pytest.raises(DepthfixError, match="400,000,000 pixels"):
        plan_bundle(vertical_cylinders_bundle, camera=path)


def test_plan_gives_the_siemens_star_nyquist_radius(bundle_dir):
    from depthfix.simulator import load_camera

    b = bundle_dir("siemens-star")
    k = load_camera("D415").intrinsics()
    for distance in (400.0, 610.0):
        st = plan_bundle(b, camera="D415", distance_mm=distance).stars[0]
        z = distance - 2.0 - 2.5  # the star's mid-height: 2 mm base, half of the 5 mm step nearer
        f = (k.fx + k.fy) / 2
        np.testing.assert_allclose(st.nyquist_period_mm, 2 * z / f, rtol=1e-4)
        np.testing.assert_allclose(st.nyquist_radius_mm, 24 * 2 * z / f / (2 * np.pi), rtol=1e-4)
        assert st.useful_radii_mm[1] == pytest.approx(40.475)
        assert st.useful_radii_mm[0] == pytest.approx(max(st.nyquist_radius_mm, 24 * 0.8 / np.pi), abs=1e-3)
    # a camera so far that the whole star is under its Nyquist period says so
    far = plan_bundle(b, camera="D415", distance_mm=5000.0)
    assert far.stars[0].useful_radii_mm is None and any("Nyquist" in w for w in far.warnings)
