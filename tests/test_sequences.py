"""Whole sequences through depthfix evaluate: temporal noise, the temporal-median frame, failed frames, motion."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy import stats

from depthfix.bundle import load_bundle
from depthfix.capture import read_capture
from depthfix.cli import main
from depthfix.errors import DepthfixError
from depthfix.evaluator import evaluate
from depthfix.evaluator.metrology.temporal import median_sd_factor
from depthfix.images import read_image_file
from depthfix.sequence import read_sequence

ACCEPT_MM = 0.05  # issue 10: 10 frames of independent Gaussian sigma = 1 mm give noise_median_mm 1.00 +- 0.05
PREDICTED_MM = 0.015  # against the chi-square prediction: about 4 standard errors of a median over 6 000 pixels
ONE_FRAME_REL = 0.01  # one frame's backplate plane-fit RMS against sigma cos(theta), trimmed (measured 0.02 %)
MEDIAN_FRAME_REL = 0.02  # the median frame's against one frame's x the sd of a median of 10 (measured 0.5 %)
RMSE_RATIO_REL = 0.05  # the same ratio on the pattern's RMSE, where curved faces bend it (measured 1.2 %)
SIGMA_MM = 1.0
FRAMES = 10
SINGLE_FRAMES = (0, 4, 9)  # frames of the 10-frame sequence evaluated alone, the oracle of the headline
README_HEADLINE_MM = 0.282  # the README: half-D415, 350 mm, stereo noise: headline rmse_mm at 10 and 50 frames
README_SYSTEMATIC_MM = (0.109, 0.065)  # the README: its temporal-median frame's at 10 and 50 frames
SYSTEMATIC_MARGIN_MM = 0.01  # about a tenth of the 10-frame figure, itself a median over noisy frames
STACK_MB = 0.30  # evaluator/sequences.py and Limits: a D415 at 610 mm keeps 0.30 MB a frame (5 B a pixel)
STACK_MARGIN_MB = 0.01  # three pixel rows or columns of the 320 x 188 rectangle


def _data(result_dir: Path) -> dict:
    return json.loads((result_dir / "result.json").read_text(encoding="utf-8"))


def _cos(seq: Path, bundle_dir: Path, region: str) -> np.ndarray:
    """cos of the angle off the optical axis of each pixel of the pattern (or of a DQT region), under the truth.

    Noise along the ray of sigma is sigma cos(theta) in z, and as much across a plane facing the camera.
    """
    from depthfix.evaluator.metrology.dqt import dqt_regions
    from depthfix.raycast import render_depth

    bundle = load_bundle(bundle_dir)
    cap = read_capture(seq, frame=0)
    pose = cap.truth.pose
    if region == "pattern":
        face = render_depth(bundle.reference, cap.intrinsics, pose)[1]
        mask = (face >= 0) & np.isin(bundle.face_labels[np.maximum(face, 0)], bundle.feature_face_labels)
    else:
        mask = next(r.mask for r in dqt_regions(bundle, pose, cap.intrinsics) if r.name == region)
    vv, uu = np.nonzero(mask)
    return 1.0 / np.linalg.norm(cap.intrinsics.rays(np.column_stack((uu, vv)).astype(float)), axis=1)


@pytest.mark.slow
def test_ten_frames_of_one_mm_gaussian_noise_give_one_mm(gaussian_sequence, vertical_cylinders_bundle):
    seq, out = gaussian_sequence
    data = _data(out)
    t = data["metrics"]["temporal"]
    # noise along the ray: sigma per pixel in z is sigma cos(theta) (the median over the pattern: 0.998);
    # depth quantised to 0.1 mm adds 0.1 / sqrt(12) in quadrature
    sigma_z = SIGMA_MM * float(np.median(_cos(seq, vertical_cylinders_bundle, "pattern")))
    predicted = math.hypot(sigma_z, 0.1 / math.sqrt(12.0)) * median_sd_factor(FRAMES)
    print(f"noise_median_mm {t['noise_median_mm']:.4f} over {t['pixels_measured']} pixels; predicted "
          f"{predicted:.4f} (ddof = 1 median bias {median_sd_factor(FRAMES):.4f}); acceptance 1.00 +- {ACCEPT_MM}")
    assert t["frames"] == FRAMES and t["valid_fraction"] == 1.0 and t["pixels_measured"] > 5000
    np.testing.assert_allclose(t["noise_median_mm"], SIGMA_MM, atol=ACCEPT_MM)
    np.testing.assert_allclose(t["noise_median_mm"], predicted, atol=PREDICTED_MM)
    # the DQT's relative form: sigma over the median depth of each pixel, x 100 (ddof = 0)
    z = data["metrics"]["dqt"]["backplate"]["distance_mm"]
    assert 0.5 * 100 * SIGMA_MM / z < t["noise_relative_pct"] < 1.5 * 100 * SIGMA_MM / z
    assert data["sequence"]["evaluated"] == FRAMES and data["sequence"]["failed"] == []


@pytest.mark.slow
def test_the_median_frame_separates_temporal_noise_from_the_rest(gaussian_sequence, vertical_cylinders_bundle, rng):
    """Per frame the backplate's plane-fit RMS is the noise; in the median frame, the noise of a median of 10."""
    seq, out = gaussian_sequence
    data = _data(out)
    per_frame = data["metrics"]["per_frame"]
    one = per_frame["dqt"]["backplate"]["plane_fit_rms_mm"]["median"]
    median_frame = data["metrics"]["systematic"]["dqt"]["backplate"]["plane_fit_rms_mm"]
    c = stats.norm.ppf(0.995)  # the DQT trims 0.5 % at each end: a trimmed Gaussian
    trim = math.sqrt(1.0 - 2.0 * c * stats.norm.pdf(c) / (2.0 * stats.norm.cdf(c) - 1.0))
    median_sd = float(np.median(rng.normal(size=(200_000, FRAMES)), axis=1).std())  # sd of a median of 10
    sigma = SIGMA_MM * math.sqrt(float(np.mean(_cos(seq, vertical_cylinders_bundle, "backplate") ** 2)))
    print(f"backplate plane-fit RMS: one frame {one:.4f} mm (predicted {sigma * trim:.4f}), median frame "
          f"{median_frame:.4f} (predicted {one * median_sd:.4f}, median of {FRAMES} sd {median_sd:.4f}); "
          f"rmse_mm per frame {per_frame['totals']['rmse_mm']['median']:.4f}, median frame "
          f"{data['metrics']['systematic']['totals']['rmse_mm']:.4f}")
    np.testing.assert_allclose(one, sigma * trim, rtol=ONE_FRAME_REL)
    np.testing.assert_allclose(median_frame, one * median_sd, rtol=MEDIAN_FRAME_REL)
    # the systematic (the median frame's) RMSE is the same fraction of the per-frame RMSE
    np.testing.assert_allclose(data["metrics"]["systematic"]["totals"]["rmse_mm"],
                               per_frame["totals"]["rmse_mm"]["median"] * median_sd, rtol=RMSE_RATIO_REL)
    s = per_frame["totals"]["rmse_mm"]
    assert s["p5"] <= s["median"] <= s["p95"] and s["frames"] == FRAMES
    assert [e["index"] for e in data["sequence"]["series"]] == list(range(FRAMES))
    assert data["sequence"]["headline"].startswith("what one frame gives")


@pytest.mark.slow
def test_the_sigma_map_is_each_pixels_standard_deviation(gaussian_sequence):
    seq, out = gaussian_sequence
    data = _data(out)
    u0, v0, u1, v1 = data["sequence"]["sigma_map"]["rect_px"]
    assert data["sequence"]["sigma_map"]["file"] == "temporal_sigma_um.png"
    got = cv2.imread(str(out / "temporal_sigma_um.png"), cv2.IMREAD_UNCHANGED)  # a third-party decoder
    assert got.dtype == np.uint16 and got.shape == (v1 - v0, u1 - u0)
    picture = cv2.imread(str(out / "temporal_sigma.png"), cv2.IMREAD_UNCHANGED)  # the picture: 8-bit colour
    assert picture.dtype == np.uint8 and picture.ndim == 3
    scale = json.loads((seq / "intrinsics.json").read_text(encoding="utf-8"))["depth_scale"] * 1000.0
    stack = np.stack([read_image_file(seq / "frames" / f"{k:06d}" / "depth.png", depth=16) for k in range(FRAMES)])
    stack = stack[:, v0:v1, u0:u1].astype(float) * scale
    valid = (stack > 0).all(axis=0)
    expected_um = np.rint(stack.std(axis=0, ddof=1) * 1000.0)
    assert valid.mean() > 0.5
    np.testing.assert_array_equal(got[valid], expected_um[valid])
    assert (got[~valid] == data["sequence"]["sigma_map"]["no_value"]).all()


@pytest.mark.slow
def test_a_sequence_headline_is_what_one_frame_gives(vertical_cylinders_bundle, tmp_path):
    """Issue 17: 10 and 50 frames of stereo noise read alike, at a single frame's level, not the median frame's.

    Oracle: frames evaluated one at a time (``--frame K``, the single-frame path). On the old semantics
    (the temporal-median frame as headline) 10 frames read about twice 50 frames' RMSE and half a frame's.
    """
    from conftest import HALF_D415

    camera = tmp_path / "half-d415.json"
    camera.write_text(json.dumps(HALF_D415), encoding="utf-8")
    seq50 = tmp_path / "seq50"
    assert main(["simulate", str(vertical_cylinders_bundle), "--out", str(seq50), "--camera", str(camera),
                 "--distance", "350", "--sequence", "50", "--noise", "stereo", "--seed", "0"]) == 0
    first = read_sequence(seq50)  # its first 10 frames, bit for bit, are the 10-frame sequence
    _sequence(tmp_path / "seq10", [(first.frame(k).color, read_image_file(seq50 / "frames" / first.names[k] /
                                                                          "depth.png", depth=16), first.frame(k).truth)
                                   for k in range(10)], first.intrinsics)
    out = {}
    for n in (10, 50):
        assert main(["evaluate", str(tmp_path / f"seq{n}"), "--fixture", str(vertical_cylinders_bundle), "--out",
                     str(tmp_path / f"r{n}")]) == 0
        out[n] = _data(tmp_path / f"r{n}")
    singles, fits = [], []
    for k in SINGLE_FRAMES:
        r = evaluate(read_capture(tmp_path / "seq10", frame=k), load_bundle(vertical_cylinders_bundle))
        singles.append(r.totals["rmse_mm"])
        fits.append(r.metrics["features"][-1]["fit"]["size_error_mm"])
    series = [f["rmse_mm"] for f in out[50]["sequence"]["series"]]
    spread = float(np.percentile(series, 95) - np.percentile(series, 5))  # the margin: the frames' own spread
    h10, h50 = (out[n]["metrics"]["totals"]["rmse_mm"] for n in (10, 50))
    s10, s50 = (out[n]["metrics"]["systematic"]["totals"]["rmse_mm"] for n in (10, 50))
    print(f"headline rmse_mm {h10:.4f} (10 frames), {h50:.4f} (50); single frames {np.round(singles, 4)}; "
          f"frames' p5-p95 spread {spread:.4f}; systematic {s10:.4f} (10), {s50:.4f} (50)")
    assert abs(h10 - h50) <= spread
    assert abs(h10 - float(np.median(singles))) <= spread and abs(h50 - float(np.median(singles))) <= spread
    assert s50 < s10 < h10 - 3 * spread  # the temporal-median frame's error falls with frames: not the headline
    np.testing.assert_allclose([h10, h50], README_HEADLINE_MM, atol=spread)
    np.testing.assert_allclose([s10, s50], README_SYSTEMATIC_MM, atol=SYSTEMATIC_MARGIN_MM)
    for n in (10, 50):
        feats = out[n]["metrics"]["features"]
        pf = {f["label"]: f for f in out[n]["metrics"]["per_frame"]["features"]}
        assert [f["label"] for f in feats] == list(pf) and all(f["rmse_mm"] == pf[f["label"]]["rmse_mm"]["median"]
                                                               for f in feats)
    # each frame's fit too: the largest cylinder's size error reads as single frames' does
    pf_fit = out[10]["metrics"]["per_frame"]["features"][-1]["fit"]["size_error_mm"]
    fit_spread = pf_fit["p95"] - pf_fit["p5"]
    head_fit = out[10]["metrics"]["features"][-1]["fit"]["size_error_mm"]
    print(f"largest cylinder size_error_mm: headline {head_fit:.4f}, single frames {np.round(fits, 4)}, "
          f"spread {fit_spread:.4f}, temporal-median frame "
          f"{out[10]['metrics']['systematic']['features'][-1]['fit']['size_error_mm']:.4f}")
    assert abs(head_fit - float(np.median(fits))) <= fit_spread
    assert out[50]["schema"] == "depthfix.result/3"
    dev = out[50]["device"]  # the simulator's capture.json names the preset
    assert dev["name"] == "simulated half-D415" and out[50]["settings"]["resolution"] == "640x360"


def _sequence(folder: Path, frames: list[tuple[np.ndarray, np.ndarray, object]], intrinsics) -> Path:
    from depthfix.sequence import CaptureInfo, Frame, SequenceWriter

    folder.mkdir()
    w = SequenceWriter(folder, intrinsics, CaptureInfo(source={"kind": "test"}))
    for i, (color, raw, truth) in enumerate(frames):
        w.add(Frame(color, raw, timestamp_s=i / 30, truth=truth))
    w.close()
    return folder


def test_a_frame_that_fails_is_counted_noted_and_left_out(capture_dir, vertical_cylinders_bundle, tmp_path):
    cap_dir = capture_dir("vertical-cylinders")
    cap = read_capture(cap_dir)
    raw = read_image_file(cap_dir / "depth.png", depth=16)
    blank = np.full_like(cap.color, 128)  # no marker to detect
    seq = _sequence(tmp_path / "seq", [(cap.color, raw, cap.truth), (blank, raw, cap.truth),
                                       (cap.color, raw, cap.truth)], cap.intrinsics)
    single = evaluate(cap_dir, vertical_cylinders_bundle)
    data = evaluate(seq, vertical_cylinders_bundle).data
    assert data["sequence"]["evaluated"] == 2 and [f["frame"] for f in data["sequence"]["failed"]] == ["000001"]
    assert "markers" in data["sequence"]["failed"][0]["error"]
    assert any(n.startswith("1 of 3 frames failed and are left out of every figure: frame 000001:")
               for n in data["notes"])
    assert data["metrics"]["per_frame"]["totals"]["rmse_mm"]["frames"] == 2
    assert data["metrics"]["temporal"]["frames"] == 2
    assert data["sequence"]["series"][1] == {"index": 1, "frame": "000001", "timestamp_s": round(1 / 30, 9),
                                             "status": "failed", "error": data["sequence"]["failed"][0]["error"]}
    np.testing.assert_allclose(data["metrics"]["totals"]["rmse_mm"], single.totals["rmse_mm"], rtol=1e-12)
    # every frame failing is an error, naming the frames
    none = _sequence(tmp_path / "none", [(blank, raw, cap.truth)] * 2, cap.intrinsics)
    with pytest.raises(DepthfixError, match="no frame of the 2-frame sequence") as err:
        evaluate(none, vertical_cylinders_bundle)
    assert [p.split(":")[0] for p in err.value.problems] == ["frame 000000", "frame 000001"]


def test_every_frame_failing_is_one_error_line(capture_dir, vertical_cylinders_bundle, tmp_path, capsys):
    cap = read_capture(capture_dir("vertical-cylinders"))
    raw = read_image_file(capture_dir("vertical-cylinders") / "depth.png", depth=16)
    none = _sequence(tmp_path / "none", [(np.zeros_like(cap.color), raw, None)] * 2, cap.intrinsics)
    assert main(["evaluate", str(none), "--fixture", str(vertical_cylinders_bundle), "--out",
                 str(tmp_path / "out"), "--quiet"]) == 2  # --quiet: the error alone, without the progress lines
    err = capsys.readouterr().err
    assert err.startswith("error: no frame of the 2-frame sequence") and "Traceback" not in err
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_a_fixture_that_moves_during_the_sequence_is_noted(vertical_cylinders_bundle, tmp_path):
    from depthfix.capture import depth_to_mm
    from depthfix.simulator.pipeline import render_capture

    bundle = load_bundle(vertical_cylinders_bundle)
    still = render_capture(bundle, noise="none", seed=1)
    moved = render_capture(bundle, noise="none", seed=1, shift_mm=(2.0, 0.0))
    units = 1.0 / (still.intrinsics.depth_scale * 1000.0)

    def raw(c):
        return np.rint(np.nan_to_num(c.depth_mm) * units).astype(np.uint16)

    seq = _sequence(tmp_path / "seq", [(still.color, raw(still), still.truth)] * 2
                    + [(moved.color, raw(moved), moved.truth)], still.intrinsics)
    assert np.isfinite(depth_to_mm(raw(still), still.intrinsics.depth_scale)).any()
    data = evaluate(seq, bundle).data
    motion = [f["motion_mm"] for f in data["sequence"]["series"]]
    print(f"motion per frame {motion}")
    np.testing.assert_allclose(motion, [0.0, 0.0, 2.0], atol=0.02)  # the median frame is the still one
    np.testing.assert_allclose(data["sequence"]["max_motion_mm"], 2.0, atol=0.02)
    assert any("the fixture or the camera may have moved" in n for n in data["notes"])


@pytest.mark.slow
def test_verdicts_judge_the_headline_not_the_temporal_median_frame(gaussian_sequence, vertical_cylinders_bundle,
                                                                    tmp_path, capsys):
    """Issue 17: a limit between the systematic and the per-frame RMSE fails, in ``evaluate`` and in ``report``."""
    import re

    from depthfix.campaign.report import ReportOptions, write_report

    seq, out = gaussian_sequence
    data = _data(out)
    headline, systematic = data["metrics"]["totals"]["rmse_mm"], data["metrics"]["systematic"]["totals"]["rmse_mm"]
    assert systematic < headline / 2  # 10 frames of 1 mm noise: the median frame keeps about a third of it
    limit = (headline + systematic) / 2  # the old headline passed it
    page = write_report(out, tmp_path / "report.html", ReportOptions(max_rmse_mm=limit)).read_text(encoding="utf-8")
    assert re.search(r'id="verdict">verdict: <span class="fail">fail</span>', page)
    assert main(["evaluate", str(seq), "--fixture", str(vertical_cylinders_bundle), "--max-rmse", f"{limit}"]) == 1
    assert f"verdict: fail: rmse_mm {headline:.4g} mm > {limit:g} mm" in capsys.readouterr().out


def test_frames_are_read_ahead_in_order_and_an_unreadable_one_is_charged_to_it(capture_dir, vertical_cylinders_bundle,
                                                                              tmp_path):
    from depthfix.evaluator.options import EvaluateOptions
    from depthfix.evaluator.references.loading import load_references
    from depthfix.evaluator.sequences import evaluate_sequence

    cap_dir = capture_dir("vertical-cylinders")
    cap = read_capture(cap_dir)
    raw = read_image_file(cap_dir / "depth.png", depth=16)
    folder = _sequence(tmp_path / "seq", [(cap.color, raw, cap.truth)] * 4, cap.intrinsics)
    (folder / "frames" / "000002" / "color.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    bundle = load_bundle(vertical_cylinders_bundle)
    options = EvaluateOptions()
    calls = []
    result = evaluate_sequence(read_sequence(folder), bundle, load_references(bundle, options), options, {},
                               progress=lambda step: calls.append((step.done, step.total)))
    data = result.to_json()
    assert calls == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert [f["frame"] for f in data["sequence"]["failed"]] == ["000002"]
    assert "color.png" in data["sequence"]["failed"][0]["error"]
    assert [s["status"] for s in data["sequence"]["series"]] == ["ok", "ok", "failed", "ok"]
    from depthfix.evaluator.framestack import stack_bytes_per_frame

    per_frame = stack_bytes_per_frame(tuple(data["sequence"]["kept_rect_px"]), cap.color)
    np.testing.assert_allclose(per_frame / 1e6, STACK_MB, atol=STACK_MARGIN_MB)
    # each frame evaluated reads as the same capture evaluated alone
    single = evaluate(cap_dir, vertical_cylinders_bundle)
    for s in data["sequence"]["series"]:
        if s["status"] == "ok":
            np.testing.assert_allclose(s["rmse_mm"], single.totals["rmse_mm"], rtol=1e-12)


def test_the_frames_figures_measured_in_a_forked_child_are_those_of_one_process(gaussian_sequence,
                                                                                 vertical_cylinders_bundle,
                                                                                 monkeypatch):
    """The second half of the frames' DQT and absolute figures comes from a forked child: the same numbers, exactly."""
    import depthfix.evaluator.frameplanes as frameplanes
    from depthfix.forkhalf import fork_half

    seq, _ = gaussian_sequence
    bundle = load_bundle(vertical_cylinders_bundle)
    forked = []

    def every_time(fn, items, **kw):
        half = fork_half(fn, items, min_items=2)
        forked.append(half.forked_items)
        return half

    monkeypatch.setattr(frameplanes, "fork_half", every_time)
    two = evaluate(seq, bundle).sequence.frames
    monkeypatch.setattr(frameplanes, "fork_half", lambda fn, items, **kw: fork_half(fn, items, min_items=10**9))
    one = evaluate(seq, bundle).sequence.frames
    assert forked == [FRAMES // 2]
    assert [f.metrics for f in two] == [f.metrics for f in one]
    assert all(set(f.metrics) >= {"dqt", "absolute"} and f.metrics["absolute"]["bias_mm"] is not None for f in one)


def _evaluate_frames_split(seq: Path, bundle, monkeypatch, *, child: bool, kill_child_at: int | None = None):
    """``evaluate(seq)`` with the frames after the first shared with a forked child (or all here).

    Returns the result, what was forked, the progress steps and the names of the threads this process ran
    while it evaluated its frames. ``kill_child_at``: the child kills itself as it starts its frame of this
    rank (0-based), and this process waits, frame by frame, until the child has taken that many and one more.
    """
    import os
    import signal
    import threading
    import time

    import depthfix.evaluator.frameloop as frameloop
    from depthfix.claims import Claims
    from depthfix.forkhalf import fork_half

    monkeypatch.setattr(frameloop, "DEFAULT_MIN_ITEMS", 2 if child else 10**9)
    parent, forked, made, threads, started = os.getpid(), [], [], set(), [0]
    real_evaluate_one = frameloop._evaluate_one

    class SeenClaims(Claims):
        def __init__(self, count):
            super().__init__(count)
            made.append(self)

    def evaluate_one(k, *args):
        if os.getpid() != parent:
            if started[0] == kill_child_at:
                os.kill(os.getpid(), signal.SIGKILL)  # a crash in the child, once it has done a frame
            started[0] += 1
        else:
            threads.update(t.name for t in threading.enumerate())
            deadline = time.monotonic() + 60.0  # only a guard: the child takes a frame in well under a second
            while (kill_child_at is not None and made and len(made[0].taken_by(1)) <= kill_child_at
                   and time.monotonic() < deadline):
                time.sleep(0.01)
        return real_evaluate_one(k, *args)

    def spy(fn, items, **kw):
        half = fork_half(fn, items, **kw)
        forked.append(half)
        return half

    monkeypatch.setattr(frameloop, "_evaluate_one", evaluate_one)
    monkeypatch.setattr(frameloop, "fork_half", spy)
    monkeypatch.setattr(frameloop, "Claims", SeenClaims)
    steps = []
    result = evaluate(seq, bundle, progress=lambda step: steps.append(step.done))
    return result, forked, steps, threads


def test_the_frames_evaluated_in_a_forked_child_give_the_bytes_of_one_process(gaussian_sequence,
                                                                               vertical_cylinders_bundle, tmp_path,
                                                                               monkeypatch):
    """Frame 0 first, alone, then 1-9 shared with a child: the same result, a failed frame among them."""
    import shutil

    seq = tmp_path / "seq"
    shutil.copytree(gaussian_sequence[0], seq)
    first = seq / "frames" / "000000" / "color.png"  # no marker in the first frame: frame 1 sets the rectangle
    first.write_bytes(cv2.imencode(".png", np.full_like(read_image_file(first), 128))[1].tobytes())
    (seq / "frames" / "000007" / "color.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    bundle = load_bundle(vertical_cylinders_bundle)
    one, none_forked, one_steps, one_threads = _evaluate_frames_split(seq, bundle, monkeypatch, child=False)
    two, forked, two_steps, two_threads = _evaluate_frames_split(seq, bundle, monkeypatch, child=True)
    assert not none_forked and len(forked) == 1 and forked[0].forked_items == 1 and forked[0].repaired is None
    a, b = one.to_json(), two.to_json()
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    assert [f["frame"] for f in b["sequence"]["failed"]] == ["000000", "000007"]
    assert len(two.sequence.evaluated) == FRAMES - 2
    # the bar counts every frame, the child's as they are done, and ends at all of them
    assert two_steps == sorted(two_steps) and two_steps[-1] == FRAMES and one_steps == list(range(1, FRAMES + 1))
    # alone, the frames are decoded ahead in a thread; beside a child, each process reads in line
    assert "depthfix-read-ahead_0" in one_threads
    assert not any(name.startswith(("depthfix-read-ahead", "depthfix-decode")) for name in two_threads)
    # a child that dies (SIGKILL as it starts its second frame, once it has written its first into the
    # stack) has the frames it took evaluated here: the same bytes again
    crashed, forked, _, _ = _evaluate_frames_split(seq, bundle, monkeypatch, child=True, kill_child_at=1)
    assert forked[0].repaired is not None and "ended before" in forked[0].repaired
    assert json.dumps(crashed.to_json(), sort_keys=True) == json.dumps(a, sort_keys=True)


def test_a_fork_that_fails_leaves_every_frame_to_this_process_decoded_ahead(gaussian_sequence,
                                                                             vertical_cylinders_bundle, monkeypatch):
    """Oracle: the sequence evaluated with no child at all. A fork that fails (``OSError``) must give its bytes,
    with the frames decoded ahead in a thread, since this process then has the second core to itself."""
    import os
    import threading

    import depthfix.evaluator.frameloop as frameloop

    bundle = load_bundle(vertical_cylinders_bundle)
    monkeypatch.setattr(frameloop, "DEFAULT_MIN_ITEMS", 10**9)
    alone = evaluate(gaussian_sequence[0], bundle).to_json()
    monkeypatch.setattr(frameloop, "DEFAULT_MIN_ITEMS", 2)

    def no_fork():
        raise OSError("fork refused")

    threads: set[str] = set()
    real_evaluate_one = frameloop._evaluate_one

    def evaluate_one(k, *args):
        threads.update(t.name for t in threading.enumerate())
        return real_evaluate_one(k, *args)

    monkeypatch.setattr(os, "fork", no_fork)
    monkeypatch.setattr(frameloop, "_evaluate_one", evaluate_one)
    refused = evaluate(gaussian_sequence[0], bundle).to_json()
    assert json.dumps(refused, sort_keys=True) == json.dumps(alone, sort_keys=True)
    assert "depthfix-read-ahead_0" in threads


def test_each_frame_of_a_sequence_reads_as_the_frame_evaluated_alone(gaussian_sequence, vertical_cylinders_bundle):
    """Oracle: ``evaluate(read_capture(seq, frame=k))``, the single-frame path, whose depth is converted whole.

    A sequence's frames are evaluated from their 16-bit depth, converted only where the shape stages read
    it (``Sequence.raw_frame``); each frame's series entry must be the single frame's figures exactly.
    """
    seq, out = gaussian_sequence
    series = _data(out)["sequence"]["series"]
    bundle = load_bundle(vertical_cylinders_bundle)
    for k in (0, 4, 9):
        alone = evaluate(read_capture(seq, frame=k), bundle)
        entry = series[k]
        for key in ("rmse_mm", "bias_mm", "std_mm", "density_px_per_mm2", "completeness", "points"):
            assert entry[key] == alone.totals[key], (k, key)
        assert entry["registration_rms_mm"] == alone.registration_json()["rms_mm"]  # both rounded as result.json
