"""The frame engine on the live path (tracked, raw frames) gives each frame the numbers of a full evaluation of it."""

import numpy as np
import pytest
from e2e_sim import distance_method_of

from depthfix import load_bundle
from depthfix.atomic import atomic_directory
from depthfix.errors import DepthfixError
from depthfix.evaluator import evaluate, load
from depthfix.evaluator.engine import FrameEvaluator, FrameRefused
from depthfix.sequence import CaptureInfo, Frame, SequenceWriter
from depthfix.sources.folder import FolderSource

NOISY_REL = 0.005  # issue 11: within 0.5 % of rmse_mm
NOISE_FREE_REL = 0.001  # and 0.1 % on noise-free frames
COUNT_REL = 0.005  # points, inliers and expected pixels, as the RMSE


def _raw(capture):
    units = np.nan_to_num(capture.depth_mm, nan=0.0) / (capture.intrinsics.depth_scale * 1000.0)
    return np.rint(units).astype(np.uint16)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, vertical_cylinders_bundle):
    """A four-frame sequence with a drifting camera: two stereo-noise frames, then two noise-free."""
    from depthfix.simulator import render_capture

    folder = tmp_path_factory.mktemp("seq") / "seq"
    noises = ["stereo"] * 2 + ["none"] * 2
    with atomic_directory(folder, force=False, inputs=[]) as tmp:
        writer = None
        for k, noise in enumerate(noises):
            cap = render_capture(vertical_cylinders_bundle, noise=noise, seed=k, shift_mm=(0.3 * k, 0.2 * k),
                                 tilt_x_deg=0.05 * k)
            if writer is None:
                writer = SequenceWriter(tmp, cap.intrinsics, CaptureInfo(source={"kind": "simulator"}))
            writer.add(Frame(cap.color, _raw(cap), timestamp_s=k / 30, index=k, truth=cap.truth))
        writer.close()
    return folder, noises


@pytest.mark.slow
def test_each_frame_equals_a_full_evaluation_of_it(recorded, vertical_cylinders_bundle):
    folder, noises = recorded
    bundle = load_bundle(vertical_cylinders_bundle)
    with FolderSource(folder) as src:
        frames = list(src.frames())
        intrinsics = src.intrinsics
    fulls = [evaluate(*(lambda i: (i.capture, i.bundle))(load(folder, vertical_cylinders_bundle, frame=k)))
             for k in range(len(frames))]
    method = distance_method_of(fulls[0], bundle)
    session = FrameEvaluator(vertical_cylinders_bundle, intrinsics, distance=method, metrology=False)
    results = [session.evaluate(f) for f in frames]
    assert [r.tracking.full_frame for r in results] == [True] + [False] * 3  # tracked after the first
    for r, full, noise in zip(results, fulls, noises, strict=True):
        rel = NOISE_FREE_REL if noise == "none" else NOISY_REL
        print(f"{noise}: rmse {r.totals['rmse_mm']:.6f} vs full {full.totals['rmse_mm']:.6f} ({method} distances)")
        t, ft = r.totals, full.totals
        np.testing.assert_allclose(t["rmse_mm"], ft["rmse_mm"], rtol=rel)
        for key in ("points", "within_tolerance", "expected_pixels"):
            np.testing.assert_allclose(t[key], ft[key], rtol=COUNT_REL)
        for f, ff in zip(r.metrics["features"], full.metrics["features"], strict=True):
            assert f["label"] == ff["label"]
            np.testing.assert_allclose(f["rmse_mm"], ff["rmse_mm"], rtol=rel)
            np.testing.assert_allclose(f["density_px_per_mm2"], ff["density_px_per_mm2"], rtol=COUNT_REL)
        np.testing.assert_allclose(r.registration_json()["rms_mm"], full.data["registration"]["rms_mm"], atol=1e-6)
        assert r.pose_error[0] < 0.2
    # the noise-free frames are the known answer: the README's 0.023 mm, to the mesh the simulator rendered
    assert all(r.totals["rmse_mm"] < 0.035 for r, n in zip(results, noises, strict=True) if n == "none")
    assert results[1].to_json()["metrics"]["totals"]["points"] == results[1].totals["points"]


@pytest.mark.slow
def test_analytic_and_mesh_sessions_differ_by_no_more_than_the_sag(recorded, vertical_cylinders_bundle):
    folder, _ = recorded
    bundle = load_bundle(vertical_cylinders_bundle)
    sag = bundle.meta["reference_mesh"]["max_sag_mm"]
    with FolderSource(folder) as src:
        frames = list(src.frames())
        intrinsics = src.intrinsics
    exact = FrameEvaluator(bundle, intrinsics, metrology=False)
    meshed = FrameEvaluator(bundle, intrinsics, distance="mesh", metrology=False)
    for f in frames:
        a, m = exact.evaluate(f), meshed.evaluate(f)
        np.testing.assert_array_equal(a.points_mm, m.points_mm)
        assert np.abs(a.signed_mm - m.signed_mm).max() <= sag + 1e-5
        assert abs(a.totals["rmse_mm"] - m.totals["rmse_mm"]) <= sag


def test_raw_frames_and_captures_give_the_same_numbers(capture_dir, vertical_cylinders_bundle):
    from depthfix.capture import read_capture

    cap = read_capture(capture_dir("vertical-cylinders", "none"))
    session = FrameEvaluator(vertical_cylinders_bundle, cap.intrinsics, track=False, metrology=False)
    as_capture = session.evaluate(cap)
    as_frame = session.evaluate(Frame(cap.color, _raw(cap), truth=cap.truth))
    np.testing.assert_array_equal(as_frame.signed_mm, as_capture.signed_mm)
    assert as_frame.metrics == as_capture.metrics
    assert as_frame.tracking.full_frame  # track=False searches every frame whole
    with pytest.raises(DepthfixError, match="intrinsics"):
        FrameEvaluator(session.bundle).evaluate(Frame(cap.color, _raw(cap)))
    with pytest.raises(DepthfixError, match="distance method"):
        FrameEvaluator(session.bundle, distance="exact")


def test_a_refusal_names_its_stage_and_evaluate_raises_the_stages_own_error(capture_dir, vertical_cylinders_bundle):
    from dataclasses import replace

    from depthfix.capture import read_capture

    cap = read_capture(capture_dir("vertical-cylinders", "none"))
    blank = replace(cap, color=np.full(cap.depth_mm.shape, 128, np.uint8))  # grey: no marker to find
    engine = FrameEvaluator(vertical_cylinders_bundle, metrology=False)
    with pytest.raises(FrameRefused) as refused:
        engine.evaluate(blank)
    assert refused.value.stage == "markers" and refused.value.reason.startswith("markers: ")
    assert refused.value.message == refused.value.error.message
    assert engine.frames == 0 and engine.pattern_check is None  # the next frame is checked
    with pytest.raises(DepthfixError) as direct:  # depthfix evaluate (and the batch's error.json) see the stage's own
        evaluate(blank, engine.bundle)
    assert type(direct.value) is type(refused.value.error) and direct.value.message == refused.value.message
