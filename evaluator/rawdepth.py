"""What a session of raw frames saves: their 16-bit depth turned into millimetres only where it is read.

A camera or a recording delivers raw 16-bit depth aligned to colour
(:class:`~depthfix.sequence.Frame`). The shape stages read it in two places
only: inside the markers (for the 3D corners) and inside the crop's pixel
rectangle. :class:`RawDepth` converts just those rectangles, into one buffer
reused from frame to frame (NaN elsewhere), with the arithmetic of
:func:`depthfix.capture.depth_to_mm`, so the millimetres are the same. The
engine, :class:`~depthfix.evaluator.engine.FrameEvaluator`, uses it for raw
frames when no stage needs the whole frame (the metrology stage does).

>>> import numpy as np
>>> raw = np.array([[0, 1000, 2000], [3000, 4000, 5000]], dtype=np.uint16)
>>> depth = RawDepth()
>>> mm = depth.start(raw, 0.1)
>>> depth.fill((1, 0, 3, 1))
>>> mm.tolist()
[[nan, 100.0, 200.0], [nan, nan, nan]]
>>> depth.fill(marker_rect(np.array([[0.5, 0.5], [1.5, 0.5], [1.5, 1.5], [0.5, 1.5]]), grow_px=0))
>>> bool(np.isnan(mm[0, 0])), float(mm[1, 1])
(True, 400.0)
"""

from __future__ import annotations

import numpy as np

from depthfix.evaluator.cloud import Rect

__all__ = ["RawDepth", "marker_rect"]


def marker_rect(corners_px: np.ndarray, grow_px: int) -> Rect:
    """The pixel rectangle ``(u0, v0, u1, v1)`` holding a marker's corners, grown by ``grow_px`` on every side.

    Parameters
    ----------
    corners_px : (4, 2) float, px
    grow_px : int
    """
    q = corners_px
    return (int(np.floor(q[:, 0].min())) - grow_px, int(np.floor(q[:, 1].min())) - grow_px,
            int(np.ceil(q[:, 0].max())) + 1 + grow_px, int(np.ceil(q[:, 1].max())) + 1 + grow_px)


class RawDepth:
    """A raw depth frame in mm, converted rectangle by rectangle into one reused buffer (NaN elsewhere).

    Attributes
    ----------
    mm : (h, w) float or None, mm
        The buffer (``None`` before the first frame).
    written : list of Rect
        The rectangles converted for the current frame.
    """

    def __init__(self) -> None:
        self.mm: np.ndarray | None = None
        self.written: list[Rect] = []
        self.raw = np.zeros((0, 0), dtype=np.uint16)
        self.scale_mm = 0.0

    def start(self, raw: np.ndarray, scale_mm: float) -> np.ndarray:
        """Start a frame: every pixel of the buffer is NaN again; returns the buffer.

        Parameters
        ----------
        raw : (h, w) uint16
            Depth units.
        scale_mm : float
            Millimetres per unit.
        """
        if self.mm is None or self.mm.shape != raw.shape:
            self.mm = np.full(raw.shape, np.nan)
        else:
            for u0, v0, u1, v1 in self.written:
                self.mm[v0:v1, u0:u1] = np.nan
        self.written = []
        self.raw, self.scale_mm = raw, scale_mm
        return self.mm

    def fill(self, rect: Rect) -> None:
        """Convert the pixels of ``rect`` (``(u0, v0, u1, v1)``, clipped to the frame) into the buffer."""
        h, w = self.raw.shape
        u0, v0, u1, v1 = max(0, rect[0]), max(0, rect[1]), min(w, rect[2]), min(h, rect[3])
        if u1 <= u0 or v1 <= v0:
            return
        r = self.raw[v0:v1, u0:u1]
        assert self.mm is not None
        # the same arithmetic as depthfix.capture.depth_to_mm, so the same millimetres
        self.mm[v0:v1, u0:u1] = np.where(r > 0, r.astype(np.float64) * self.scale_mm, np.nan)
        self.written.append((u0, v0, u1, v1))
