"""``depthfix live --metrology``: each line's metrology figures are ``depthfix evaluate``'s of the recorded frame.

The oracle is the single-frame evaluation (``depthfix evaluate --frame K``) of
each frame of the recording, read back from its files: live gets the same
figures through the same engine from the raw frame it was handed.
"""

import json
import math
import statistics

import pytest
from live_recordings import render_frames, write_sequence

from depthfix import load_bundle
from depthfix.cli import main
from depthfix.evaluator import evaluate, load
from depthfix.evaluator.headline import metrology_figures

FRAMES = 3
# Frame 0 is searched whole in both, so live's figures are evaluate's to the last of the 9 digits both write. A
# tracked frame's marker corners equal the full search's to 1e-5 px (depthfix.evaluator.tracking); at 0.3 deg of
# PnP pose per 0.1 px of corner error that is 3e-5 deg, 3e-4 mm at 600 mm: well inside 1e-3 (mm, %, px).
TRACKED_ATOL = 1e-3
JSON_ATOL = 1e-9  # live.jsonl and summary.json round to 9 decimals


@pytest.fixture(scope="module")
def recording(tmp_path_factory, vertical_cylinders_bundle):
    bundle = load_bundle(vertical_cylinders_bundle)
    folder = tmp_path_factory.mktemp("livemet") / "rec"
    return write_sequence(folder, bundle, render_frames(bundle, FRAMES, noise="stereo", drift_mm=0.2))


def _lines(path):
    return [json.loads(x) for x in path.read_text(encoding="utf-8").splitlines()]


def _close(a, b, atol):
    if a is None or b is None:
        return a is b
    return math.isclose(a, b, rel_tol=0.0, abs_tol=atol)


def _assert_evaluates_metrology(lines, recording, bundle_dir):
    """Each line's metrology figures against ``depthfix evaluate`` of its recorded frame."""
    assert [x["status"] for x in lines] == ["ok"] * FRAMES
    for k, line in enumerate(lines):
        full = evaluate(load(recording, bundle_dir, frame=k)).metrics
        assert full["absolute"]["bias_mm"] is not None and full["dqt"]["backplate"]["plane_fit_rms_mm"] is not None
        ours, ours_features = metrology_figures(line)
        theirs, their_features = metrology_figures(full)
        assert sorted(ours) == sorted(theirs) and sorted(ours_features) == sorted(their_features)
        assert any(key.startswith("fit.") for key in their_features[full["features"][0]["label"]])
        if line["full_frame_search"]:  # searched whole, as evaluate searches: the same figures
            assert line["absolute"] == full["absolute"] and line["dqt"] == full["dqt"]
            assert [f["fit"] for f in line["features"]] == [f["fit"] for f in full["features"]]
            assert line["spacing"] == full["spacing"] and line["resolved"] == full["resolved"]
        wrong = {key: (ours[key], theirs[key]) for key in theirs if not _close(ours[key], theirs[key], TRACKED_ATOL)}
        wrong.update({f"{lab}.{key}": (ours_features[lab][key], v) for lab, row in their_features.items()
                      for key, v in row.items() if not _close(ours_features[lab][key], v, TRACKED_ATOL)})
        assert not wrong, f"frame {k}: live (first) and evaluate differ: {wrong}"


def test_live_metrology_equals_evaluate_of_each_recorded_frame(recording, vertical_cylinders_bundle, tmp_path):
    out = tmp_path / "out"
    assert main(["live", str(recording), "--fixture", str(vertical_cylinders_bundle), "--out", str(out),
                 "--metrology", "--workers", "1"]) == 0
    lines = _lines(out / "live.jsonl")
    assert [x["full_frame_search"] for x in lines] == [True] + [False] * (FRAMES - 1)  # then tracked
    _assert_evaluates_metrology(lines, recording, vertical_cylinders_bundle)
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["options"]["metrology"] is True
    for key in ("absolute.bias_mm", "absolute.z_accuracy_pct", "dqt.backplate.plane_fit_rms_mm"):
        median = statistics.median(metrology_figures(x)[0][key] for x in lines)
        assert math.isclose(summary["medians"][key]["median"], median, abs_tol=JSON_ATOL)
        assert summary["totals"][key] == summary["medians"][key]["median"]
    label = lines[0]["features"][0]["label"]
    median = statistics.median(x["features"][0]["fit"]["size_error_mm"] for x in lines)
    assert math.isclose(summary["features"][label]["fit.size_error_mm"]["median"], median, abs_tol=JSON_ATOL)


def test_without_metrology_a_line_has_the_shape_metrics_alone(recording, vertical_cylinders_bundle, tmp_path):
    out = tmp_path / "out"
    assert main(["live", str(recording), "--fixture", str(vertical_cylinders_bundle), "--out", str(out),
                 "--frames", "1", "--workers", "1"]) == 0
    (line,) = _lines(out / "live.jsonl")
    full = evaluate(load(recording, vertical_cylinders_bundle, frame=0)).metrics
    assert line["totals"] == full["totals"]  # frame 0: searched whole, the same shape metrics
    assert not {"absolute", "dqt", "spacing", "resolved"} & set(line)
    assert all("fit" not in f for f in line["features"])
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["options"]["metrology"] is False and not any(k.startswith("absolute.") for k in summary["medians"])


@pytest.mark.slow
def test_two_workers_send_back_the_metrology_of_evaluate(recording, vertical_cylinders_bundle, tmp_path):
    out = tmp_path / "out"
    assert main(["live", str(recording), "--fixture", str(vertical_cylinders_bundle), "--out", str(out),
                 "--metrology", "--workers", "2"]) == 0
    lines = _lines(out / "live.jsonl")
    assert lines[0]["full_frame_search"]  # each worker searches its first frame whole, then tracks
    _assert_evaluates_metrology(lines, recording, vertical_cylinders_bundle)
