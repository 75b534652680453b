"""The kept pixels of a sequence's evaluated frames, compact, for its temporal statistics.

:class:`FrameStack` keeps each evaluated frame's depth (raw 16-bit units, 0
for none) and colour inside the kept rectangle (see
:mod:`depthfix.evaluator.sequences`), in the order the frames are added, so
the stack of the kept frames is a view and the temporal statistics
(:mod:`depthfix.evaluator.metrology.temporal`) read it in blocks of rows without a
copy. It holds :func:`stack_bytes_per_frame` bytes a frame: 5 a pixel for
colour frames (2 of depth, 3 of colour), where a float64 depth stack held 11.
"""

from __future__ import annotations

from bisect import insort

import numpy as np

from depthfix.capture import Capture
from depthfix.errors import DepthfixError
from depthfix.evaluator.metrology import temporal
from depthfix.evaluator.metrology.colourmedian import colour_median
from depthfix.evaluator.metrology.temporal import min_valid_frames, temporal_median
from depthfix.evaluator.options import EvaluateOptions
from depthfix.forkhalf import shared_zeros
from depthfix.limits import Limits
from depthfix.sequence import Frame

__all__ = ["FrameStack", "stack_bytes_per_frame"]


class FrameStack:
    """The kept rectangle of each evaluated frame: raw depth units (uint16, 0 for none) and colour.

    Parameters
    ----------
    n : int
        Frames of the sequence (the most it can keep).
    rect : (u0, v0, u1, v1)
        The kept rectangle, pixels.
    first : Capture
        The first frame evaluated: the image size, colour outside the
        rectangle, intrinsics (the depth scale) and truth of the median frame.
    limits : Limits
        ``max_sequence_bytes``.

    Raises
    ------
    DepthfixError
        When ``n`` frames would exceed ``limits.max_sequence_bytes``.
    """

    def __init__(self, n: int, rect: tuple[int, int, int, int], first: Capture, limits: Limits) -> None:
        u0, v0, u1, v1 = rect
        colour_shape = first.color.shape[2:]
        per_frame = stack_bytes_per_frame(rect, first.color)
        if n * per_frame > limits.max_sequence_bytes:
            raise DepthfixError(f"the sequence's {n} frames need {n * per_frame / 1e9:.1f} GB for the temporal "
                                f"statistics; at most {limits.max_sequence_bytes / 1e9:.1f} GB",
                                hint="evaluate one frame with --frame K, or import fewer frames "
                                     "(depthfix import --frames N)")
        self.rect = rect
        self.scale_mm = first.intrinsics.depth_scale * 1000.0  # as depthfix.capture.depth_to_mm
        self.raw = shared_zeros((n, v1 - v0, u1 - u0), np.uint16)
        self.color = shared_zeros((n, v1 - v0, u1 - u0, *colour_shape), np.uint8)
        self.first = first
        self.kept: list[int] = []
        self._slot: dict[int, int] = {}
        self._packed = False

    def add(self, k: int, capture: Capture | Frame) -> None:
        """Keep frame ``k``'s rectangle: its depth in raw units.

        A :class:`~depthfix.sequence.Frame` (:meth:`~depthfix.sequence.Sequence.raw_frame`) is kept as it
        is; a capture's depth is converted back and checked (exact: it was ``raw x scale_mm``).
        """
        self._writable(k)
        u0, v0, u1, v1 = self.rect
        if isinstance(capture, Frame):
            raw = capture.depth[v0:v1, u0:u1]
        else:
            assert capture.depth_mm is not None
            d = capture.depth_mm[v0:v1, u0:u1]
            finite = np.isfinite(d)
            raw = np.rint(np.divide(d, self.scale_mm, where=finite, out=np.zeros(d.shape))).astype(np.uint16)
            if not np.array_equal(np.where(raw > 0, raw * self.scale_mm, np.nan), d, equal_nan=True):
                raise DepthfixError(f"frame {k}'s depth is not a whole number of depth units of {self.scale_mm:g} mm",
                                    hint="sequence frames are 16-bit depth images times the depth scale")
        self.raw[k] = raw
        self.color[k] = capture.color[v0:v1, u0:u1]
        self.adopt(k)

    def adopt(self, k: int) -> None:
        """Keep frame ``k``, whose rectangle a forked process sharing this stack wrote (:meth:`add` there)."""
        self._writable(k)
        if k not in self._slot:
            insort(self.kept, k)
            self._slot[k] = k

    def _writable(self, k: int) -> None:
        if self._packed:
            raise RuntimeError("frames are added before the stack is read")
        if not 0 <= k < len(self.raw):
            raise IndexError(f"frame {k} of a stack of {len(self.raw)}")

    def _pack(self) -> None:
        """Move the kept frames into the first slots, in order (once: the stack is read from then on)."""
        if self._packed:
            return
        for slot, k in enumerate(self.kept):  # slot <= k: slot ``slot``'s own frame has moved already
            if slot != k:
                self.raw[slot] = self.raw[k]
                self.color[slot] = self.color[k]
            self._slot[k] = slot
        self._packed = True

    @property
    def kept_raw(self) -> np.ndarray:
        """(m, h, w) uint16: the kept frames' raw depth (a view)."""
        self._pack()
        return self.raw[:len(self.kept)]

    def full_depth(self, k: int, out: np.ndarray | None = None) -> np.ndarray:
        """(h, w) float, mm: frame ``k``'s depth in the kept rectangle, NaN elsewhere.

        ``out``: an array a previous call returned, written over (its NaN outside the rectangle kept).
        """
        self._pack()
        u0, v0, u1, v1 = self.rect
        if out is None:
            out = np.full(self.first.depth_mm.shape, np.nan)  # type: ignore[union-attr]
        raw = self.raw[self._slot[k]]
        out[v0:v1, u0:u1] = np.where(raw > 0, raw * self.scale_mm, np.nan)
        return out

    def median_capture(self, options: EvaluateOptions) -> Capture:
        """The temporal-median frame over the kept frames (see the module docstring)."""
        self._pack()
        u0, v0, u1, _ = self.rect
        m = len(self.kept)
        need = min(min_valid_frames(m, options.tolerances), m)
        depth = np.full(self.first.depth_mm.shape, np.nan)  # type: ignore[union-attr]
        color = self.first.color.copy()
        rows, width = self.raw.shape[1:]
        depth[v0:v0 + rows, u0:u1] = temporal_median(self.kept_raw, need, scale_mm=self.scale_mm)
        values = m * width * int(np.prod(self.color.shape[3:], dtype=int))  # a row of the colour stack
        step = max(1, temporal.BLOCK_VALUES // max(1, values))  # blocks as the depth's
        for r in range(0, rows, step):
            e = min(r + step, rows)
            color[v0 + r:v0 + e, u0:u1] = colour_median(self.color[:m, r:e])
        return Capture(color=color, depth_mm=depth, intrinsics=self.first.intrinsics, truth=self.first.truth,
                       source=None, timestamp_s=self.first.timestamp_s)


def stack_bytes_per_frame(rect: tuple[int, int, int, int], color: np.ndarray) -> int:
    """Bytes a sequence keeps per frame: 2 of raw depth and the colour's per pixel of the kept rectangle."""
    u0, v0, u1, v1 = rect
    return (u1 - u0) * (v1 - v0) * (2 + int(np.prod(color.shape[2:], dtype=int)))
