"""``summary.json`` of a live run: :class:`LiveSummary`, the run so far (:attr:`depthfix.live.loop.LiveRun.summary`).

>>> s = LiveSummary(frames=3, evaluated=2, refused={"markers": 1}, refused_reasons={"markers: too few": 1},
...                 dropped=[], elapsed_s=0.5, frames_per_s=4.0, medians={"rmse_mm": {"median": 0.43}},
...                 features={}, temporal=None, ended="end of the recording")
>>> s.to_json()["totals"], s.to_json()["refused"]
({'rmse_mm': 0.43}, 1)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from depthfix.jsonio import plain

__all__ = ["SUMMARY_SCHEMA", "LiveSummary"]

SUMMARY_SCHEMA = "depthfix.live-summary/1"
_DIGITS = 9  # as result.json

@dataclass(frozen=True)
class LiveSummary:
    """The run so far, as ``summary.json`` holds it.

    Attributes
    ----------
    frames : int
        Frames taken from the source.
    evaluated : int
    refused : dict
        ``{stage: count}``.
    refused_reasons : dict
        ``{reason: count}``.
    dropped : list of dict
        ``{reason, count}``: frames dropped by the feed (late) or the source.
    elapsed_s : float, s
        From the start of the loop to its last frame.
    frames_per_s : float or None
        Frames taken per second after the first (steady state).
    medians : dict
        ``{metric: {median, p5, p95, frames}}`` of the evaluated frames' totals
        (with the metrology stage also ``absolute.<figure>``,
        ``dqt.<region>.<figure>`` and ``spacing_max_abs_error_mm``:
        :func:`~depthfix.evaluator.headline.metrology_figures`);
        ``summary.json``'s ``totals`` is each ``median``: the run's headline,
        what one frame gives, as a sequence's ``result.json`` ``metrics.totals``.
    features : dict
        ``{label: {metric: {median, ...}}}`` (with the metrology stage also
        ``fit.<figure>`` and a plate's ``dqt.<figure>``).
    temporal : dict or None
        The last window's temporal noise.
    ended : str
        Why the loop stopped.
    error : str or None
        The source's error, when it ended in one.
    pattern_check : str or None
        The first evaluated frame's pattern check (the capture shows the
        bundle's pattern), as ``result.json`` notes describe it.
    """

    frames: int
    evaluated: int
    refused: dict[str, int]
    refused_reasons: dict[str, int]
    dropped: list[dict[str, Any]]
    elapsed_s: float
    frames_per_s: float | None
    medians: dict[str, Any]
    features: dict[str, Any]
    temporal: dict[str, Any] | None
    ended: str
    error: str | None = None
    pattern_check: str | None = None

    @property
    def dropped_total(self) -> int:
        """Frames dropped, for every reason."""
        return sum(int(d["count"]) for d in self.dropped)

    def to_json(self) -> dict[str, Any]:
        """The ``summary.json`` content (without the source's record, which the writer adds)."""
        return plain({"schema": SUMMARY_SCHEMA, "frames": self.frames, "evaluated": self.evaluated,
                      "refused": sum(self.refused.values()), "refused_by_stage": self.refused,
                      "refused_reasons": self.refused_reasons, "dropped": self.dropped_total,
                      "dropped_reasons": self.dropped, "elapsed_s": self.elapsed_s,
                      "frames_per_s": self.frames_per_s, "medians": self.medians, "features": self.features,
                      "totals": {k: v.get("median") for k, v in self.medians.items()},
                      "temporal": self.temporal, "ended": self.ended, "error": self.error,
                      "pattern_check": self.pattern_check}, _DIGITS)
