"""Temporal noise over a sliding window of frames, per pattern pixel, as the sequence metric measures it.

:class:`TemporalWindow` keeps the raw depth of the last ``size`` evaluated
frames, each over the pixel rectangle its pattern occupied, and
:meth:`TemporalWindow.noise` hands the pattern pixels of the latest frame to
:func:`depthfix.evaluator.metrology.temporal.temporal_noise`: per pixel the sample
standard deviation over the frames with depth there, the median over the
pixels. Only the pixels are passed (as an ``(N, 1, k)`` stack), never the
whole frame, so a window of 30 frames costs a few milliseconds.

>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> w = TemporalWindow(10, depth_scale_mm=0.1)
>>> uv = np.array([[u, v] for v in range(20) for u in range(30)])
>>> for _ in range(10):
...     w.add(np.rint(6000 + rng.normal(0, 10, (40, 60))).astype(np.uint16), uv)
>>> t = w.noise()      # sigma 1 mm; the median sample sd of 10 values is 0.963 sigma
>>> from depthfix.evaluator.metrology.temporal import median_sd_factor
>>> t.frames, t.pixels, round(t.noise_median_mm / median_sd_factor(10), 1)
(10, 600, 1.0)
"""

from __future__ import annotations

from collections import deque

import numpy as np

from depthfix.bounds import check_int
from depthfix.evaluator.metrology.temporal import TemporalNoise, temporal_noise
from depthfix.tolerances import DEFAULT_TOLERANCES, Tolerances

__all__ = ["TEMPORAL_MIN_FRAMES", "TemporalWindow", "fill_rate", "temporal_due"]

TEMPORAL_MIN_FRAMES = 3
"""The live temporal noise is shown from this many evaluated frames on (a standard deviation of 2 is no figure)."""


class TemporalWindow:
    """The last ``size`` frames' depth over their pattern pixels (see the module docstring).

    Parameters
    ----------
    size : int
        Frames in the window (at least 2).
    depth_scale_mm : float, mm
        Millimetres per raw depth unit.
    tolerances : Tolerances
        ``temporal_min_valid_frames`` and ``temporal_min_valid_fraction``.
    """

    def __init__(self, size: int, depth_scale_mm: float, tolerances: Tolerances = DEFAULT_TOLERANCES) -> None:
        self.size = check_int("window", size, low=2, high=10_000)
        self.scale_mm = float(depth_scale_mm)
        self.tolerances = tolerances
        self._frames: deque[tuple[int, int, np.ndarray]] = deque(maxlen=self.size)
        self._uv = np.zeros((0, 2), dtype=np.int64)

    def __len__(self) -> int:
        return len(self._frames)

    @property
    def uv(self) -> np.ndarray:
        """(k, 2) int, px: the latest frame's pattern pixels, the columns of :meth:`stack_mm` and of ``sigma_mm``."""
        return self._uv

    def add(self, depth: np.ndarray, uv: np.ndarray) -> None:
        """Add a frame: its raw depth and the pixels of its pattern.

        Parameters
        ----------
        depth : (h, w) uint16
            Raw depth units; 0 = no data.
        uv : (k, 2) int, px
            The pattern's pixels in this frame (``Result.expected_uv``).
        """
        uv = np.asarray(uv, dtype=np.int64).reshape(-1, 2)
        if len(uv):
            u0, v0 = uv.min(axis=0)
            u1, v1 = uv.max(axis=0) + 1
            self._frames.append((int(u0), int(v0), np.array(depth[v0:v1, u0:u1], copy=True)))
        else:
            self._frames.append((0, 0, np.zeros((0, 0), dtype=np.uint16)))
        self._uv = uv

    def stack_mm(self) -> np.ndarray:
        """(N, 1, k) float, mm: the window's depth at the latest frame's pattern pixels (NaN: no data)."""
        uv = self._uv
        out = np.full((len(self._frames), 1, len(uv)), np.nan)
        for i, (u0, v0, patch) in enumerate(self._frames):
            u, v = uv[:, 0] - u0, uv[:, 1] - v0
            inside = (u >= 0) & (v >= 0) & (u < patch.shape[1]) & (v < patch.shape[0])
            raw = patch[v[inside], u[inside]]
            out[i, 0, inside] = np.where(raw > 0, raw * self.scale_mm, np.nan)
        return out

    def noise(self) -> TemporalNoise | None:
        """The temporal noise over the window (``None`` before two frames or without pattern pixels)."""
        if len(self._frames) < 2 or not len(self._uv):
            return None
        return temporal_noise(self.stack_mm(), tolerances=self.tolerances)


def temporal_due(evaluated: int, window: int, every: int) -> bool:
    """Whether the temporal noise is computed at this many evaluated frames.

    From :data:`TEMPORAL_MIN_FRAMES` on: at 3, 6, 12, 24... frames while the
    window fills, when it is full, then every ``every`` frames.

    >>> [n for n in range(1, 70) if temporal_due(n, 30, 30)]
    [3, 6, 12, 24, 30, 60]
    """
    if evaluated < TEMPORAL_MIN_FRAMES:
        return False
    doubling = evaluated % TEMPORAL_MIN_FRAMES == 0 and ((evaluated // TEMPORAL_MIN_FRAMES) & (
        evaluated // TEMPORAL_MIN_FRAMES - 1)) == 0
    return evaluated % every == 0 or evaluated == window or (evaluated < window and doubling)


def fill_rate(depth: np.ndarray, uv: np.ndarray) -> float | None:
    """Share of the pattern's pixels ``uv`` ((k, 2) int, px) with depth in ``depth`` ((h, w)); None without pixels."""
    if not len(uv):
        return None
    return float(np.count_nonzero(depth[uv[:, 1], uv[:, 0]])) / len(uv)
