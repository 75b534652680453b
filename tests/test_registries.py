"""Conformance of every registry entry: each noise model, source format, camera kind and lens model.

Each test is parametrized over the registry itself, so a new entry is tested the moment it is added,
with the parameters its definition requires (:mod:`registry_examples`).
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest
from registry_examples import example_value, noise_spec, required_fields, spec_text

from depthfix.lens import LENS_MODELS
from depthfix.simulator.cameras import CAMERA_KINDS, PRESETS
from depthfix.simulator.noise import NOISE_MODELS, parse_noise
from depthfix.sources.registry import FORMATS

# ---- noise models -------------------------------------------------------------------------------

DISTANCE_MM = 610.0
# The models' depth error at 610 mm is about a millimetre (stereo: z^2 sigma_d / (f B) ~ 0.3 mm for a
# D415; ToF: ~1 mm shot noise; SGBM: a few tenths of a pixel of disparity). The median over the
# fixture of |noisy - exact| must lie within this, a margin of several times the largest.
MEDIAN_ABS_MM = 5.0
MIN_VALID_FRACTION = 0.3  # of the exact cast's hits, the pixels a model keeps (grazing walls, occlusion drop)


def _preset_for(rig: str | None) -> str:
    """A preset of the rig a model needs (any camera for a model that needs none)."""
    return next(name for name, cam in PRESETS.items() if rig is None or cam.camera_kind.rig == rig)


@pytest.fixture(scope="module")
def renderings(vertical_cylinders_bundle):
    """``renderings(rig) -> Rendering``: the first preset of that rig at 610 mm, its exact cast."""
    from depthfix.raycast import cast_pixels
    from depthfix.simulator.noise import Rendering
    from depthfix.simulator.paint import Lighting
    from depthfix.simulator.pipeline import prepare
    from depthfix.simulator.pose import Placement

    made = {}

    def get(rig):
        if rig not in made:
            setup = prepare(vertical_cylinders_bundle, _preset_for(rig), Placement(distance_mm=DISTANCE_MM), "none")
            cast = cast_pixels(setup.scene.mesh, setup.camera.intrinsics(), setup.pose)
            made[rig] = Rendering(scene=setup.scene, stickers=setup.stickers, camera=setup.camera,
                                  lighting=Lighting(), cast=cast)
        return made[rig]

    return get


SLOW_MODELS = {"sgbm"}  # two OpenCV StereoSGBM matches of a 1280 x 720 pair: about 5 s each


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW_MODELS else n
                                  for n in sorted(NOISE_MODELS)])
def test_every_noise_model_keeps_the_frame_is_seeded_and_records_its_parameters(name, renderings):
    cls = NOISE_MODELS[name]
    model = parse_noise(noise_spec(name, cls))
    rendering = renderings(cls.rig)
    exact = rendering.cast.depth_mm
    depth = model.apply(rendering, np.random.default_rng(7))
    assert depth.shape == exact.shape and depth.dtype == np.float64
    np.testing.assert_array_equal(model.apply(rendering, np.random.default_rng(7)), depth)  # seeded
    valid = np.isfinite(depth) & np.isfinite(exact)
    assert valid.sum() >= MIN_VALID_FRACTION * np.isfinite(exact).sum()
    assert float(np.median(np.abs(depth[valid] - exact[valid]))) <= MEDIAN_ABS_MM
    record = model.to_json()  # truth.json's record: the name and every parameter, and it makes the model again
    assert record["name"] == name and set(record) == {"name"} | {f.name for f in dataclasses.fields(cls)}
    assert parse_noise(spec_text(name, {k: v for k, v in record.items() if k != "name"})) == model


def test_the_examples_cover_every_required_noise_parameter():
    # a required parameter makes the model refuse to be built without it
    for name, cls in NOISE_MODELS.items():
        for f in required_fields(cls):
            example_value(f)
            with pytest.raises(Exception, match=f.name):
                parse_noise(name)


# ---- source formats -----------------------------------------------------------------------------

# each format's own recording (the two RealSense readers share librealsense's file)
OWN_RECORDING = {"sequence": "sequence", "realsense": "realsense", "realsense-rosbags": "realsense", "ros": "ros",
                 "kinect": "kinect"}


def _write_sequence(folder):
    from depthfix.camera import Intrinsics
    from depthfix.sequence import CaptureInfo, Frame, SequenceWriter

    folder = folder / "seq"
    folder.mkdir()
    k = Intrinsics(width=8, height=6, fx=500.0, fy=500.0, ppx=3.5, ppy=2.5, depth_scale=0.001)
    w = SequenceWriter(folder, k, CaptureInfo(source={"kind": "test"}))
    for i in range(2):
        w.add(Frame(np.full((6, 8), 100 + i, np.uint8), np.full((6, 8), 600, np.uint16), timestamp_s=i / 30))
    w.close()
    return folder


def _write_realsense(folder):
    pytest.importorskip("pyrealsense2")
    from rs_recordings import write_raw

    return write_raw(folder / "raw.db3", n=2, zero_timestamp=None)


def _write_ros(folder):
    from ros_recordings import write_bag

    from depthfix.camera import Intrinsics

    k = Intrinsics(width=64, height=48, fx=60.0, fy=60.0, ppx=31.5, ppy=23.5, depth_scale=0.001)
    colors = [np.full((48, 64, 3), 80 + 40 * i, np.uint8) for i in range(2)]
    depths = [np.full((48, 64), 700, np.uint16) for _ in range(2)]
    return write_bag(folder / "bag", colors, depths, k)


def _write_kinect(folder):
    from kinect_recordings import K4A

    libs = K4A.load()
    if libs is None:
        pytest.skip("pyk4a-bundle (libk4arecord) is not installed: make venv-test")
    path = folder / "k4a.mkv"
    libs.write_mkv(path, [np.full((720, 1280, 3), 90, np.uint8)], [np.full((288, 320), 700, np.uint16)], None)
    return path


DEPTH_SIZE = {"sequence": (8, 6), "realsense": (64, 48), "ros": (64, 48), "kinect": (320, 288)}
WRITERS = {"sequence": _write_sequence, "realsense": _write_realsense, "ros": _write_ros, "kinect": _write_kinect}


def test_every_format_has_a_recording_written_at_test_time():
    assert set(OWN_RECORDING) == {f.name for f in FORMATS}
    assert set(OWN_RECORDING.values()) == set(WRITERS)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """``{kind: path}``: one recording of each kind, written at test time (a kind whose writer is missing: absent)."""
    made = {}
    for name, write in WRITERS.items():
        folder = tmp_path_factory.mktemp(name)
        try:
            made[name] = write(folder)
        except pytest.skip.Exception:
            continue
    return made


@pytest.mark.parametrize("fmt", FORMATS, ids=lambda f: f.name)
def test_every_format_sniffs_its_own_recording_and_refuses_the_others(fmt, recordings, tmp_path):
    if not fmt.available():
        pytest.skip(f"the {fmt.extra!r} extra is not installed")
    if OWN_RECORDING[fmt.name] not in recordings:
        pytest.skip(f"{fmt.name}: its recording cannot be written here")
    reader = fmt.load()
    foreign = tmp_path / "photo.png"  # a file that is no recording of any kind
    foreign.write_bytes((recordings["sequence"] / "frames" / "000000" / "color.png").read_bytes())
    claimed = {name for name, path in recordings.items() if reader.sniff(path)}
    assert claimed == {OWN_RECORDING[fmt.name]}
    assert not reader.sniff(foreign)
    listing = reader.list_recording(recordings[OWN_RECORDING[fmt.name]])
    depth = next(st for st in listing.streams if st.name == listing.chosen["depth"])
    assert (depth.width, depth.height) == DEPTH_SIZE[OWN_RECORDING[fmt.name]]  # as written


# ---- camera kinds -------------------------------------------------------------------------------

CENTRE_HALF_PX = 20  # a 41 x 41 window at the image centre holds some of the fixture


SLOW_KINDS = {"passive-stereo"}  # the ZED Mini's 1920 x 1080 cast and stereo model: about 6 s


@pytest.mark.parametrize("kind", [pytest.param(k, marks=pytest.mark.slow) if k in SLOW_KINDS else k
                                  for k in sorted(CAMERA_KINDS)])
def test_every_camera_kind_builds_a_rig_that_renders(kind, vertical_cylinders_bundle):
    from depthfix.raycast import cast_pixels
    from depthfix.simulator.noise import Rendering
    from depthfix.simulator.paint import Lighting
    from depthfix.simulator.pipeline import prepare
    from depthfix.simulator.pose import Placement

    cameras = [name for name, cam in PRESETS.items() if cam.kind == kind]
    assert cameras, f"camera kind {kind} has no preset in PRESETS to build it from"
    cam = PRESETS[cameras[0]]
    assert (cam.stereo is not None) == (CAMERA_KINDS[kind].rig == "stereo")  # the rig the kind says
    assert (cam.tof is not None) == (CAMERA_KINDS[kind].rig == "tof")
    noise = parse_noise(CAMERA_KINDS[kind].default_noise)
    setup = prepare(vertical_cylinders_bundle, cam, Placement(distance_mm=DISTANCE_MM), noise)
    cast = cast_pixels(setup.scene.mesh, setup.camera.intrinsics(), setup.pose)
    exact = cast.depth_mm
    noisy = noise.apply(Rendering(setup.scene, setup.stickers, setup.camera, Lighting(), cast),
                        np.random.default_rng(3))
    h, w = exact.shape
    assert (w, h) == (cam.width, cam.height)
    valid = np.isfinite(noisy) & np.isfinite(exact)
    assert valid.mean() >= MIN_VALID_FRACTION
    assert float(np.median(np.abs(noisy[valid] - exact[valid]))) <= MEDIAN_ABS_MM
    r = CENTRE_HALF_PX
    centre = exact[h // 2 - r:h // 2 + r + 1, w // 2 - r:w // 2 + r + 1]
    assert 500.0 < float(np.nanmin(centre)) <= DISTANCE_MM  # the fixture, at its placement, in the middle


# ---- lens models --------------------------------------------------------------------------------

# moderate coefficients of a real lens's size (k1, k2, p1, p2, k3, k4, k5, k6), as many as a model takes
EXAMPLE_COEFFS = (0.1, -0.05, 0.001, -0.002, 0.01, 0.02, -0.01, 0.005)
KANNALA_COEFFS = (0.05, -0.01, 0.002, -0.0005)  # a fisheye's: all radial
# the inverses are solved to a residual of 1e-12 (normalised); at these radii the map's Jacobian is
# near 1, so the round trip holds to this, far above float rounding and below 1e-6 px at f = 1000 px
ROUNDTRIP = 1e-9


@pytest.mark.parametrize("name", sorted(LENS_MODELS))
def test_every_lens_model_round_trips_and_matches_opencv_where_it_is_opencvs(name):
    import cv2

    model = LENS_MODELS[name]
    n = model.coefficient_counts[0]
    example = () if model.is_identity else EXAMPLE_COEFFS if model.pinhole_at_zero else KANNALA_COEFFS
    coeffs = np.array((example[:n] + (0.0,) * n)[:n])
    g = np.linspace(-0.5, 0.5, 21)
    x, y = (a.ravel() for a in np.meshgrid(g, g))
    xd, yd = model.distort(coeffs, x, y)
    assert np.isfinite(xd).all() and np.isfinite(yd).all()
    xi, yi = model.undistort(coeffs, xd, yd)
    np.testing.assert_allclose(np.column_stack((xi, yi)), np.column_stack((x, y)), atol=ROUNDTRIP)
    if not model.is_identity:
        assert np.abs(np.column_stack((xd - x, yd - y))).max() > 1e-3  # the coefficients do move points
    zero = np.zeros(n)
    if model.pinhole_at_zero:
        np.testing.assert_allclose(np.column_stack(model.distort(zero, x, y)), np.column_stack((x, y)), atol=1e-15)
    if model.opencv_pinhole:  # third-party oracle: OpenCV's own projection
        pts = np.column_stack((x, y, np.ones_like(x)))
        uv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), np.eye(3), coeffs)
        np.testing.assert_allclose(uv.reshape(-1, 2), np.column_stack((xd, yd)), atol=1e-12)


# ---- the README's tables against the registries -------------------------------------------------

README = Path(__file__).resolve().parents[1] / "README.md"


def _section(title: str) -> str:
    text = README.read_text(encoding="utf-8")
    start = text.index(f"\n## {title}\n")
    end = text.find("\n## ", start + 1)
    return text[start:end if end > 0 else None]


def test_the_readme_format_table_names_every_registered_format():
    rows = [ln for ln in _section("Recordings and cameras").splitlines() if ln.startswith("| ") and "(format `" in ln]
    named = [re.search(r"\(format `([a-z0-9-]+)`\) \|", ln).group(1) for ln in rows]
    assert sorted(named) == sorted(f.name for f in FORMATS)
    for fmt in FORMATS:  # the extra a format needs is named in its row
        row = rows[named.index(fmt.name)]
        assert fmt.extra is None or f"depthfix[{fmt.extra}]" in row


def test_the_readme_noise_list_is_the_registry():
    section = _section("Simulating")
    listed = re.findall(r"^- `([a-z0-9-]+)(?::[A-Z_]+)?`:", section, flags=re.MULTILINE)
    assert sorted(listed) == sorted(NOISE_MODELS)


def test_the_readme_camera_table_holds_every_camera_kind():
    rows = [ln.split("|") for ln in _section("Simulating").splitlines() if re.match(r"^\| `[A-Za-z0-9-]+` \|", ln)]
    kinds = {cells[2].strip() for cells in rows}
    assert kinds == set(CAMERA_KINDS)
    assert {cells[1].strip(" `") for cells in rows} == set(PRESETS)
