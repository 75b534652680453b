"""Marker tracking through a sequence: search near the last frame's markers, the whole frame when one is lost.

A full-frame ArUco detection of a 1280 x 720 image scans every pixel at three
adaptive thresholds. Between frames of a sequence the markers move a few
pixels, so :class:`MarkerTracker` looks for each marker only in a window
around where it was in the previous frame, grown by a margin that covers the
motion, and falls back to the whole frame (:func:`detect_markers`) when the
previous frame lacked one of the bundle's markers or a marker is not found in
its window (occluded, out of view, or moved further than the margin).

The windowed detection gives the same corners as the full-frame one: each
window is detected with the same detector (:func:`detect_markers`, without
refinement), and its corners are refined from the square's edges
(:func:`refine_quads`, all windows in one pass, through the lens at each window's place in the
frame) exactly as the full frame's (through a lens, to 1e-5 px: a window's ideal quad differs from the
frame's by round-off, which can move a sample across one of ``cv2.remap``'s 1/32 px steps). ArUco's thresholding,
contours and subpixel corners only look a few pixels around the marker, and
every window keeps at least ``MIN_MARGIN_PX`` of image around it, so they see
the same pixels. What a window cannot see is reported differently: stray ids
and duplicates elsewhere in the image are only found by full-frame
detections.

>>> import cv2
>>> from depthfix.bundle import load_bundle
>>> from depthfix.images import read_image_file
>>> bundle = load_bundle(bundle_path)
>>> image = read_image_file(os.path.join(capture_path, "color.png"))
>>> tracker = MarkerTracker(bundle)
>>> [tracker.track(image).full_frame for _ in range(3)]
[True, False, False]
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from depthfix.aruco import dictionary
from depthfix.bundle import Bundle
from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError
from depthfix.evaluator.edgerefine import refine_quads
from depthfix.evaluator.markers import DetectedMarker, Detection, detect_markers, gray_image, require_markers
from depthfix.tolerances import DEFAULT_TOLERANCES, Tolerances

__all__ = ["MIN_MARGIN_PX", "MOTION_FRACTION", "MarkerTracker", "TrackingStep"]

MIN_MARGIN_PX = 32
"""Least image kept around a marker's last position, px: more than ArUco's largest thresholding
window (23 px) and the corner refinement's reach, so a window sees what the full frame sees."""

MOTION_FRACTION = 1.0
"""The window also grows by this many marker sides, for the motion between two frames."""


@dataclass(frozen=True)
class TrackingStep:
    """One frame's markers and how they were found.

    Attributes
    ----------
    detection : Detection
        As :func:`~depthfix.evaluator.markers.detect_markers` gives it.
    full_frame : bool
        The whole image was searched.
    reason : str or None
        Why (``None`` for a windowed search): the first frame, or the markers
        the windows lost.
    """

    detection: Detection
    full_frame: bool
    reason: str | None = None


class MarkerTracker:
    """Find a bundle's markers frame after frame (see the module docstring).

    Parameters
    ----------
    bundle : Bundle
    tolerances : Tolerances
        ``min_markers``.
    margin_px : int
        Least margin around a marker's last position, px (at least
        ``MIN_MARGIN_PX``).
    motion_fraction : float
        Extra margin in marker sides.

    Attributes
    ----------
    full_frames, windowed_frames : int
        How many frames were searched each way.
    """

    def __init__(self, bundle: Bundle, tolerances: Tolerances = DEFAULT_TOLERANCES, margin_px: int = MIN_MARGIN_PX,
                 motion_fraction: float = MOTION_FRACTION) -> None:
        self.bundle = bundle
        self.tolerances = tolerances
        self.margin_px = max(int(margin_px), MIN_MARGIN_PX)
        self.motion_fraction = float(motion_fraction)
        self.cells = dictionary(bundle.dictionary).markerSize + 2
        self.wanted = tuple(m.id for m in bundle.markers)
        self.previous: Detection | None = None
        self.full_frames = 0
        self.windowed_frames = 0

    def reset(self) -> None:
        """Forget the last frame: the next one is searched whole."""
        self.previous = None

    def _window(self, quad: np.ndarray, width: int, height: int) -> tuple[int, int, int, int]:
        side = float(np.mean(np.linalg.norm(np.roll(quad, -1, axis=0) - quad, axis=1)))
        margin = max(self.margin_px, self.motion_fraction * side)
        lo = np.floor(quad.min(axis=0) - margin).astype(int)
        hi = np.ceil(quad.max(axis=0) + margin).astype(int) + 1
        return max(0, lo[0]), max(0, lo[1]), min(width, hi[0]), min(height, hi[1])

    def _windowed(self, image: np.ndarray, previous: Detection,
                  intrinsics: Intrinsics | None) -> tuple[dict[int, np.ndarray], list[int]]:
        h, w = image.shape[:2]
        windows, grays, quads, lost = [], [], [], []
        for m in previous.markers:
            u0, v0, u1, v1 = self._window(m.corners_px, w, h)
            gray = gray_image(image[v0:v1, u0:u1])
            det = detect_markers(gray, self.bundle, self.tolerances, require=False, refine=False)
            found = [d.corners_px for d in det.markers if d.id == m.id]
            if not found or m.id in det.duplicate_ids:
                lost.append(m.id)
                continue
            windows.append((m.id, u0, v0))
            grays.append(gray)
            quads.append(found[0])
        # every window's corners refined from its own pixels, in one pass (refine_quads)
        refined = refine_quads(grays, quads, self.cells, intrinsics=intrinsics,
                               origins=np.array([(u0, v0) for _, u0, v0 in windows], dtype=float)) if quads else []
        return {mid: q + np.array([u0, v0], dtype=float) for (mid, u0, v0), q in zip(windows, refined, strict=True)}, \
            lost

    def track(self, image: np.ndarray, require: bool = True, *, intrinsics: Intrinsics | None = None) -> TrackingStep:
        """The markers of the next frame.

        Parameters
        ----------
        image : (h, w, 3) uint8 RGB, (h, w, 4) uint8 RGBA or (h, w) uint8
        require : bool
            Raise, as :func:`detect_markers` does, when fewer than
            ``tolerances.min_markers`` markers are found.
        intrinsics : Intrinsics, optional
            The image's camera: with a lens that moves pixels the corners are
            refined in ideal coordinates, windows as the full frame
            (:func:`detect_markers`).

        Returns
        -------
        TrackingStep

        Raises
        ------
        DepthfixError
            With ``require``, too few markers (the tracker then starts afresh).
        """
        img = np.asarray(image)
        if img.ndim not in (2, 3) or img.dtype != np.uint8:
            raise DepthfixError(f"image has shape {img.shape} and type {img.dtype}; expected an 8-bit image")
        if intrinsics is not None and (intrinsics.width, intrinsics.height) != (img.shape[1], img.shape[0]):
            raise DepthfixError(f"the image is {img.shape[1]}x{img.shape[0]} but the intrinsics say "
                                f"{intrinsics.width}x{intrinsics.height}", hint="give the intrinsics of this image")
        prev = self.previous
        reason = None
        if prev is None:
            reason = "first frame"
        elif prev.missing_ids:
            reason = "marker " + ", ".join(str(i) for i in prev.missing_ids) + " was missing"
        elif prev.image_size != (img.shape[1], img.shape[0]):
            reason = "the image size changed"
        else:
            found, lost = self._windowed(img, prev, intrinsics)
            if not lost:
                det = Detection(markers=tuple(DetectedMarker(i, found[i]) for i in self.wanted),
                                missing_ids=(), stray_ids=(), duplicate_ids=(),
                                image_size=(img.shape[1], img.shape[0]))
                self.previous = det
                self.windowed_frames += 1
                return TrackingStep(det, full_frame=False)
            reason = "lost marker " + ", ".join(str(i) for i in lost) + " near its last position"
        self.full_frames += 1
        try:
            det = detect_markers(img, self.bundle, self.tolerances, require=False, intrinsics=intrinsics)
        finally:
            self.previous = None
        self.previous = det
        if require:
            try:
                require_markers(det, det.ids, self.bundle, self.tolerances)
            except DepthfixError:
                self.previous = None
                raise
        return TrackingStep(det, full_frame=True, reason=reason)
