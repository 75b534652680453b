"""The live feed: recordings paced at their timestamps, late frames dropped and counted, Ctrl-C, errors."""

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from live_recordings import render_frames, write_sequence

from depthfix import load_bundle
from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError
from depthfix.live.feed import ARRIVED_WHILE_EVALUATING, FrameFeed
from depthfix.sequence import CaptureInfo, Frame, read_sequence
from depthfix.sources.base import Source

K = Intrinsics(8, 6, 10.0, 10.0, 3.5, 2.5, depth_scale=0.001)
LAST_FRAME = 1  # a schedule's drops are off its steady rate by the last frame, which is always kept


class Recording(Source):
    """Frames with the given timestamps (s), read instantly; optionally failing after some."""

    kind = "test-recording"

    def __init__(self, timestamps, fail_after=None):
        super().__init__(K, CaptureInfo())
        self.timestamps, self.fail_after = list(timestamps), fail_after

    def _frames(self):
        for i, t in enumerate(self.timestamps):
            if i == self.fail_after:
                raise DepthfixError(f"frame {i} is truncated")
            yield Frame(np.zeros((6, 8), np.uint8), np.full((6, 8), 600, np.uint16), t, i)


def _drain(feed, work_s=0.0):
    taken = []
    while (f := feed.get()) is not None:
        taken.append((f, feed.last_times))
        time.sleep(work_s)  # the evaluation
    return taken


def test_paced_frames_are_never_handed_over_before_their_recorded_time():
    stamps = [100.0 + 0.05 * k for k in range(8)] + [100.6, 100.61]  # a gap, then two frames 10 ms apart
    with FrameFeed(Recording(stamps), paced=True) as feed:
        taken = _drain(feed)
    assert [f.index for f, _ in taken] == list(range(10)) and feed.dropped == []
    start = taken[0][1].due_s  # the first frame is due when it is read
    for f, times in taken:
        assert times.due_s == pytest.approx(start + (f.timestamp_s - stamps[0]), abs=1e-6)
        assert times.handed_s >= times.due_s  # never early: the recording plays as the camera recorded it
    handed = [times.handed_s for _, times in taken]
    assert handed == sorted(handed)
    # the gap is kept: frame 8 is not handed over before 0.25 s after frame 7 was due, however late 7 was
    assert handed[8] - taken[7][1].due_s >= (stamps[8] - stamps[7]) - 1e-6


def test_frames_arriving_while_one_is_evaluated_are_dropped_and_counted():
    stamps = [k * 0.002 for k in range(40)]  # 500 frames/s against a 20 ms evaluation
    with FrameFeed(Recording(stamps), paced=True) as feed:
        taken = _drain(feed, work_s=0.02)
    kept = [f.index for f, _ in taken]
    dropped = [d.index for d in feed.dropped]
    assert sorted(kept + dropped) == list(range(40))  # every frame is either evaluated or counted
    assert dropped and {d.reason for d in feed.dropped} == {ARRIVED_WHILE_EVALUATING}
    # the newest frame is the one kept, so the last is always evaluated (whether frame 0 is taken before frame 1 is
    # due, 2 ms later, depends on the machine's load: not asserted)
    assert kept == sorted(kept) and kept[-1] == 39


def test_unpaced_frames_are_all_handed_over_in_order():
    with FrameFeed(Recording([k * 0.002 for k in range(20)])) as feed:
        taken = _drain(feed, work_s=0.005)
    assert [f.index for f, _ in taken] == list(range(20)) and feed.dropped == []
    assert feed.ended == "end of the recording"


def test_limit_stop_and_an_error_of_the_source():
    with FrameFeed(Recording(range(10)), limit=3) as feed:
        assert [f.index for f, _ in _drain(feed)] == [0, 1, 2]
    assert feed.ended == "--frames reached"
    with FrameFeed(Recording(range(10), fail_after=4)) as feed:
        assert [f.index for f, _ in _drain(feed)] == [0, 1, 2, 3]  # the frames before the error come first
    assert feed.ended == "error" and "truncated" in str(feed.error)
    # a clock that stands still: frame 1 (1 s on) is never due, so the producer waits for it until the stop ends the
    # wait; stop() raises when its producer does not end (see FrameFeed.stop)
    feed = FrameFeed(Recording([k * 1.0 for k in range(10)]), paced=True, clock=lambda: 0.0).start()
    assert feed.get().index == 0
    feed.stop()
    assert feed.ended == "stopped" and feed.handed == 1 and feed.dropped == []  # frame 1 was waited for, not handed


def test_a_paced_recording_through_the_live_loop_keeps_its_timestamps(tmp_path, vertical_cylinders_bundle):
    from depthfix.live.loop import LiveOptions, run_live
    from depthfix.sources.registry import open_recording

    bundle = load_bundle(vertical_cylinders_bundle)
    stamps = [5.0, 5.2, 5.4, 6.0]
    folder = write_sequence(tmp_path / "seq", bundle, render_frames(bundle, 4), timestamps_s=stamps)
    with open_recording(folder) as source:
        run = run_live(source, bundle, LiveOptions(realtime=True))
        frames = list(run)
    assert [f.frame.timestamp_s for f in frames] == stamps  # 200 ms apart: evaluated in time, none dropped
    # each frame arrives at its recorded time after the first frame's arrival, and is never handed before it
    # (the first frame itself is handed when the loop asks, which may be after it arrived: the start is its arrival)
    start = frames[0].read.due_s
    for f in frames:
        assert f.read.due_s == pytest.approx(start + (f.frame.timestamp_s - stamps[0]), abs=1e-6)
        assert f.read.handed_s >= f.read.due_s
    assert run.summary.dropped_total == 0 and run.summary.ended == "end of the recording"


@pytest.fixture(scope="module")
def slow_recording(tmp_path_factory, vertical_cylinders_bundle):
    """20 frames recorded 0.25 s apart: five seconds of playback with --realtime."""
    bundle = load_bundle(vertical_cylinders_bundle)
    caps = render_frames(bundle, 2)
    folder = tmp_path_factory.mktemp("slow") / "seq"
    return write_sequence(folder, bundle, [caps[k % 2] for k in range(20)], timestamps_s=[0.25 * k for k in range(20)])


def test_a_ctrl_c_while_the_sinks_are_told_of_a_frame_waits_until_every_sink_has_it(
        slow_recording, vertical_cylinders_bundle, tmp_path):
    """A signal inside one sink's ``frame`` is held until every sink has the frame: the counts and the lines agree.

    CI once saw ``summary.json`` count 6 frames beside 5 lines of ``live.jsonl``: Ctrl-C had come after the
    frame was counted and before the file sink was told of it.
    """
    from depthfix.interrupts import termination_as_interrupt
    from depthfix.live.loop import LiveOptions, Sink, run_live
    from depthfix.live.records import LIVE_FILE, SUMMARY_FILE, OutSink
    from depthfix.sources.registry import open_recording

    class CtrlCOnThirdFrame(Sink):
        def frame(self, item, run):
            if item.position == 2:
                os.kill(os.getpid(), signal.SIGINT)  # delivered at once: the handler runs before the next line

    out = tmp_path / "out"
    seen = []
    with termination_as_interrupt(), open_recording(slow_recording) as source:
        run = run_live(source, load_bundle(vertical_cylinders_bundle), LiveOptions(),
                       sinks=[CtrlCOnThirdFrame(), OutSink(out)])
        with pytest.raises(KeyboardInterrupt):
            for item in run:
                seen.append(item.position)
    summary = json.loads((out / SUMMARY_FILE).read_text(encoding="utf-8"))
    lines = (out / LIVE_FILE).read_text(encoding="utf-8").splitlines()
    assert summary["interrupted"] is True and summary["frames"] == 3  # frames 0, 1 and the one the signal came in
    assert [json.loads(x)["position"] for x in lines] == [0, 1, 2]
    assert seen == [0, 1]  # the held signal is raised before the third frame is handed to the caller


@pytest.mark.parametrize("workers", ["1", "2"])
def test_ctrl_c_stops_cleanly_and_saves_everything(slow_recording, vertical_cylinders_bundle, tmp_path, workers):
    out, rec = tmp_path / "out", tmp_path / "rec"
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "CI": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "depthfix.cli", "live", str(slow_recording), "--fixture",
                             str(vertical_cylinders_bundle), "--realtime", "--out", str(out), "--record", str(rec),
                             "--workers", workers],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, encoding="utf-8", env=env)
    lines = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    deadline = time.monotonic() + 60
    while not any(ln.startswith("frame ") and "frame 1:" not in ln for ln in lines):  # a second status line
        assert proc.poll() is None and time.monotonic() < deadline, "".join(lines) + proc.stderr.read()
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    code = proc.wait(timeout=60)
    reader.join(10)
    err = proc.stderr.read()
    assert code == 0, err
    assert "stopped by Ctrl-C" in err and "Traceback" not in err
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["interrupted"] is True and summary["ended"] == "interrupted (Ctrl-C)"
    assert 2 <= summary["frames"] < 20
    assert len((out / "live.jsonl").read_text(encoding="utf-8").splitlines()) == summary["frames"]
    seq = read_sequence(rec)  # complete and readable: every frame taken, with capture.json
    assert len(seq) == summary["frames"]
    assert seq.frame(len(seq) - 1).depth_mm.shape == (360, 640)
    taken = [json.loads(x)["timestamp_s"] for x in (out / "live.jsonl").read_text(encoding="utf-8").splitlines()]
    # every frame taken is recorded; on a loaded machine a frame may be dropped (and counted), as a camera drops it
    assert [seq.timestamp_s(k) for k in range(len(seq))] == taken
    assert taken == sorted(taken) and all(round(t / 0.25) * 0.25 == t for t in taken)
    assert len(taken) + summary["dropped"] >= round(taken[-1] / 0.25) + 1


class ScheduleClock:
    """A clock that only moves when someone sleeps on it: the schedule runs without waiting on the wall clock."""

    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t

    def sleep(self, seconds):
        self.t += seconds


def _camera_schedule(arrivals, work_s):
    """The oracle: an evaluator free at ``t`` takes the newest frame arrived by ``t`` (or waits for the next)."""
    kept, t, last = [], arrivals[0], -1
    while last + 1 < len(arrivals):
        newest = max(k for k in range(len(arrivals)) if arrivals[k] <= t) if arrivals[last + 1] <= t else last + 1
        t = max(t, arrivals[newest])
        kept.append(newest)
        last = newest
        t += work_s
    return kept


@pytest.mark.parametrize(("fps", "work_s"), [(32, 5 / 64), (32, 1 / 64), (16, 3 / 8)])
def test_a_paced_recording_drops_what_a_camera_would_lose_while_the_evaluator_is_busy(fps, work_s):
    """Issue 20: a 30 fps recording ran at 12 fps and dropped 1-2 of 50; a camera would have lost about 60 %.

    The evaluator takes ``work_s`` on the feed's clock (binary fractions: no rounding at the boundaries); the frames
    kept and dropped are exactly those of the schedule, whatever the speed of this machine."""
    stamps = [k / fps for k in range(50)]
    clock = ScheduleClock()
    with FrameFeed(Recording(stamps), paced=True, clock=clock, sleep=clock.sleep) as feed:
        kept = []
        while (f := feed.get()) is not None:
            kept.append(f.index)
            assert feed.last_times.handed_s >= feed.last_times.due_s
            clock.sleep(work_s)  # the evaluation
    expected = _camera_schedule(stamps, work_s)
    assert kept == expected
    assert sorted(d.index for d in feed.dropped) == sorted(set(range(50)) - set(expected))
    assert {d.reason for d in feed.dropped} <= {ARRIVED_WHILE_EVALUATING}
    if work_s == 5 / 64:  # 2.5 frame intervals an evaluation (12 of 30 frames/s): 3 of every 5 lost
        assert kept[:5] == [0, 2, 5, 7, 10] and len(kept) == 21 and len(feed.dropped) == 29
        # the README's "about 60 %": 3/5, less the last frame, which is always kept (one frame in 50)
        assert abs(len(feed.dropped) - 0.6 * len(stamps)) <= LAST_FRAME


def test_a_slow_decoder_does_not_hide_drops():
    """The producer lags the schedule (every read costs more than a frame interval of the feed's clock): the
    consumer waits for it to know the newest frame, and still drops what the schedule says."""
    stamps = [k / 32 for k in range(20)]
    clock = ScheduleClock()

    class Slow(Recording):
        def _frames(self):
            for frame in super()._frames():
                time.sleep(0.002)  # real decoding time: the consumer waits for it, the schedule is the clock's
                yield frame

    with FrameFeed(Slow(stamps), paced=True, clock=clock, sleep=clock.sleep, lookahead=2) as feed:
        kept = []
        while (f := feed.get()) is not None:
            kept.append(f.index)
            clock.sleep(5 / 64)
    assert kept == _camera_schedule(stamps, 5 / 64)
    assert len(kept) + len(feed.dropped) == 20


def test_each_frame_the_live_loop_evaluates_was_the_newest_to_have_arrived(tmp_path, vertical_cylinders_bundle):
    """Through the live loop on the wall clock: a 100 frames/s recording; whatever this machine's speed, each
    evaluated frame was the newest arrived when the evaluator took it, and every frame is kept or counted."""
    from depthfix.live.loop import LiveOptions, run_live
    from depthfix.sources.registry import open_recording

    bundle = load_bundle(vertical_cylinders_bundle)
    caps = render_frames(bundle, 1)
    stamps = [k / 100 for k in range(12)]
    folder = write_sequence(tmp_path / "seq", bundle, caps * 12, timestamps_s=stamps)
    with open_recording(folder) as source:
        run = run_live(source, bundle, LiveOptions(realtime=True))
        frames = list(run)
    kept = [f.frame.index for f in frames]
    start = frames[0].read.due_s
    due = [start + t for t in stamps]
    for f, nxt in zip(frames, [*kept[1:], None], strict=True):
        following = f.frame.index + 1
        if following < len(stamps):
            assert due[following] > f.read.handed_s - 1e-9 or nxt == following  # newest at the instant it was taken
    dropped = [d["count"] for d in run.summary.dropped]
    assert len(kept) + sum(dropped) == 12 and run.summary.frames == len(kept)
