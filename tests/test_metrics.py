import numpy as np

from depthfix import load_bundle
from depthfix.evaluator.metrics import error_stats, facing_area_mm2, measure
from depthfix.evaluator.references.distance import Distances
from depthfix.pose import Pose

STAT = 1e-12
AREA_REL = 1e-6  # facing area of a tessellated flat face against its closed form
FRONTAL = Pose(np.diag([1.0, -1.0, -1.0]), np.array([0.0, 0.0, 616.35]))


def test_error_stats_known_values():
    e = np.array([-1.0, 0.5, 2.5, -3.0])
    s = error_stats(e, tolerance_mm=2.0)
    np.testing.assert_allclose(s.rmse_mm, np.sqrt((1 + 0.25 + 6.25 + 9) / 4), rtol=STAT)
    np.testing.assert_allclose(s.bias_mm, -0.25, rtol=STAT)
    np.testing.assert_allclose(s.std_mm, np.sqrt(np.mean((e + 0.25) ** 2)), rtol=STAT)
    np.testing.assert_allclose(s.p50_abs_mm, 1.75, rtol=STAT)
    np.testing.assert_allclose(s.p95_abs_mm, 2.5 + 0.85 * 0.5, rtol=STAT)  # linear between 2.5 and 3.0
    np.testing.assert_allclose(s.max_abs_mm, 3.0, rtol=STAT)
    assert s.within_tolerance == 2 and s.inlier_fraction == 0.5 and s.points == 4
    empty = error_stats(np.zeros(0), 2.0)
    assert empty.points == 0 and np.isnan(empty.rmse_mm)
    assert empty.to_json() == {"points": 0, "within_tolerance": 0, "rmse_mm": None, "bias_mm": None, "std_mm": None,
                               "p50_abs_mm": None, "p95_abs_mm": None, "max_abs_mm": None, "inlier_fraction": None}


def test_facing_area_of_the_flat_plate_is_its_top(angled_plates_bundle):
    b = load_bundle(angled_plates_bundle)
    areas = facing_area_mm2(b, FRONTAL)
    flat = next(f for f in b.features if f.params["angle_deg"] == 0.0)
    side = flat.params["size_mm"]
    np.testing.assert_allclose(areas[flat.face_label], side[0] * side[1], rtol=AREA_REL)
    # the +45 deg plate shows its top and the 3 mm side that turned toward the camera
    tilted = next(f for f in b.features if f.params["angle_deg"] == 45.0)
    np.testing.assert_allclose(areas[tilted.face_label], side[1] * (side[0] + flat.params["thickness_mm"]),
                               rtol=AREA_REL)


def test_measure_on_planted_errors_counts_every_group(angled_plates_bundle):
    """Known errors on known faces: each metric against its hand count."""
    b = load_bundle(angled_plates_bundle)
    flat = next(f for f in b.features if f.params["angle_deg"] == 0.0)
    steep = next(f for f in b.features if f.params["angle_deg"] == -60.0)
    plate = b.parts["pattern-plate"]
    signed = np.array([0.5, -0.5, 1.5, 3.0,  # flat: 3 within t = 2
                       -2.5, 0.1,             # steep: 1 within
                       0.2, 4.0])            # pattern plate (other): 1 within
    label = np.array([flat.face_label] * 4 + [steep.face_label] * 2 + [plate] * 2)
    d = Distances(signed, np.zeros((8, 3)), np.zeros(8, dtype=np.int64), label)
    expected = {flat.face_label: 6, steep.face_label: 4, plate: 10}
    m = measure(d, b, FRONTAL, expected, tolerance_mm=2.0)
    areas = facing_area_mm2(b, FRONTAL)
    f, s = m.feature(flat.label), m.feature(steep.label)
    assert (f.errors.points, f.errors.within_tolerance, f.expected_pixels) == (4, 3, 6)
    np.testing.assert_allclose(f.completeness, 3 / 6, rtol=STAT)
    np.testing.assert_allclose(f.density_px_per_mm2, 3 / areas[flat.face_label], rtol=STAT)
    np.testing.assert_allclose(f.errors.rmse_mm, np.sqrt(np.mean(signed[:4] ** 2)), rtol=STAT)
    assert (s.errors.points, s.errors.within_tolerance) == (2, 1) and s.completeness == 1 / 4
    # totals: density counts every point within t, completeness only the features' ones
    t = m.totals
    assert t.errors.points == 8 and t.errors.within_tolerance == 5
    assert t.expected_pixels == 10 and t.pattern_within_tolerance == 4 and t.completeness == 0.4
    np.testing.assert_allclose(t.facing_area_mm2, sum(areas[x.face_label] for x in b.features), rtol=STAT)
    np.testing.assert_allclose(t.density_px_per_mm2, 5 / t.facing_area_mm2, rtol=STAT)
    assert m.other.errors.points == 2 and m.other.expected_pixels == 10 and m.other.face_labels == (plate,)
    # a feature without points or expected pixels has no statistics, not zeros
    empty = next(x for x in m.features if x.errors.points == 0)
    assert np.isnan(empty.completeness) and empty.to_json()["rmse_mm"] is None
    j = m.to_json()
    assert set(j) == {"totals", "features", "other"} and j["totals"]["points_in_roi"] == 8
    assert [x["label"] for x in j["features"]] == [x.label for x in b.features]
    assert j["totals"]["completeness"] == 0.4 and j["other"]["face_labels"] == [plate]


def _expected_pixels_cast_everywhere(bundle, pose, intrinsics, box, rect):
    """expected_pixels as it was (a broadcast origin per ray, hit points and the box test for every ray): the oracle."""
    from depthfix.raycast import cast_rays, pixel_rays

    u0, v0, u1, v1 = rect
    vv, uu = np.mgrid[v0:v1, u0:u1]
    uv = np.column_stack((uu.ravel(), vv.ravel()))
    d = pixel_rays(intrinsics, uv.astype(float)) @ pose.R_camera_from_fixture
    origin = np.broadcast_to(pose.camera_center_mm, d.shape)
    hits = cast_rays(bundle.reference, origin, d)
    ok = hits.hit & box.contains(np.nan_to_num(hits.points(origin, d), nan=np.inf))
    uniq, counts = np.unique(bundle.face_labels[hits.face[ok]], return_counts=True)
    return int(ok.sum()), {int(k): int(v) for k, v in zip(uniq, counts, strict=True)}, uv[ok]


def test_expected_pixels_are_those_of_the_cast_of_every_ray(vertical_cylinders_bundle, angled_plates_bundle):
    """The same pixels, bit for bit, from frontal, tilted and shifted cameras."""
    from depthfix.evaluator.cropping import crop_box, projected_rect
    from depthfix.evaluator.metrics import expected_pixels
    from depthfix.simulator.cameras import PRESETS
    from depthfix.simulator.pose import Placement, camera_pose

    k = PRESETS["D415"].intrinsics()
    for path in (vertical_cylinders_bundle, angled_plates_bundle):
        b = load_bundle(path)
        box = crop_box(b, 3.0)
        for placement in (Placement(), Placement(distance_mm=450.0, tilt_x_deg=20.0, tilt_y_deg=-15.0),
                          Placement(distance_mm=800.0, shift_mm=(25.0, -10.0), tilt_y_deg=35.0)):
            pose = camera_pose(placement, b.front_z_mm)
            rect = projected_rect(box, pose, k)
            total, per_label, pixels = expected_pixels(b, pose, k, box, rect)
            t0, p0, px0 = _expected_pixels_cast_everywhere(b, pose, k, box, rect)
            assert total == t0 > 1000 and per_label == p0
            np.testing.assert_array_equal(pixels, px0)
