"""Bundles: published dimensions, print files, determinism and refusals."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh

from depthfix.bundle import load_bundle
from depthfix.errors import DepthfixError
from depthfix.generator import build_bundle, build_fixture
from depthfix.hashing import sha256_file
from depthfix.tolerances import DEFAULT_TOLERANCES

AGREE_MM = DEFAULT_TOLERANCES.geometry_agreement_mm

# From rootai-fixture-geometry.md (the published drawing), typed in once here as the oracle.
PUBLISHED_MARKERS = {231: ("top-left", (-68.8, 31.28)), 123: ("top-right", (68.8, 31.28)),
                     114: ("bottom-left", (-68.8, -31.28)), 141: ("bottom-right", (68.8, -31.28))}
PUBLISHED_AXES = [-36.275, -25.765, -13.255, -0.745, 13.765, 30.275]
PUBLISHED_ANGLES = {"top-right": 45.0, "top-left": -60.0, "bottom-left": 22.5, "bottom-right": 0.0}


def test_markers_match_the_published_drawing(vertical_cylinders_bundle):
    meta = load_bundle(vertical_cylinders_bundle).meta
    assert meta["dictionary"] == "DICT_4X4_1000"
    for m in meta["markers"]:
        pos, (cx, cy) = PUBLISHED_MARKERS[m["id"]]
        assert m["position"] == pos
        expected = [[cx - 10, cy + 10, 6.35], [cx + 10, cy + 10, 6.35], [cx + 10, cy - 10, 6.35],
                    [cx - 10, cy - 10, 6.35]]
        np.testing.assert_allclose(m["corners"], expected, atol=1e-9)
    m231 = next(m for m in meta["markers"] if m["id"] == 231)
    np.testing.assert_allclose(m231["corners"], [[-78.8, 41.28, 6.35], [-58.8, 41.28, 6.35],
                                                 [-58.8, 21.28, 6.35], [-78.8, 21.28, 6.35]])


def test_cylinders_match_the_published_dimensions(vertical_cylinders_bundle, horizontal_cylinders_bundle):
    v = load_bundle(vertical_cylinders_bundle)
    h = load_bundle(horizontal_cylinders_bundle)
    for f, x in zip(v.features, PUBLISHED_AXES, strict=True):
        r = f.params["radius_mm"]
        np.testing.assert_allclose(f.params["center_mm"], [x, 0, 6.35 + r], atol=1e-9)
        np.testing.assert_allclose(np.abs(f.params["axis"]), [0, 1, 0], atol=1e-9)
        assert f.params["length_mm"] == pytest.approx(82.55)
    assert [f.params["radius_mm"] for f in v.features] == [1, 2, 3, 4, 5, 6]
    for f, y in zip(h.features, PUBLISHED_AXES, strict=True):
        np.testing.assert_allclose(f.params["center_mm"], [0, y, 6.35 + f.params["radius_mm"]], atol=1e-9)
        np.testing.assert_allclose(np.abs(f.params["axis"]), [1, 0, 0], atol=1e-9)
    # the pattern's box: the cylinders span the window and rise 2r above the front face
    lo, hi = v.roi_mm
    np.testing.assert_allclose(lo, [-37.275, -41.275, 6.35], atol=AGREE_MM)
    np.testing.assert_allclose(hi, [36.275, 41.275, 18.35], atol=AGREE_MM)


def test_angled_plates_match_the_published_dimensions(angled_plates_bundle):
    b = load_bundle(angled_plates_bundle)
    for f in b.features:
        theta = PUBLISHED_ANGLES[f.params["quadrant"]]
        assert f.params["angle_deg"] == theta
        a = math.radians(theta)
        np.testing.assert_allclose(f.params["normal"], [math.sin(a), 0, math.cos(a)], atol=1e-9)
        np.testing.assert_allclose(f.params["size_mm"], [41.275, 41.275])
    lo, hi = b.roi_mm
    # "down to z = -11.5 and up to z = 25.7" in the geometry reference
    assert lo[2] == pytest.approx(6.35 - 41.275 / 2 * math.sin(math.radians(60)), abs=AGREE_MM)
    assert lo[2] == pytest.approx(-11.5, abs=0.05)
    assert hi[2] == pytest.approx(25.7, abs=0.05)


def test_spheres_are_six_from_6_to_38_mm_and_held(spheres_bundle):
    b = load_bundle(spheres_bundle)
    spheres = [f for f in b.features if f.kind == "sphere"]
    diameters = sorted(2 * f.params["radius_mm"] for f in spheres)
    assert len(spheres) == 6
    assert diameters[0] == pytest.approx(6) and diameters[-1] == pytest.approx(38)
    rods = [f for f in b.features if f.kind == "cylinder"]
    for s in spheres:
        c, r = np.asarray(s.params["center_mm"]), s.params["radius_mm"]
        # each sphere sinks into a rod: distance from its centre to a rod axis < r + rod radius
        gaps = [np.linalg.norm(np.cross(c - rod.params["center_mm"], rod.params["axis"])) - r
                - rod.params["radius_mm"] for rod in rods]
        assert min(gaps) < -0.5, s.label
    # one printed body, checked by manifold3d at build time; the STL agrees
    stl = trimesh.load_mesh(b.path("pattern.stl"))
    assert stl.is_watertight and stl.body_count == 1


# Genus of the printed body, counted by hand: the pattern plate's four screw holes plus the openings the
# pattern leaves in the window. Six cylinders spanning the window in y split it into 7 openings; two rods
# spanning it in x, into 3 (the spheres sit on the rods and close no loop). The four angled plates, each
# turned about its quadrant's centre line, leave 3: one along x = 0 (top-left's and top-right's inner gaps,
# joined below y = 0 by bottom-left's inner gap), one on the left (both left plates' outer gaps), and
# top-right's outer gap, closed below by the flat bottom-right plate.
PRINT_GENUS = {"vertical-cylinders": 4 + 7, "angled-plates": 4 + 3, "spheres": 4 + 3}


@pytest.mark.parametrize("name", ["vertical-cylinders", "angled-plates", "spheres"])
def test_print_files_are_watertight_and_round_trip(bundle_dir, name):
    import manifold3d

    b = load_bundle(bundle_dir(name))
    stl = trimesh.load_mesh(b.path("pattern.stl"))
    three = trimesh.load_mesh(b.path("pattern.3mf"))
    for mesh in (stl, three):
        assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
        man = manifold3d.Manifold(manifold3d.Mesh(vert_properties=np.asarray(mesh.vertices, np.float32),
                                                  tri_verts=np.asarray(mesh.faces, np.uint32)))
        assert man.status() == manifold3d.Error.NoError
        assert man.genus() == PRINT_GENUS[name]
        assert mesh.body_count == 1 and mesh.euler_number == 2 - 2 * PRINT_GENUS[name]
    np.testing.assert_allclose(three.volume, stl.volume, rtol=1e-6)
    np.testing.assert_allclose(three.bounds, stl.bounds, atol=1e-4)
    # placed flat for printing: lowest point on the bed, plate parallel to it
    assert stl.bounds[0, 2] == pytest.approx(0.0, abs=1e-6)
    # the print body is the reference's pattern part, moved by the recorded translation
    ref = b.reference
    pattern_faces = ~np.isin(b.face_labels, [b.parts["backplate"], *[b.parts[f"marker-{m.id}"] for m in b.markers]])
    part = ref.submesh([np.flatnonzero(pattern_faces)], append=True)
    np.testing.assert_allclose(part.bounds + b.meta["print"]["translation_mm"], stl.bounds, atol=1e-4)
    np.testing.assert_allclose(part.volume, stl.volume, rtol=1e-5)


@pytest.mark.slow
def test_same_definition_gives_identical_files(tmp_path):
    a = build_bundle("angled-plates", tmp_path / "a")
    b = build_bundle("angled-plates", tmp_path / "b")
    files_a = {p.name: sha256_file(p) for p in a.iterdir()}
    files_b = {p.name: sha256_file(p) for p in b.iterdir()}
    assert files_a == files_b
    assert len(files_a) == 13  # eleven files, fixture.json and the .depthfix.json output marker


def test_fixture_json_lists_every_file_with_its_hash(vertical_cylinders_bundle):
    meta = json.loads((vertical_cylinders_bundle / "fixture.json").read_text(encoding="utf-8"))
    on_disk = {p.name for p in vertical_cylinders_bundle.iterdir()} - {"fixture.json", ".depthfix.json"}
    assert set(meta["files"]) == on_disk
    assert {"backplate.dxf", "backplate.svg", "backplate-preview.png", "pattern.stl", "pattern.3mf", "fixture.step",
            "stickers.pdf", "stickers.svg", "reference.ply", "BUILD.md", "preview.png"} == on_disk
    for name, digest in meta["files"].items():
        assert sha256_file(vertical_cylinders_bundle / name) == digest
    # every face label in the mesh is listed, and every listed label is used
    b = load_bundle(vertical_cylinders_bundle)
    listed = {p["face_label"] for p in meta["parts"]} | {f["face_label"] for f in meta["features"]}
    assert set(np.unique(b.face_labels)) == listed


def test_overrides_change_the_geometry_everywhere(tmp_path):
    path = build_bundle("vertical-cylinders", tmp_path, ["marker_size=30", "marker_offset_x_mm=70",
                                                          "radii_mm=2,3", "axis_x_mm=-10,10"])
    b = load_bundle(path)
    assert [m.size_mm for m in b.markers] == [30.0] * 4
    np.testing.assert_allclose(b.marker(231).corners_mm[0], [-85, 46.28, 6.35])
    assert [f.label for f in b.features] == ["cyl-r2", "cyl-r3"]
    assert b.meta["parameters"]["marker_size_mm"] == 30.0
    parts = b.parts
    tris = np.flatnonzero(b.face_labels == parts["marker-231"])
    np.testing.assert_allclose(b.reference.area_faces[tris].sum(), 900.0, rtol=1e-6)


BAD = [
    (["marker_size=40"], "marker 231"),                               # runs into the pattern plate / edge
    (["marker_offset_x_mm=55"], "overlaps the pattern plate"),
    (["marker_ids=231,231,114,141"], "id 231 is used 2 times"),
    (["marker_ids=231,123,114,1500"], "id 1500 is not in DICT_4X4_1000"),
    (["marker_dictionary=DICT_9X9_1"], "marker_dictionary"),
    (["plate_thickness_mm=0"], "plate_thickness_mm = 0 must be between 0.1 and 1000"),
    (["window_width_mm=-3"], "window_width_mm = -3 must be between 1 and 1000"),
    (["radii_mm=0.3,2", "axis_x_mm=-10,10"], "thinner than the printable minimum"),
    (["axis_x_mm=-45,0", "radii_mm=2,3"], "leaves the window on the left side"),
    (["marker_size=abc"], "marker_size_mm = 'abc' is not a float"),
    (["no_such_param=1"], "unknown parameter 'no_such_param'"),
    (["hole_offset_x_mm=30", "hole_offset_y_mm=30"], "cut into the window"),
    (["hole_offset_x_mm=30", "hole_offset_y_mm=43.275"],
     "leave 0.50 mm of material to the window, less than min_feature_thickness_mm = 0.8"),
    (["kerf_mm=4"], "kerf_mm = 4 swallows the screw holes"),
]


@pytest.mark.parametrize(("overrides", "message"), BAD)
def test_bad_parameters_stop_with_a_clear_error_and_write_nothing(tmp_path, overrides, message):
    with pytest.raises(DepthfixError) as info:
        build_bundle("vertical-cylinders", tmp_path, overrides)
    assert message in str(info.value)
    assert list(tmp_path.iterdir()) == []


def test_screw_hole_walls_are_measured_to_the_window_rectangle():
    from depthfix.generator.params import FixtureParams
    from depthfix.generator.validate import check_params

    # a hole above the window's top edge, beside its corner: 44.775 - 41.275 - 1.5 = 2 mm of wall
    assert check_params(FixtureParams(hole_offset_x_mm=30.0)) == []
    # a wall check with an absurd printable minimum names that minimum, not "cuts into the window"
    problems = check_params(FixtureParams(min_feature_thickness_mm=5.0))
    corner_wall = math.hypot(44.775 - 41.275, 44.775 - 41.275) - 1.5
    assert problems[0].endswith(f"leave {corner_wall:.2f} mm of material to the window, less than "
                                f"min_feature_thickness_mm = 5 mm")
    assert not any("cut into" in p for p in problems)


def test_unknown_fixture_lists_the_known_ones(tmp_path):
    with pytest.raises(DepthfixError) as info:
        build_bundle("cones", tmp_path)
    text = str(info.value)
    assert "unknown fixture 'cones'" in text
    for name in ("vertical-cylinders", "horizontal-cylinders", "angled-plates", "spheres"):
        assert name in text


def test_several_problems_are_reported_at_once():
    # the shared parameters are checked first, all of them at once
    with pytest.raises(DepthfixError) as info:
        build_fixture("vertical-cylinders", ["marker_ids=1,1,2,3", "marker_size=25", "marker_offset_x_mm=60",
                                             "radii_mm=0.2,0.3", "axis_x_mm=0,60"])
    overlap = ("overlaps the pattern plate (or the window beneath it), which would hide it; move it with "
               "marker_offset_x_mm or shrink marker_size_mm")
    assert info.value.problems == [
        "marker_ids: id 1 is used 2 times; each marker needs its own id",
        f"marker 1 (top-left, centre (-60, 31.28), size 25 mm) {overlap}",
        f"marker 1 (top-right, centre (60, 31.28), size 25 mm) {overlap}",
        f"marker 2 (bottom-left, centre (-60, -31.28), size 25 mm) {overlap}",
        f"marker 3 (bottom-right, centre (60, -31.28), size 25 mm) {overlap}",
    ]
    # then every feature: here one too thin and one out of the window
    with pytest.raises(DepthfixError) as info:
        build_fixture("vertical-cylinders", ["radii_mm=0.2,3", "axis_x_mm=0,60"])
    assert info.value.problems == [
        "feature cyl-r0.2: 0.4 mm thick is thinner than the printable minimum min_feature_thickness_mm = 0.8 mm",
        "feature cyl-r3 leaves the window on the right side (x 57.00 to 63.00, y -41.27 to 41.27 mm; window is "
        "+-41.275 x +-41.275 mm)",
    ]


@pytest.mark.slow
def test_existing_bundle_is_not_replaced_without_force(tmp_path):
    path = build_bundle("vertical-cylinders", tmp_path)
    before = sha256_file(path / "fixture.json")
    with pytest.raises(DepthfixError, match="already exists"):
        build_bundle("vertical-cylinders", tmp_path)
    assert sha256_file(path / "fixture.json") == before
    build_bundle("vertical-cylinders", tmp_path, force=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["vertical-cylinders"]


def test_step_holds_both_parts_with_the_reference_volumes(vertical_cylinders_bundle):
    import cadquery as cq

    b = load_bundle(vertical_cylinders_bundle)
    step = cq.importers.importStep(str(b.path("fixture.step")))
    volumes = sorted(s.Volume() for s in step.solids().vals())
    labels = b.face_labels
    back_ids = [b.parts["backplate"], *[b.parts[f"marker-{m.id}"] for m in b.markers]]
    back = b.reference.submesh([np.flatnonzero(np.isin(labels, back_ids))], append=True)
    pattern = b.reference.submesh([np.flatnonzero(~np.isin(labels, back_ids))], append=True)
    np.testing.assert_allclose(volumes, sorted([back.volume, pattern.volume]), rtol=1e-3)
    assert "FILE_NAME('fixture.step','2000-01-01T00:00:00'" in b.path("fixture.step").read_text(encoding="utf-8")


def test_sticker_page_can_be_letter(tmp_path):
    path = build_bundle("vertical-cylinders", tmp_path, ["sticker_page=Letter"])
    head = (path / "stickers.svg").read_text(encoding="utf-8")[:400]
    assert 'width="215.9mm"' in head and 'height="279.4mm"' in head
    with pytest.raises(DepthfixError, match="sticker_page = 'B5' must be A4 or Letter"):
        build_bundle("vertical-cylinders", tmp_path / "x", ["sticker_page=B5"])


def _heights(b, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The reference mesh's top z straight down the fixture's -z at each (x, y)."""
    from depthfix.raycast import cast_rays

    origins = np.column_stack((x, y, np.full(len(x), 100.0)))
    hits = cast_rays(b.reference, origins, np.tile([0.0, 0.0, -1.0], (len(x), 1)))
    return np.where(hits.hit, 100.0 - hits.t, np.nan)


def test_siemens_star_is_the_square_wave_fixture_json_describes(bundle_dir):
    b = load_bundle(bundle_dir("siemens-star"))
    star = next(f for f in b.features if f.kind == "siemens-star")
    p = star.params
    n, h, w = 24, 5.0, DEFAULT_TOLERANCES.min_feature_thickness_mm
    floor = 6.35 + 2.0  # the base plate's front
    assert (p["sectors"], p["step_height_mm"], p["phase_deg"]) == (n, h, 0.0)
    np.testing.assert_allclose(p["center_mm"], [0, 0, floor], atol=1e-9)
    np.testing.assert_allclose(p["axis"], [0, 0, 1], atol=1e-12)
    # as large as the 82.55 mm window allows, less a printable rim; the disc where a sector is under w wide
    np.testing.assert_allclose(p["outer_radius_mm"], 82.55 / 2 - w, atol=1e-9)
    np.testing.assert_allclose(p["inner_radius_mm"], n * w / math.pi, atol=1e-9)
    # the closed form: raised where cos(N (theta - phase)) > 0, between the disc and the outer radius
    r = np.linspace(p["inner_radius_mm"] + 1.0, p["outer_radius_mm"] - 0.5, 40)
    theta = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    rr, tt = np.meshgrid(r, theta)
    c = np.cos(n * tt.ravel())
    away = np.abs(c) > np.sin(0.2 / rr.ravel() * n)  # 0.2 mm and more from a sector's side wall
    z = _heights(b, (rr.ravel() * np.cos(tt.ravel()))[away], (rr.ravel() * np.sin(tt.ravel()))[away])
    np.testing.assert_allclose(z, np.where(c[away] > 0, floor + h, floor), atol=AGREE_MM)
    # the central disc is raised, the rim beyond the star is floor
    disc = _heights(b, np.array([0.0, 0.7 * p["inner_radius_mm"]]), np.array([0.0, 0.0]))
    np.testing.assert_allclose(disc, floor + h, atol=AGREE_MM)
    rim = _heights(b, np.array([0.0, 40.9]), np.array([40.9, 0.0]))
    np.testing.assert_allclose(rim, floor, atol=AGREE_MM)
    # each raised sector's top is pi r / (2 N) rad wide on either side of its centre line: area check
    top = np.flatnonzero((b.face_labels == star.face_label) & (b.reference.face_normals[:, 2] > 0.999))
    ring = math.pi * (p["outer_radius_mm"] ** 2 - p["inner_radius_mm"] ** 2) / 2 + math.pi * p["inner_radius_mm"] ** 2
    np.testing.assert_allclose(b.reference.area_faces[top].sum(), ring, rtol=2e-3)


def test_siemens_star_parameters_change_with_set(tmp_path):
    b = load_bundle(build_bundle("siemens-star", tmp_path, ["sectors=12", "step_height_mm=3", "phase_deg=7.5",
                                                            "outer_radius_mm=30"]))
    p = next(f for f in b.features if f.kind == "siemens-star").params
    assert (p["sectors"], p["step_height_mm"], p["phase_deg"], p["outer_radius_mm"]) == (12, 3.0, 7.5, 30.0)
    z = _heights(b, 20 * np.cos(np.radians([7.5, 22.5])), 20 * np.sin(np.radians([7.5, 22.5])))
    np.testing.assert_allclose(z, [6.35 + 2 + 3, 6.35 + 2], atol=AGREE_MM)
    with pytest.raises(DepthfixError, match="outer_radius_mm"):
        build_bundle("siemens-star", tmp_path / "x", ["outer_radius_mm=45"])
