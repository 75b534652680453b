"""The live loop: a source's frames evaluated one after the other, at the camera's rate.

:func:`run_live` takes an opened :class:`~depthfix.sources.base.Source` (a
camera or any recording ``depthfix import`` reads) and a bundle, and yields
one :class:`LiveFrame` per frame it takes from the source: evaluated by the
frame engine of ``depthfix evaluate`` (:class:`~depthfix.evaluator.engine.FrameEvaluator`,
into its :class:`~depthfix.evaluator.result.Result`; the metrology stage only
with ``LiveOptions.metrology``), or refused with the stage and reason (too
few markers, a refused registration), after which the loop goes on. Frames are read in a
second thread (:class:`~depthfix.live.feed.FrameFeed`): a recording plays as
fast as it is evaluated, or paced at its timestamps with ``realtime``, when
frames that arrive during an evaluation are dropped and counted, as with a
camera.

Sinks (:class:`Sink`) see every frame: the terminal view, ``--out``'s
``live.jsonl`` and ``summary.json``, ``--record``'s sequence capture and the
Rerun view are sinks. They are closed with the :class:`LiveSummary` however
the loop ends: the source's end, ``frames`` reached, an error of the source
(a truncated file, an unplugged camera) or Ctrl-C.

>>> from depthfix.sources.registry import open_recording
>>> with open_recording(capture_path) as source:
...     run = run_live(source, bundle_path)
...     frames = list(run)
>>> [round(f.result.totals["rmse_mm"], 2) for f in frames], run.summary.ended
([0.02], 'end of the recording')
"""

from __future__ import annotations

import contextlib
import time
from collections import Counter
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from depthfix.bounds import check_int
from depthfix.bundle import Bundle, load_bundle
from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError
from depthfix.evaluator.engine import FrameEvaluator, FrameRefused
from depthfix.evaluator.headline import metrology_figures
from depthfix.evaluator.metrology.temporal import TemporalNoise, summarize_frames
from depthfix.evaluator.options import EvaluateOptions
from depthfix.evaluator.result import Result
from depthfix.interrupts import describe, held_interrupts
from depthfix.jsonio import plain
from depthfix.live.feed import FeedTimes, FrameFeed
from depthfix.live.summary import LiveSummary
from depthfix.live.window import TEMPORAL_MIN_FRAMES, TemporalWindow, fill_rate, temporal_due
from depthfix.sequence import CaptureInfo, Dropped, Frame
from depthfix.sources.base import Source

__all__ = ["LiveContext", "LiveFrame", "LiveOptions", "LiveRun", "Sink", "run_live"]

_DIGITS = 9
_FPS_SPAN_S = 2.0  # the terminal's frames/s: over the last two seconds


@dataclass(frozen=True)
class LiveOptions:
    """How the live loop runs.

    Attributes
    ----------
    frames : int or None
        Stop after taking this many frames from the source (None: until it ends).
    realtime : bool
        Pace a recording at its timestamps (a camera is always paced), dropping
        the frames that arrive during an evaluation.
    window : int
        Frames of the sliding window of the temporal noise (at least 2).
    temporal_every : int
        The temporal noise every this many frames once the window is full (before, :func:`temporal_due`) (30:
        once a second at 30 frames/s; one computation over a 30-frame window
        of a 1280 x 720 D415 frame's 8,000 pattern pixels takes about 20 ms).
    evaluation : EvaluateOptions
        As ``depthfix evaluate`` takes them.
    distance : {"analytic", "mesh"}
        See :func:`~depthfix.evaluator.references.distance.signed_distances`.
    workers : int
        Evaluate in this many worker processes at once
        (:class:`~depthfix.live.pool.EvaluatorPool`); 1: in this process.
    workers_reason : str
        Why that many (:func:`~depthfix.live.pool.choose_workers`), recorded
        in ``summary.json``.
    metrology : bool
        Also run the metrology stage on every frame (``--metrology``): the
        colour-only pose's absolute accuracy, the DQT plane metrics and the
        feature fits, in each ``live.jsonl`` line and ``summary.json``'s medians.
    """

    frames: int | None = None
    realtime: bool = False
    window: int = 30
    temporal_every: int = 30
    evaluation: EvaluateOptions = field(default_factory=EvaluateOptions)
    distance: str = "analytic"
    workers: int = 1
    workers_reason: str = ""
    metrology: bool = False

    def __post_init__(self) -> None:
        if self.frames is not None:
            check_int("frames", self.frames, low=1)
        check_int("workers", self.workers, low=1, high=64)
        check_int("window", self.window, low=2, high=10_000)
        check_int("temporal_every", self.temporal_every, low=1)

    def to_json(self) -> dict[str, Any]:
        """The options as ``summary.json`` records them."""
        return {"frames": self.frames, "realtime": self.realtime, "window": self.window,
                "temporal_every": self.temporal_every, "evaluation": self.evaluation.to_json(),
                "distance": self.distance, "workers": self.workers, "workers_reason": self.workers_reason,
                "metrology": self.metrology}


@dataclass(frozen=True)
class LiveContext:
    """What sinks are told when the loop starts.

    Attributes
    ----------
    bundle : Bundle
    intrinsics : Intrinsics
        The source's colour camera, with the raw depth's scale.
    info : CaptureInfo
        The source's record.
    source_kind : str
    options : LiveOptions
    """

    bundle: Bundle
    intrinsics: Intrinsics
    info: CaptureInfo
    source_kind: str
    options: LiveOptions


@dataclass(frozen=True, eq=False)
class LiveFrame:
    """One frame the loop took from the source.

    Attributes
    ----------
    position : int
        0 for the first frame taken, then 1, 2...
    frame : Frame
        The source's frame (raw depth).
    result : Result or None
        The evaluation; ``None`` when refused.
    refused : FrameRefused or None
        Why the frame was refused.
    read : FeedTimes or None
        Reading the frame (in the feed's thread).
    evaluate_s : float, s
        Wall time of the evaluation.
    fill_rate : float or None
        Share of the pattern's pixels (``result.expected_uv``) with depth.
    lost_markers : tuple of int
        The bundle's markers not found in this frame.
    temporal : TemporalNoise or None
        The temporal noise over the window ending at this frame, on the frames
        it is computed for (:func:`temporal_due`).
    """

    position: int
    frame: Frame = field(repr=False)
    result: Result | None = field(default=None, repr=False)
    refused: FrameRefused | None = None
    read: FeedTimes | None = None
    evaluate_s: float = 0.0
    fill_rate: float | None = None
    lost_markers: tuple[int, ...] = ()
    temporal: TemporalNoise | None = field(default=None, repr=False)

    @property
    def ok(self) -> bool:
        """Whether the frame was evaluated."""
        return self.result is not None

    def to_json(self) -> dict[str, Any]:
        """The ``live.jsonl`` line: frame number, timestamp, totals, per-feature metrics, registration.

        Then ``metrics``' other entries, named as in ``result.json``: a Siemens
        star's ``resolution``, and with the metrology stage ``absolute``,
        ``dqt``, ``spacing``, ``spacing_max_abs_error_mm`` and ``resolved``
        (each feature then has its ``fit``, a plate its ``dqt``).
        """
        out: dict[str, Any] = {"position": self.position, "index": self.frame.index,
                               "timestamp_s": self.frame.timestamp_s, "lost_markers": list(self.lost_markers)}
        if self.result is None:
            assert self.refused is not None
            out.update(status="refused", stage=self.refused.stage, reason=self.refused.reason)
        else:
            r, m = self.result, self.result.metrics
            features = [{k: v for k, v in f.items() if k != "params"} for f in m["features"]]
            err = r.pose_error
            out.update(status="ok", totals=m["totals"], features=features, other=m["other"],
                       registration=r.registration_json(), fill_rate=self.fill_rate,
                       truth=None if err is None else {"pose_error_mm": err[0], "pose_error_deg": err[1]},
                       full_frame_search=r.tracking is not None and r.tracking.full_frame)
            out.update({k: v for k, v in m.items() if k not in ("totals", "features", "other")})
        if self.temporal is not None:
            out["temporal"] = self.temporal.to_json()
        return plain(out, _DIGITS)


class Sink:
    """Something that sees every frame of a run: subclass and override what you need."""

    def start(self, context: LiveContext) -> None:
        """The loop starts."""

    def frame(self, item: LiveFrame, run: LiveRun) -> None:
        """A frame was taken (evaluated or refused)."""

    def close(self, summary: LiveSummary, interrupted: bool) -> None:
        """The loop has ended (``interrupted``: by Ctrl-C, SIGTERM or SIGHUP); write what is left.

        With no frame taken and ``interrupted`` false (the run failed or never
        started) a sink writes nothing.
        """


class LiveRun:
    """A run of the live loop: iterate it for the frames (see :func:`run_live`).

    Attributes
    ----------
    evaluator : FrameEvaluator
        The frame engine (in this process; each worker has its own).
    window : TemporalWindow
    context : LiveContext
    taken : list of float
        ``time.monotonic()`` when each frame's evaluation ended.
    """

    def __init__(self, source: Source, bundle: Bundle | str | Path, options: LiveOptions | None = None,
                 sinks: Iterable[Sink] = ()) -> None:
        self.source = source
        self.options = options or LiveOptions()
        b = bundle if isinstance(bundle, Bundle) else load_bundle(bundle)
        self.evaluator = FrameEvaluator(b, source.intrinsics, self.options.evaluation, distance=self.options.distance,
                                        metrology=self.options.metrology)
        self.window = TemporalWindow(self.options.window, source.intrinsics.depth_scale * 1000.0,
                                     self.options.evaluation.tolerances)
        self.sinks = list(sinks)
        self.context = LiveContext(b, source.intrinsics, source.info, source.kind, self.options)
        self.taken: list[float] = []
        self.rows: list[Mapping[str, Any]] = []
        self.feature_rows: dict[str, list[Mapping[str, Any]]] = {f.label: [] for f in b.features}
        self.feature_figures: dict[str, list[Mapping[str, Any]]] = {f.label: [] for f in b.features}  # metrology
        self.refused: Counter[str] = Counter()
        self.refused_reasons: Counter[str] = Counter()
        self.temporal: TemporalNoise | None = None
        self.temporal_at: int | None = None
        self.last: LiveFrame | None = None
        self.feed: FrameFeed | None = None
        self.pool: Any = None
        self.started = 0.0
        self.ended: str | None = None
        self.error: BaseException | None = None
        self.interrupted = False
        self._iterator: Iterator[LiveFrame] | None = None
        self._summary: LiveSummary | None = None

    # -- the loop ----------------------------------------------------------------------------------
    def __iter__(self) -> Iterator[LiveFrame]:
        if self._iterator is None:
            self._iterator = self._loop()
        return self._iterator

    def _loop(self) -> Iterator[LiveFrame]:
        camera = self.source.kind.endswith("-live")
        self.feed = FrameFeed(self.source, paced=self.options.realtime or camera, pace_timestamps=not camera,
                              limit=self.options.frames)
        self._start_sinks()
        try:
            if self.options.workers > 1:
                from depthfix.live.pool import EvaluatorPool

                self.pool = EvaluatorPool(self.context.bundle.root, self.source.intrinsics, self.options.evaluation,
                                          self.options.distance, self.options.workers, metrology=self.options.metrology)
            self.feed.start()
            outcomes = self.pool.outcomes(self.feed) if self.pool is not None else self._inline()
            for frame, read, result, refused, seconds in outcomes:
                with held_interrupts():  # counted and told to every sink, or neither: Ctrl-C waits for the pair
                    item = self._account(frame, len(self.taken), read, result, refused, seconds)
                    self.last = item
                    for sink in self.sinks:
                        sink.frame(item, self)
                yield item
        except KeyboardInterrupt as exc:
            stop = describe(exc)
            self.interrupted = True
            self.ended = f"{stop.reason} ({stop.cause})"
            raise
        except GeneratorExit:
            self.ended = self.ended or "stopped"
            raise
        finally:
            with held_interrupts():
                self._finish()
        if self.error is not None:  # after the sinks have saved what came before it
            if isinstance(self.error, DepthfixError):
                raise self.error
            raise DepthfixError(f"the source stopped after {len(self.taken)} frames: "
                                f"{type(self.error).__name__}: {self.error}",
                                hint="check the cable or the file; the frames before it were kept") from self.error

    def _start_sinks(self) -> None:
        """Start every sink; if one cannot start (or Ctrl-C comes), close those started without writing."""
        started: list[Sink] = []
        try:
            for sink in self.sinks:
                started.append(sink)  # the one that fails too: it may have made a temporary
                sink.start(self.context)
            self.started = time.monotonic()  # in here: a Ctrl-C right after the last start still closes them
        except BaseException:
            self.started = 0.0  # the run never began
            with held_interrupts():
                for sink in started:  # no frame and not interrupted: a sink writes nothing
                    with contextlib.suppress(Exception):
                        sink.close(self.summary, False)
            raise

    def _inline(self) -> Iterator[tuple[Frame, FeedTimes | None, Result | None, FrameRefused | None, float]]:
        """The feed's frames evaluated in this process, one after the other."""
        assert self.feed is not None
        while (frame := self.feed.get()) is not None:
            read = self.feed.last_times
            t0 = time.perf_counter()
            try:
                result, refused = self.evaluator.evaluate(frame), None
            except FrameRefused as exc:
                result, refused = None, exc
            yield frame, read, result, refused, time.perf_counter() - t0

    def _account(self, frame: Frame, position: int, read: FeedTimes | None, result: Result | None,
                 refused: FrameRefused | None, seconds: float) -> LiveFrame:
        """Count an outcome in the run's statistics and make its :class:`LiveFrame`."""
        self.taken.append(time.monotonic())
        if result is None:
            assert refused is not None
            self.refused[refused.stage] += 1
            self.refused_reasons[refused.reason] += 1
            lost = tuple(m.id for m in self.context.bundle.markers) if refused.stage == "markers" else ()
            return LiveFrame(position, frame, refused=refused, read=read, evaluate_s=seconds,
                             lost_markers=self._lost_from(refused, lost))
        assert result.expected_uv is not None
        fill = fill_rate(frame.depth, result.expected_uv)
        self.window.add(frame.depth, result.expected_uv)
        registration = result.registration_json()
        figures, per_feature = metrology_figures(result.metrics)
        self.rows.append({**result.totals, "fill_rate": fill, "registration_rms_mm": registration["rms_mm"], **figures})
        for f in result.metrics["features"]:
            self.feature_rows[f["label"]].append(f)
            self.feature_figures[f["label"]].append(per_feature.get(f["label"], {}))
        temporal = None
        if temporal_due(len(self.rows), self.options.window, self.options.temporal_every):
            temporal = self.temporal = self.window.noise()
            self.temporal_at = position
        return LiveFrame(position, frame, result=result, read=read, evaluate_s=seconds, fill_rate=fill,
                         lost_markers=tuple(registration["markers_missing"]), temporal=temporal)

    def _lost_from(self, exc: FrameRefused, default: tuple[int, ...]) -> tuple[int, ...]:
        """The markers a refusal at the markers stage names as not detected."""
        ids = tuple(m.id for m in self.context.bundle.markers
                    if any(p.startswith(f"marker {m.id} ") and "not detected" in p for p in exc.problems))
        return ids or default

    def _finish(self) -> None:
        assert self.feed is not None
        try:
            self.feed.stop()
        finally:
            if self.pool is not None:
                self.pool.close()
            self.error = self.feed.error
            if self.ended is None:
                self.ended = self.feed.ended or "stopped"
            if len(self.rows) >= TEMPORAL_MIN_FRAMES and self.last and self.temporal_at != self.last.position:
                self.temporal, self.temporal_at = self.window.noise(), self.last.position  # the window at the end
            summary = self.summary
            failed: list[BaseException] = []
            for sink in self.sinks:  # every sink gets to save its part, whatever another one does
                try:
                    sink.close(summary, self.interrupted)
                except Exception as exc:
                    failed.append(exc)
            if failed:
                raise failed[0]

    # -- the state, for sinks and callers ----------------------------------------------------------
    def dropped(self) -> list[Dropped]:
        """Frames the feed dropped (late) and the source dropped (unusable), so far."""
        return [*(self.feed.dropped if self.feed else []), *self.source.dropped]

    def frames_per_s(self, span_s: float | None = None) -> float | None:
        """Frames taken per second: after the first frame, or over the last ``span_s`` seconds."""
        t = self.taken
        if span_s is not None and len(t) > 1:
            t = [x for x in t if x >= t[-1] - span_s] if t[-2] >= t[-1] - span_s else t[-2:]
        if len(t) < 2 or t[-1] <= t[0]:
            return None
        return (len(t) - 1) / (t[-1] - t[0])

    def recent_frames_per_s(self) -> float | None:
        """Frames per second over the last two seconds (the terminal's figure)."""
        return self.frames_per_s(_FPS_SPAN_S)

    @property
    def summary(self) -> LiveSummary:
        """The run so far (final once the iteration has ended)."""
        dropped = Counter(d.reason for d in self.dropped())
        features = {label: {**summarize_frames(rows, ("rmse_mm", "bias_mm", "density_px_per_mm2", "completeness")),
                            **summarize_frames(self.feature_figures[label])}
                    for label, rows in self.feature_rows.items()}
        error = None
        if self.error is not None:
            error = str(self.error) if isinstance(self.error, DepthfixError) else \
                f"{type(self.error).__name__}: {self.error}"
        return LiveSummary(
            frames=len(self.taken), evaluated=len(self.rows), refused=dict(self.refused),
            refused_reasons=dict(self.refused_reasons),
            dropped=[{"reason": r, "count": n} for r, n in sorted(dropped.items())],
            elapsed_s=(self.taken[-1] - self.started) if self.taken else 0.0,
            frames_per_s=self.frames_per_s(), medians=summarize_frames(self.rows), features=features,
            temporal=self.temporal.to_json() if self.temporal is not None else None,
            ended=self.ended or "running", error=error,
            pattern_check=self._pattern_check())

    def _pattern_check(self) -> str | None:
        if self.pool is not None:
            return self.pool.pattern_check
        return self.evaluator.pattern_check.describe() if self.evaluator.pattern_check else None


def run_live(source: Source, bundle: Bundle | str | Path, options: LiveOptions | None = None,
             sinks: Iterable[Sink] = ()) -> LiveRun:
    """Evaluate a source's frames live; iterate the returned run for one :class:`LiveFrame` per frame.

    Parameters
    ----------
    source : Source
        Opened (a camera, a recording, a sequence folder); the caller closes it.
    bundle : Bundle or path
        Loaded and verified once.
    options : LiveOptions, optional
    sinks : iterable of Sink
        Told of every frame, and closed with the summary however the run ends.

    Returns
    -------
    LiveRun
        Iterable once; ``run.summary`` is the :class:`LiveSummary` so far.
        Ctrl-C (``KeyboardInterrupt``) propagates after the sinks are closed.
    """
    return LiveRun(source, bundle, options, sinks)
