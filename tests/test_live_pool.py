"""Frames evaluated in two worker processes: the numbers of one evaluator, in frame order, refusals included."""

import numpy as np
import pytest
from live_recordings import render_frames, write_sequence

from depthfix import load_bundle
from depthfix.errors import DepthfixError
from depthfix.live.loop import LiveOptions, run_live
from depthfix.sources.registry import open_recording

SAME_REL = 1e-6  # a worker's first frame is searched whole, the others tracked: corners agree to 1e-9 px


@pytest.fixture(scope="module")
def recording(tmp_path_factory, vertical_cylinders_bundle):
    bundle = load_bundle(vertical_cylinders_bundle)
    ids = [m.id for m in bundle.markers]
    folder = tmp_path_factory.mktemp("pool") / "seq"
    caps = render_frames(bundle, 6, noise=["none", "gaussian:0.5", "none", "stereo", "none", "gaussian:0.5"],
                         drift_mm=0.2)
    return bundle, write_sequence(folder, bundle, caps, hidden={3: ids[:2]})


def test_two_workers_give_one_evaluators_numbers_in_order(recording):
    bundle, folder = recording
    runs = {}
    for workers in (1, 2):
        with open_recording(folder) as source:
            run = run_live(source, bundle, LiveOptions(workers=workers))
            runs[workers] = (list(run), run.summary)
    (one, s1), (two, s2) = runs[1], runs[2]
    assert [f.frame.index for f in two] == [f.frame.index for f in one] == list(range(6))
    assert [f.ok for f in two] == [f.ok for f in one] == [True, True, True, False, True, True]
    assert two[3].refused.stage == one[3].refused.stage == "markers" and two[3].lost_markers == one[3].lost_markers
    for a, b in zip(one, two, strict=True):
        if a.ok:
            for key in ("rmse_mm", "bias_mm", "density_px_per_mm2", "completeness"):
                np.testing.assert_allclose(b.result.totals[key], a.result.totals[key], rtol=SAME_REL)
            assert b.result.totals["points"] == a.result.totals["points"]
            assert b.fill_rate == a.fill_rate
    assert s2.evaluated == s1.evaluated == 5 and s2.refused == s1.refused == {"markers": 1}
    assert s2.pattern_check is not None and "farther than" in s2.pattern_check


def test_a_worker_s_wrong_bundle_stops_the_run(recording, horizontal_cylinders_bundle):
    _, folder = recording
    with open_recording(folder) as source:
        run = run_live(source, horizontal_cylinders_bundle, LiveOptions(workers=2, frames=2))
        with pytest.raises(DepthfixError, match="horizontal-cylinders"):
            list(run)
    assert run.summary.ended in ("stopped", "--frames reached", "end of the recording")


def test_a_script_without_a_main_guard_gets_one_error_not_a_hang(recording, tmp_path):
    # spawned workers re-run the caller's script; without the guard each exits while starting
    import subprocess
    import sys

    bundle, folder = recording
    script = tmp_path / "no_guard.py"
    script.write_text(
        "from depthfix.errors import DepthfixError\n"
        "from depthfix.live.loop import LiveOptions, run_live\n"
        "from depthfix.sources.registry import open_recording\n"
        "try:\n"
        f"    with open_recording({str(folder)!r}) as source:\n"
        f"        list(run_live(source, {str(bundle.root)!r}, LiveOptions(workers=2, frames=2)))\n"
        "except DepthfixError as exc:\n"
        "    print('error:', exc.message, '|', exc.hint)\n", encoding="utf-8")
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("error: a worker process exited while starting"), out.stdout
    assert "__main__" in out.stdout
