"""The terminal view of a live run: a block of figures redrawn in place, or plain lines.

On a terminal, :class:`TerminalView` redraws a block a few times a second
(plain ANSI: cursor up, clear to the end of the screen) with the per-feature
RMSE, bias and density of the latest frame, its fill rate, the temporal noise
over the window, the frames per second achieved, and the frames dropped or
refused with their reasons. Warnings (a marker lost, a new reason for
refusing frames) are printed once above the block and stay in the scroll-back.
When the stream is not a terminal (a pipe, a log file), the same warnings are
plain lines and the figures one status line every ``plain_every_s`` seconds.

>>> import io
>>> view = TerminalView(io.StringIO())
>>> view.tty
False
"""

from __future__ import annotations

import sys
import time
from typing import IO, Any

from depthfix.live.loop import LiveContext, LiveFrame, LiveRun, LiveSummary, Sink
from depthfix.live.window import TEMPORAL_MIN_FRAMES

__all__ = ["TerminalView", "format_block", "format_status", "format_summary"]

_UP_CLEAR = "\x1b[{n}F\x1b[J"


def _f(v: Any, spec: str = "7.3f") -> str:
    width = int(spec.split(".")[0]) if spec[0].isdigit() else 0
    return ("-" if v is None else format(v, spec)).rjust(width)


def _where(item: LiveFrame, timestamp: bool = True) -> str:
    """The frame as every line names it: its count among the frames taken (as the counter), the source's number."""
    t = item.frame.timestamp_s
    source = f"source frame {item.frame.index}" if item.frame.index is not None else ""
    at = f"{t:.3f} s" if t is not None and timestamp else ""
    detail = ", ".join(x for x in (source, at) if x)
    return f"frame {item.position + 1}" + (f" ({detail})" if detail else "")


def _temporal_line(run: LiveRun) -> str:
    """The temporal noise with the frames it is over and the window; or when it will appear."""
    window, tn, at = run.context.options.window, run.temporal, run.temporal_at
    if tn is None:
        return (f"temporal sigma: from {TEMPORAL_MIN_FRAMES} evaluated frames on ({len(run.rows)} so far; "
                f"window {window} frames)")
    return (f"temporal sigma {_f(tn.noise_median_mm, '.3f')} mm over {tn.frames} frames ending at frame "
            f"{(at or 0) + 1} (window {window} frames; {tn.pixels_measured} pattern pixels)")


def format_block(run: LiveRun) -> list[str]:
    """The figures of the run so far, as the terminal shows them."""
    last = run.last
    ctx = run.context
    fps = run.recent_frames_per_s()
    s = run.summary
    head = f"depthfix live: {ctx.bundle.name}, {ctx.source_kind}"
    if last is not None:
        head += f", {_where(last)}"
    head += f"; {_f(fps, '.1f')} frames/s"
    lines = [head, f"{'feature':<18} {'rmse mm':>8} {'bias mm':>8} {'density 1/mm²':>15} {'points':>7}"]
    result = last.result if last is not None else None
    if result is None:
        lines.append("  (no frame evaluated yet)" if last is None else f"  frame refused: {last.refused.reason}")
    else:
        for f in [*result.metrics["features"], {"label": "total", **result.totals}]:
            lines.append(f"{f['label']:<18} {_f(f['rmse_mm'], '8.3f')} {_f(f['bias_mm'], '8.3f')} "
                         f"{_f(f['density_px_per_mm2'], '15.3f')} {f['points']:>7d}")
        lines.append(f"fill rate {_f(last.fill_rate, '.3f')}, registration rms "
                     f"{_f(result.registration.rms_mm, '.3f')} mm")
        res = result.metrics.get("resolution")
        if res is not None:  # a Siemens star: half the MTF50 period, or why it is withheld
            lines.append(f"lateral_resolution_mm {_f(res['lateral_resolution_mm'], '.3f')} "
                         f"(MTF50 period {_f(res['lateral_mtf50_period_mm'], '.3f')} mm)"
                         + ("" if res["lateral_resolution_mm"] is not None or not res["notes"] else
                            f"; {res['notes'][-1].removeprefix('resolution: ')}"))
    lines.append(_temporal_line(run))
    lines.append(f"frames taken {s.frames}: evaluated {s.evaluated}, refused {sum(s.refused.values())}; "
                 f"dropped {s.dropped_total}")
    for reason, n in sorted(s.refused_reasons.items(), key=lambda x: -x[1])[:3]:
        lines.append(f"  refused {n}: {reason}")
    for d in s.dropped[:3]:
        lines.append(f"  dropped {d['count']}: {d['reason']}")
    return lines


def format_status(run: LiveRun) -> str:
    """One plain line: the frame, frames/s, the total RMSE, fill rate, temporal noise and counts."""
    last, s, tn = run.last, run.summary, run.temporal
    r = last.result if last is not None else None
    return (f"frame {s.frames}: {_f(run.recent_frames_per_s(), '.1f')} frames/s, rmse "
            f"{_f(r.totals['rmse_mm'] if r else None, '.3f')} mm, bias {_f(r.totals['bias_mm'] if r else None, '.3f')}"
            f" mm, density {_f(r.totals['density_px_per_mm2'] if r else None, '.3f')} 1/mm², fill rate "
            f"{_f(last.fill_rate if last else None, '.3f')}, temporal sigma "
            f"{_f(tn.noise_median_mm if tn else None, '.3f')} mm"
            f"{f' over {tn.frames} frames' if tn else ''}{_lateral(r)}; refused {sum(s.refused.values())}, "
            f"dropped {s.dropped_total}")


def _lateral(result: Any) -> str:
    """``, lateral_resolution_mm X`` on a Siemens star, else nothing."""
    res = result.metrics.get("resolution") if result is not None else None
    return "" if res is None else f", lateral_resolution_mm {_f(res['lateral_resolution_mm'], '.3f')}"


def format_summary(summary: LiveSummary) -> list[str]:
    """The end of a run, in a few lines."""
    m = summary.medians
    med = {k: (m.get(k) or {}).get("median") for k in ("rmse_mm", "bias_mm", "density_px_per_mm2", "fill_rate")}
    lines = [f"{summary.ended}: {summary.frames} frames in {summary.elapsed_s:.1f} s "
             f"({_f(summary.frames_per_s, '.1f')} frames/s), evaluated {summary.evaluated}, "
             f"refused {sum(summary.refused.values())}, dropped {summary.dropped_total}",
             f"medians: rmse {_f(med['rmse_mm'], '.3f')} mm, bias {_f(med['bias_mm'], '.3f')} mm, density "
             f"{_f(med['density_px_per_mm2'], '.3f')} 1/mm², fill rate {_f(med['fill_rate'], '.3f')}"]
    if summary.temporal:
        lines.append(f"temporal sigma {_f(summary.temporal['noise_median_mm'], '.3f')} mm over the last "
                     f"{summary.temporal['frames']} frames")
    lines += [f"  refused {n}: {r}" for r, n in summary.refused_reasons.items()]
    lines += [f"  dropped {d['count']}: {d['reason']}" for d in summary.dropped]
    return lines


class TerminalView(Sink):
    """Show a live run on a terminal (see the module docstring).

    Parameters
    ----------
    stream : text stream
        Default ``sys.stdout``.
    refresh_s : float, s
        Least time between redraws on a terminal.
    plain_every_s : float, s
        Least time between status lines when the stream is not a terminal.
    tty : bool, optional
        Override the stream's ``isatty()``.
    """

    def __init__(self, stream: IO[str] | None = None, *, refresh_s: float = 0.25, plain_every_s: float = 1.0,
                 tty: bool | None = None) -> None:
        self.stream = stream or sys.stdout
        self.tty = bool(self.stream.isatty()) if tty is None else tty
        self.refresh_s = refresh_s if self.tty else plain_every_s
        self._drawn = 0
        self._next = 0.0
        self._lost: set[int] = set()
        self._reasons: set[str] = set()

    def start(self, context: LiveContext) -> None:
        """Print what is measured."""
        self._print([f"measuring {context.bundle.name} from {context.source_kind}"
                     + (" (paced at the recorded timestamps)" if context.options.realtime else "")])

    def _print(self, lines: list[str]) -> None:
        if self.tty and self._drawn:
            self.stream.write(_UP_CLEAR.format(n=self._drawn))
            self._drawn = 0
        self.stream.write("".join(f"{ln}\n" for ln in lines))

    def _warnings(self, item: LiveFrame) -> list[str]:
        out = []
        where = _where(item, timestamp=False)
        lost = set(item.lost_markers)
        new = sorted(lost - self._lost)
        if new:
            out.append(f"warning: {where}: marker{'s' if len(new) > 1 else ''} {', '.join(map(str, new))} lost")
        back = sorted(self._lost - lost)
        if back and item.ok:
            out.append(f"{where}: marker{'s' if len(back) > 1 else ''} {', '.join(map(str, back))} found again")
        self._lost = lost
        if item.refused is not None and item.refused.reason not in self._reasons:
            self._reasons.add(item.refused.reason)
            out.append(f"warning: {where} refused: {item.refused.reason}")
        return out

    def frame(self, item: LiveFrame, run: LiveRun) -> None:
        """Print new warnings at once; redraw the figures when due."""
        warnings = self._warnings(item)
        now = time.monotonic()
        due = now >= self._next
        if not warnings and not due:
            return
        if self.tty:
            self._print(warnings)
            block = format_block(run)
            self.stream.write("".join(f"{ln}\n" for ln in block))
            self._drawn = len(block)
        else:
            self._print(warnings + ([format_status(run)] if due else []))
        if due:
            self._next = now + self.refresh_s
        self.stream.flush()

    def close(self, summary: LiveSummary, interrupted: bool) -> None:
        """Leave the last figures on screen and print the summary (none for a run that failed before a frame)."""
        self._drawn = 0
        if summary.frames == 0 and not interrupted:
            return
        self.stream.write("".join(f"{ln}\n" for ln in format_summary(summary)))
        self.stream.flush()
