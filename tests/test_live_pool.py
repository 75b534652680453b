"""Frames evaluated in two worker processes: the numbers of one evaluator, in frame order, refusals included;
a worker killed mid-frame costs that frame alone."""

import os
import signal

import numpy as np
import pytest
from live_recordings import render_frames, write_sequence

from depthfix import load_bundle
from depthfix.errors import DepthfixError
from depthfix.live.feed import FrameFeed
from depthfix.live.loop import LiveOptions, run_live
from depthfix.live.pool import WORKER_STAGE, EvaluatorPool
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
    for name, workers in (("one", 1), ("two", 2), ("two again", 2)):
        with open_recording(folder) as source:
            run = run_live(source, bundle, LiveOptions(workers=workers))
            runs[name] = (list(run), run.summary)
    (one, s1), (two, s2) = runs["one"], runs["two"]
    again = runs["two again"][0]  # frame k goes to worker k mod 2 in every run: the same bytes, whatever the timing
    assert [f.to_json() for f in again] == [f.to_json() for f in two]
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


def test_a_script_without_a_main_guard_runs_two_workers(recording, tmp_path):
    # workers are fresh interpreters (depthfix.workerprocess): they never re-run the caller's script
    import subprocess
    import sys

    bundle, folder = recording
    script = tmp_path / "no_guard.py"
    script.write_text(
        "from depthfix.live.loop import LiveOptions, run_live\n"
        "from depthfix.sources.registry import open_recording\n"
        f"with open_recording({str(folder)!r}) as source:\n"
        f"    run = run_live(source, {str(bundle.root)!r}, LiveOptions(workers=2, frames=2))\n"
        "    print([f.frame.index for f in run], run.summary.evaluated)\n", encoding="utf-8")
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout == "[0, 1] 2\n"


class KillingFeed:
    """The recording's real feed, except that asking for frame ``at`` first kills the worker of slot 0 with
    SIGKILL: it holds frame ``at - 1``, given to it a moment before (an evaluation takes tens of ms)."""

    def __init__(self, feed: FrameFeed, pool: EvaluatorPool, at: int) -> None:
        self.feed, self.pool, self.at, self.asked, self.killed = feed, pool, at, 0, None

    def get(self, timeout=None):
        if self.asked == self.at and self.killed is None:
            self.killed = self.pool.pids[0]
            os.kill(self.killed, signal.SIGKILL)
        frame = self.feed.get(timeout)
        self.asked += frame is not None
        return frame

    @property
    def exhausted(self):
        return self.feed.exhausted

    @property
    def last_times(self):
        return self.feed.last_times


def test_a_worker_killed_mid_frame_costs_that_frame_alone(recording):
    bundle, folder = recording
    with open_recording(folder) as source:
        one = list(run_live(source, bundle, LiveOptions(workers=1)))
    with open_recording(folder) as source, FrameFeed(source) as feed:
        pool = EvaluatorPool(bundle.root, source.intrinsics, LiveOptions().evaluation, LiveOptions().distance, 2)
        try:
            killing = KillingFeed(feed, pool, at=1)
            got = list(pool.outcomes(killing))
            assert pool.pids[0] != killing.killed and all(pool.pids)  # slot 0 has a new worker
        finally:
            pool.close()
    assert [frame.index for frame, *_ in got] == list(range(6))
    refused = got[0][3]
    assert got[0][2] is None and refused.stage == WORKER_STAGE
    assert refused.message == "frame 0: its worker process was killed by SIGKILL while evaluating it, once (a crash " \
                              "in native code, or killed from outside)"
    for (_, _, result, why, _), base in zip(got[1:], one[1:], strict=True):  # the rest as one process gives
        assert (result is None, why.stage if why else None) == (not base.ok, base.refused.stage if base.refused
                                                                else None)
        if result is not None:
            np.testing.assert_allclose(result.totals["rmse_mm"], base.result.totals["rmse_mm"], rtol=SAME_REL)
