"""As-built references: caliper and CMM values by feature label."""

from __future__ import annotations

import math

import numpy as np
import pytest

from depthfix.bundle import load_bundle
from depthfix.errors import DepthfixError
from depthfix.evaluator import signed_distances
from depthfix.evaluator.metrology.featurefits import fit_features
from depthfix.evaluator.references.asbuilt import marker_corners, nominal_references, read_as_built, references
from depthfix.limits import Limits

EXACT_MM = 1e-6

AS_BUILT = """
fixture = "spheres"
instrument = "caliper, 0.01 mm"
[features.sphere-d38]
diameter_mm = 38.2
[features.sphere-d28]
diameter_mm = 28.2
center_mm = [20.0, 19.0, 23.45]
[features.rod-1]
diameter_mm = 3.95
[markers.231]
offset_mm = [0.3, -0.2]
rotation_deg = 10.0
[[spacing]]
features = ["sphere-d28", "sphere-d38"]
distance_mm = 40.5
"""


def _write(tmp_path, text, name="as-built.toml"):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


@pytest.fixture(scope="module")
def spheres(spheres_bundle):
    return load_bundle(spheres_bundle)


def test_a_caliper_file_is_read_and_replaces_the_nominal_values(tmp_path, spheres):
    ab = read_as_built(_write(tmp_path, AS_BUILT), spheres)
    refs = references(spheres, ab)
    nominal = nominal_references(spheres)
    assert refs["sphere-d38"].diameter_mm == 38.2 and refs["sphere-d38"].sources["diameter_mm"] == "as-built"
    assert refs["sphere-d38"].sources["center_mm"] == "nominal"
    np.testing.assert_array_equal(refs["sphere-d28"].center_mm, [20.0, 19.0, 23.45])
    assert refs["sphere-d20"].diameter_mm == nominal["sphere-d20"].diameter_mm == 20.0
    assert refs["rod-1"].diameter_mm == 3.95 and refs["rod-2"].diameter_mm == 4.0
    assert ab.spacing == {("sphere-d28", "sphere-d38"): 40.5}
    rec = ab.to_json()
    assert rec["instrument"] == "caliper, 0.01 mm" and len(rec["sha256"]) == 64
    assert rec["features"]["sphere-d28"]["center_mm"] == [20.0, 19.0, 23.45]


def test_sticker_offsets_move_and_turn_the_corners(tmp_path, spheres):
    ab = read_as_built(_write(tmp_path, AS_BUILT), spheres)
    placed = marker_corners(spheres, ab)
    m = spheres.marker(231)
    np.testing.assert_allclose(placed[231].mean(axis=0), m.corners_mm.mean(axis=0) + np.array([0.3, -0.2, 0.0]),
                               atol=1e-12)
    a = math.radians(10.0)
    before = m.corners_mm[1] - m.corners_mm[0]
    after = placed[231][1] - placed[231][0]
    np.testing.assert_allclose(after[:2], [before[0] * math.cos(a) - before[1] * math.sin(a),
                                           before[0] * math.sin(a) + before[1] * math.cos(a)], atol=1e-12)
    np.testing.assert_array_equal(placed[123], spheres.marker(123).corners_mm)


def test_plate_angles_turn_the_reference_normal(tmp_path, angled_plates_bundle):
    b = load_bundle(angled_plates_bundle)
    ab = read_as_built(_write(tmp_path, '[features."plate+45"]\nangle_deg = 45.4\n'), b)
    ref = references(b, ab)["plate+45"]
    a = math.radians(45.4)
    np.testing.assert_allclose(ref.normal, [math.sin(a), 0.0, math.cos(a)], atol=1e-15)
    assert ref.sources["angle_deg"] == ref.sources["normal"] == "as-built"


@pytest.mark.parametrize(("text", "match"), [
    ("[features.sphere-d99]\ndiameter_mm = 1\n[features.cyl-x]\ndiameter_mm = 2\n",
     r"names features 'sphere-d99', 'cyl-x' that fixture 'spheres' lacks"),
    ("[features.sphere-d38]\nangle_deg = 3\n", "sphere-d38 is a sphere; angle_deg do not apply"),
    ("[features.sphere-d38]\ndiameter_mm = -38\n", r"features.sphere-d38.diameter_mm = -38 must be"),
    ("[features.sphere-d38]\ndiameter_mm = nan\n", "must be a finite number"),
    ("[features.sphere-d38]\ncenter_mm = [1, 2]\n", "center_mm must be a list of 3 numbers"),
    ('fixture = "angled-plates"\n', "is for fixture 'angled-plates', not 'spheres'"),
    ("[markers.999]\noffset_mm = [0, 0]\n", "marker '999' that fixture 'spheres' lacks"),
    ("[markers.231]\noffset_mm = [80, 0]\n", "over 50 mm"),
    ('[[spacing]]\nfeatures = ["sphere-d38", "rod-1"]\ndistance_mm = 3\n', "must name two different spheres"),
    ("colour = 3\n", "unknown keys colour"),
    ("[features\n", "cannot read as-built file"),
])
def test_bad_as_built_files_are_refused_with_the_reason(tmp_path, spheres, text, match):
    with pytest.raises(DepthfixError, match=match) as err:
        read_as_built(_write(tmp_path, text), spheres)
    if "lacks" in match and "features" in match:
        assert "its features: rod-1, rod-2, sphere-d38" in str(err.value.hint)


def test_size_limits_and_missing_files(tmp_path, spheres):
    with pytest.raises(DepthfixError, match="at most 10 bytes"):
        read_as_built(_write(tmp_path, AS_BUILT), spheres, Limits(max_definition_bytes=10))
    with pytest.raises(DepthfixError, match="not found"):
        read_as_built(tmp_path / "nothing.toml", spheres)


def _sphere_points(rng, centre, diameter, n=3000):
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    u = u[u[:, 2] > 0.1]  # the half facing the camera
    return np.asarray(centre) + diameter / 2 * u


def test_fits_use_the_as_built_values(tmp_path, rng, spheres):
    """Points on spheres 0.2 mm larger than drawn: +0.2 against the nominal, 0 against the caliper."""
    nominal = nominal_references(spheres)
    lift = np.array([0.0, 0.0, 0.1])
    c38 = nominal["sphere-d38"].center_mm + lift
    c28 = nominal["sphere-d28"].center_mm + lift
    pts = np.vstack((_sphere_points(rng, c38, 38.2), _sphere_points(rng, c28, 28.2)))
    dist = signed_distances(pts, spheres.reference, spheres.face_labels)
    plain = fit_features(pts, dist, spheres, tolerance_mm=2.0)
    ab = read_as_built(_write(tmp_path, AS_BUILT), spheres)
    built = fit_features(pts, dist, spheres, tolerance_mm=2.0, as_built=ab)
    np.testing.assert_allclose(plain.fits["sphere-d38"].size_error_mm, 0.2, atol=EXACT_MM)
    np.testing.assert_allclose(built.fits["sphere-d38"].size_error_mm, 0.0, atol=EXACT_MM)
    np.testing.assert_allclose(built.fits["sphere-d28"].size_error_mm, 0.0, atol=EXACT_MM)
    np.testing.assert_allclose(built.fits["sphere-d28"].center_error_mm, 0.0, atol=EXACT_MM)  # the CMM centre
    assert built.fits["sphere-d38"].to_json()["reference"]["sources"]["diameter_mm"] == "as-built"
    (sd,) = built.spacing
    assert sd.reference == "as-built distance" and sd.nominal_mm == 40.5
    np.testing.assert_allclose(sd.measured_mm, np.linalg.norm(c38 - c28), atol=EXACT_MM)
    np.testing.assert_allclose(sd.error_mm, np.linalg.norm(c38 - c28) - 40.5, atol=EXACT_MM)
    assert plain.spacing[0].reference == "nominal"
    assert {"sphere-d20", "sphere-d6"} <= {k for k, f in built.fits.items() if f.status == "too_few_points"}


@pytest.mark.parametrize(("text", "said"), [
    ("[features.sphere-d38]\ndiameter_mm = 0.038\n",  # metres
     r"features\.sphere-d38\.diameter_mm = 0\.038 is -99\.9 % off its nominal 38 mm \(at most 20 %\)"),
    ("[features.rod-1]\ndiameter_mm = 2.0\n",  # the radius
     r"features\.rod-1\.diameter_mm = 2 is -50\.0 % off its nominal 4 mm"),
    ("[features.sphere-d38]\ndiameter_mm = 46.0\n", r"diameter_mm = 46 is \+21\.1 % off its nominal 38 mm"),
    ('[[spacing]]\nfeatures = ["sphere-d28", "sphere-d38"]\ndistance_mm = 4.05\n',  # centimetres
     r"spacing\[0\]\.distance_mm \(sphere-d28 to sphere-d38\) = 4\.05 is -90\.\d % off its nominal \d+\.?\d* mm"),
    ("[features.sphere-d28]\ncenter_mm = [20.0, 19.0, 33.45]\n",
     r"center_mm = \[20\.0, 19\.0, 33\.45\] is \d+\.?\d* mm \(more than ±20 % of its 28 mm diameter\) from its "
     r"nominal \["),
])
def test_an_as_built_value_far_from_its_nominal_is_refused_naming_the_nominal(tmp_path, spheres, text, said):
    with pytest.raises(DepthfixError, match=said):
        read_as_built(_write(tmp_path, text), spheres)
    # the oracle of the nominal values: the bundle's own parameters
    nominal = nominal_references(spheres)
    assert nominal["sphere-d38"].diameter_mm == 38.0 and nominal["rod-1"].diameter_mm == 4.0


def test_as_built_values_within_20_percent_are_kept(tmp_path, spheres, angled_plates_bundle):
    ab = read_as_built(_write(tmp_path, "[features.sphere-d38]\ndiameter_mm = 45.5\n"), spheres)  # +19.7 %
    assert ab.features["sphere-d38"]["diameter_mm"] == 45.5
    plates = load_bundle(angled_plates_bundle)
    assert read_as_built(_write(tmp_path, '[features."plate+45"]\nangle_deg = 53.9\n'), plates)  # +8.9 of 9 deg
    with pytest.raises(DepthfixError, match=r'plate\+45\.angle_deg = 54\.1 is \+9\.1 deg \(more than 9 deg\) off its '
                                            r"nominal 45 deg"):
        read_as_built(_write(tmp_path, '[features."plate+45"]\nangle_deg = 54.1\n'), plates)
