"""``depthfix live`` on recordings made at test time: the numbers, the outputs, lost markers, failures."""

import json
import math

import numpy as np
import pytest
from e2e_sim import distance_method_of
from live_recordings import render_frames, write_sequence

from depthfix import load_bundle
from depthfix.cli import main
from depthfix.evaluator import evaluate, load
from depthfix.live.loop import LiveOptions, run_live
from depthfix.sequence import read_sequence
from depthfix.sources.registry import open_recording

NOISY_REL = 0.005  # issue 11: each frame within 0.5 % of a full evaluation's rmse_mm
NOISE_FREE_REL = 0.001  # and 0.1 % on noise-free frames
COUNT_REL = 0.005  # points, inliers and expected pixels, as the RMSE
JSON_ATOL = 1e-9  # live.jsonl and summary.json round to 9 decimals, as result.json
NOISES = ["none", "none", "gaussian:0.5", "gaussian:0.5", "stereo", "stereo"]


@pytest.fixture(scope="module")
def bundle(vertical_cylinders_bundle):
    return load_bundle(vertical_cylinders_bundle)


@pytest.fixture(scope="module")
def steady(tmp_path_factory, bundle):
    """Six frames of a slowly drifting camera: two noise-free, two Gaussian 0.5 mm, two stereo."""
    folder = tmp_path_factory.mktemp("live") / "steady"
    return write_sequence(folder, bundle, render_frames(bundle, len(NOISES), noise=NOISES, drift_mm=0.2))


@pytest.fixture(scope="module")
def occluded(tmp_path_factory, bundle):
    """Eight noise-free frames; two stickers covered in frames 3 and 4, one in frame 5."""
    ids = [m.id for m in bundle.markers]
    hidden = {3: ids[:2], 4: ids[:2], 5: ids[2:3]}
    folder = tmp_path_factory.mktemp("live") / "occluded"
    return write_sequence(folder, bundle, render_frames(bundle, 8), hidden=hidden), hidden


def _lines(path):
    return [json.loads(x) for x in path.read_text(encoding="utf-8").splitlines()]


def _full(folder, bundle_dir, k):
    inputs = load(folder, bundle_dir, frame=k)
    return evaluate(inputs.capture, inputs.bundle)


def test_each_live_frame_equals_a_full_evaluation_of_the_recorded_frame(steady, bundle, vertical_cylinders_bundle,
                                                                        tmp_path, capsys):
    fulls = [_full(steady, vertical_cylinders_bundle, k) for k in range(len(NOISES))]
    method = distance_method_of(fulls[0], bundle)
    out, rec = tmp_path / "out", tmp_path / "rec"
    assert main(["live", str(steady), "--fixture", str(vertical_cylinders_bundle), "--out", str(out),
                 "--record", str(rec), "--distance", method]) == 0
    lines = _lines(out / "live.jsonl")
    assert [x["index"] for x in lines] == list(range(len(NOISES)))
    recorded = read_sequence(rec)
    assert len(recorded) == len(NOISES)
    for k, (line, full, noise) in enumerate(zip(lines, fulls, NOISES, strict=True)):
        rel = NOISE_FREE_REL if noise == "none" else NOISY_REL
        # the full evaluation of the --record copy is the full evaluation of the source frame: same bytes
        again = _full(rec, vertical_cylinders_bundle, k)
        assert again.totals["rmse_mm"] == full.totals["rmse_mm"]
        print(f"{noise}: live rmse {line['totals']['rmse_mm']:.6f}, full {full.totals['rmse_mm']:.6f}")
        assert line["status"] == "ok"
        np.testing.assert_allclose(line["totals"]["rmse_mm"], full.totals["rmse_mm"], rtol=rel)
        for key in ("points", "within_tolerance", "expected_pixels"):
            np.testing.assert_allclose(line["totals"][key], full.totals[key], rtol=COUNT_REL)
        for f, ff in zip(line["features"], full.metrics["features"], strict=True):
            assert f["label"] == ff["label"]
            np.testing.assert_allclose(f["rmse_mm"], ff["rmse_mm"], rtol=rel)
            np.testing.assert_allclose(f["bias_mm"], ff["bias_mm"], atol=rel * ff["rmse_mm"])
            np.testing.assert_allclose(f["density_px_per_mm2"], ff["density_px_per_mm2"], rtol=COUNT_REL)
        np.testing.assert_allclose(line["registration"]["rms_mm"], full.data["registration"]["rms_mm"], atol=1e-6)
        assert line["timestamp_s"] == pytest.approx(k / 30, abs=1e-9)
    # the recorded sequence holds the source's frames, bit for bit
    source = read_sequence(steady)
    for k in range(len(NOISES)):
        a, b = source.frame(k), recorded.frame(k)
        np.testing.assert_array_equal(np.nan_to_num(a.depth_mm, nan=-1), np.nan_to_num(b.depth_mm, nan=-1))
        np.testing.assert_array_equal(a.color, b.color)


def test_summary_holds_the_medians_of_the_lines_and_the_counts(steady, vertical_cylinders_bundle, tmp_path,
                                                               capsys):
    out = tmp_path / "out"
    assert main(["live", str(steady), "--fixture", str(vertical_cylinders_bundle), "--out", str(out),
                 "--frames", "4", "--window", "3"]) == 0
    lines = _lines(out / "live.jsonl")
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert len(lines) == 4 and summary["frames"] == 4 and summary["evaluated"] == 4
    assert summary["refused"] == 0 and summary["dropped"] == 0 and summary["ended"] == "--frames reached"
    assert summary["schema"] == "depthfix.live-summary/1" and summary["interrupted"] is False
    for key in ("rmse_mm", "bias_mm", "density_px_per_mm2"):
        np.testing.assert_allclose(summary["medians"][key]["median"],
                                   np.median([x["totals"][key] for x in lines]), atol=JSON_ATOL)
    np.testing.assert_allclose(summary["medians"]["fill_rate"]["median"], np.median([x["fill_rate"] for x in lines]),
                               atol=JSON_ATOL)
    label = lines[0]["features"][0]["label"]
    np.testing.assert_allclose(summary["features"][label]["rmse_mm"]["median"],
                               np.median([x["features"][0]["rmse_mm"] for x in lines]), atol=JSON_ATOL)
    assert summary["frames_per_s"] > 0 and summary["options"]["window"] == 3
    assert "farther than" in summary["pattern_check"]  # checked on the first frame, and passed
    # fill rate: pattern pixels with depth over pattern pixels; noise-free frames leave none empty
    assert lines[0]["fill_rate"] == 1.0 and lines[0]["totals"]["completeness"] > 0.99
    printed = capsys.readouterr().out
    assert "--frames reached: 4 frames" in printed and "wrote" in printed


def test_temporal_sigma_of_the_window_is_the_sequence_metric_of_those_frames(steady, bundle, tmp_path):
    """The live temporal noise over the last frames equals temporal_noise over the same frames' pattern pixels."""
    from depthfix.evaluator.metrology.temporal import temporal_noise

    seq = read_sequence(steady)
    with open_recording(steady) as source:
        frames = list(run_live(source, bundle, LiveOptions(window=3, temporal_every=2)))
    temporal = [f for f in frames if f.temporal is not None]
    assert [f.position for f in temporal] == [2, 3, 5]  # from the third frame (window full), then every second
    last = temporal[-1]
    uv = last.result.expected_uv
    stack = np.stack([seq.frame(k).depth_mm[uv[:, 1], uv[:, 0]] for k in (3, 4, 5)])[:, None, :]
    oracle = temporal_noise(stack)
    assert last.temporal.frames == 3 and last.temporal.pixels == len(uv)
    np.testing.assert_allclose(last.temporal.noise_median_mm, oracle.noise_median_mm, rtol=1e-12)
    # frames 3, 4 and 5 are Gaussian 0.5 mm (two) and stereo: a sigma of that order, not zero
    assert 0.05 < last.temporal.noise_median_mm < 1.0


def test_a_lost_marker_is_warned_the_frames_refused_and_tracking_recovers(occluded, vertical_cylinders_bundle,
                                                                          bundle, tmp_path, capsys):
    folder, hidden = occluded
    out = tmp_path / "out"
    assert main(["live", str(folder), "--fixture", str(vertical_cylinders_bundle), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    lines = _lines(out / "live.jsonl")
    status = [x["status"] for x in lines]
    assert status == ["ok", "ok", "ok", "refused", "refused", "ok", "ok", "ok"]
    for k in (3, 4):
        assert lines[k]["stage"] == "markers" and "marker" in lines[k]["reason"]
        assert sorted(lines[k]["lost_markers"]) == sorted(hidden[k])
    assert lines[5]["lost_markers"] == list(hidden[5])  # three markers: evaluated, the fourth reported lost
    assert lines[5]["registration"]["markers_missing"] == list(hidden[5])
    assert lines[6]["lost_markers"] == [] and lines[6]["full_frame_search"]  # found again by a whole-frame search
    assert not lines[7]["full_frame_search"]  # and tracked in windows after that
    assert lines[7]["totals"]["rmse_mm"] < 0.035  # noise-free again: the known answer
    warnings = [ln for ln in printed.splitlines() if ln.startswith("warning:")]
    ids = ", ".join(map(str, sorted(hidden[3])))
    assert f"warning: frame 4 (source frame 3): markers {ids} lost" in warnings  # the 4th frame taken
    assert any(w.startswith("warning: frame 4 (source frame 3) refused: markers:") for w in warnings)
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["refused"] == 2 and summary["refused_by_stage"] == {"markers": 2}
    assert sum(summary["refused_reasons"].values()) == 2 and summary["evaluated"] == 6


def test_a_truncated_recording_keeps_the_frames_before_it(steady, vertical_cylinders_bundle, tmp_path, capsys):
    import shutil

    cut = tmp_path / "cut"
    shutil.copytree(steady, cut)
    depth = cut / "frames" / "000004" / "depth.png"
    depth.write_bytes(depth.read_bytes()[:200])  # a copy interrupted in the middle of frame 4
    out, rec = tmp_path / "out", tmp_path / "rec"
    code = main(["live", str(cut), "--fixture", str(vertical_cylinders_bundle), "--out", str(out),
                 "--record", str(rec)])
    err = capsys.readouterr().err
    assert code == 2
    (first,) = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert "000004" in first and "after 4 frames" in first and str(out) in first
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["frames"] == 4 and summary["ended"] == "error" and "000004" in summary["error"]
    assert len(_lines(out / "live.jsonl")) == 4
    seq = read_sequence(rec)
    assert len(seq) == 4
    np.testing.assert_array_equal(seq.frame(3).color, read_sequence(steady).frame(3).color)


def test_a_truncated_bag_is_refused_at_once_and_nothing_is_written(steady, vertical_cylinders_bundle, tmp_path,
                                                                   capsys):
    from ros_recordings import write_bag

    seq = read_sequence(steady)
    frames = [seq.frame(k) for k in range(2)]
    colors = [f.color for f in frames]
    depths = [np.rint(np.nan_to_num(f.depth_mm, nan=0.0)).astype(np.uint16) for f in frames]
    (file,) = write_bag(tmp_path / "bag", colors, depths, seq.intrinsics, storage="mcap").glob("*.mcap")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(file.read_bytes()[: file.stat().st_size // 2])
    assert main(["live", str(cut), "--fixture", str(vertical_cylinders_bundle), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "truncated or corrupt" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(("args", "words"), [
    (["--window", "1"], ["--window", "2"]),
    (["--frames", "0"], ["--frames"]),
    (["--rerun-save", "x.txt"], [".rrd"]),
    (["--tolerance", "-1"], ["--tolerance"]),
])
def test_bad_options_are_one_error_line(steady, vertical_cylinders_bundle, tmp_path, capsys, args, words,
                                        monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["live", str(steady), "--fixture", str(vertical_cylinders_bundle), *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "Traceback" not in err
    assert all(w in err.splitlines()[0] + err for w in words)


def test_bad_sources_are_one_error_line(vertical_cylinders_bundle, tmp_path, capsys):
    assert main(["live", str(tmp_path / "nothing"), "--fixture", str(vertical_cylinders_bundle)]) == 2
    assert "not found" in capsys.readouterr().err
    pytest.importorskip("pyrealsense2")
    assert main(["live", "realsense:000000000000", "--fixture", str(vertical_cylinders_bundle)]) == 2
    err = capsys.readouterr().err
    assert "no RealSense camera" in err and err.count("\n") <= 3


def test_existing_outputs_are_refused_before_anything_runs(steady, vertical_cylinders_bundle, tmp_path, capsys):
    (tmp_path / "out").mkdir()
    assert main(["live", str(steady), "--fixture", str(vertical_cylinders_bundle), "--out", str(tmp_path / "out")]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["live", str(steady), "--fixture", str(vertical_cylinders_bundle),
                 "--record", str(steady / "frames")]) == 2
    assert "input" in capsys.readouterr().err


def test_the_wrong_bundle_is_refused_and_nothing_is_written(steady, horizontal_cylinders_bundle, tmp_path, capsys):
    """The same markers on another pattern: the pattern check of the first frame stops the run, as evaluate does."""
    out, rec = tmp_path / "out", tmp_path / "rec"
    assert main(["live", str(steady), "--fixture", str(horizontal_cylinders_bundle), "--out", str(out),
                 "--record", str(rec)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "horizontal-cylinders" in err and "Traceback" not in err
    assert not out.exists() and not rec.exists() and not list(tmp_path.glob(".*"))
    assert main(["live", str(steady), "--fixture", str(horizontal_cylinders_bundle), "--out", str(out),
                 "--frames", "2", "--allow-mismatch"]) == 0
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["evaluated"] == 2 and "farther than" in summary["pattern_check"]


def test_frames_per_s_counts_frames_after_the_first():
    from depthfix.live.loop import LiveRun

    run = LiveRun.__new__(LiveRun)
    run.taken = [10.0, 10.5, 11.0, 12.0]
    assert run.frames_per_s() == pytest.approx(3 / 2.0)
    assert run.frames_per_s(span_s=1.0) == pytest.approx(1.0)  # the last second: one frame after 11.0
    assert math.isclose(run.frames_per_s(span_s=1.5), 2 / 1.5)


@pytest.mark.slow
def test_the_summary_headline_is_a_sequence_results_headline(steady, vertical_cylinders_bundle, tmp_path):
    """Issue 17: live's summary totals are the median over its frames, as ``evaluate`` of the same sequence reads.

    Oracle: ``depthfix evaluate`` of the whole sequence (its own per-frame path); each live frame is within
    NOISY_REL of a full evaluation, so their medians are too.
    """
    out = tmp_path / "out"
    assert main(["live", str(steady), "--fixture", str(vertical_cylinders_bundle), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["evaluated"] == len(NOISES)
    full = evaluate(steady, vertical_cylinders_bundle)
    for key in ("rmse_mm", "bias_mm", "density_px_per_mm2"):
        assert summary["totals"][key] == summary["medians"][key]["median"]
    np.testing.assert_allclose(summary["totals"]["rmse_mm"], full.totals["rmse_mm"], rtol=NOISY_REL)
    np.testing.assert_allclose(summary["totals"]["density_px_per_mm2"], full.totals["density_px_per_mm2"],
                               rtol=COUNT_REL)


def test_sigma_appears_from_the_third_frame_on_a_recording_shorter_than_the_window(steady, bundle):
    """Issue 20: at frame 22 the terminal said 'over the last 0 of a 10-frame window'; now sigma is computed at 3
    and 6 frames (the window of 30 never fills), each over the frames taken so far, and the lines say so."""
    from depthfix.evaluator.metrology.temporal import temporal_noise
    from depthfix.live.terminal import format_block, format_summary

    seq = read_sequence(steady)
    with open_recording(steady) as source:
        run = run_live(source, bundle, LiveOptions())  # window 30, six frames
        blocks, temporal, rects = [], [], []
        for f in run:
            blocks.append(format_block(run))
            temporal.append(f.temporal)
            rects.append((f.result.expected_uv.min(axis=0), f.result.expected_uv.max(axis=0)))
    assert [k for k, t in enumerate(temporal) if t is not None] == [2, 5]
    assert [temporal[k].frames for k in (2, 5)] == [3, 6]
    uv = run.last.result.expected_uv
    rows = []  # each frame holds its own pattern's rectangle (the camera drifts): no data outside it
    for k, (lo, hi) in enumerate(rects):
        d = seq.frame(k).depth_mm[uv[:, 1], uv[:, 0]]
        rows.append(np.where(np.all((uv >= lo) & (uv <= hi), axis=1), d, np.nan))
    oracle = temporal_noise(np.stack(rows)[:, None, :])
    np.testing.assert_allclose(temporal[5].noise_median_mm, oracle.noise_median_mm, rtol=1e-12)
    assert len(uv) == temporal[5].pixels
    sigma_lines = [next(x for x in b if x.startswith("temporal sigma")) for b in blocks]
    assert sigma_lines[1] == "temporal sigma: from 3 evaluated frames on (2 so far; window 30 frames)"
    assert sigma_lines[2].startswith(f"temporal sigma {temporal[2].noise_median_mm:.3f} mm over 3 frames ending at "
                                     "frame 3 (window 30 frames;")
    assert "over 6 frames ending at frame 6" in sigma_lines[5]
    assert run.summary.temporal["frames"] == 6
    assert any("over the last 6 frames" in x for x in format_summary(run.summary))


def test_the_header_and_the_counter_name_the_same_frame(steady, bundle):
    """Issue 20: the header said 'frame 22' (the source's number) while the counter said 21 (frames taken)."""
    import re

    from depthfix.live.terminal import format_block

    with open_recording(steady) as source:
        run = run_live(source, bundle, LiveOptions(frames=4))
        for k, _ in enumerate(run):
            head, *rest = format_block(run)
            counter = next(x for x in rest if x.startswith("frames taken"))
            assert re.search(r", frame (\d+) \(source frame (\d+)", head).groups() == (str(k + 1), str(k))
            assert counter.startswith(f"frames taken {k + 1}: evaluated {k + 1},")
