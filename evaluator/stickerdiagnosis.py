"""Swapped or turned stickers: a failed registration explained from the image alone.

The markers all lie on the backplate's front face, so their detected corners
and the bundle's squares are related by one homography. When the corners fit
one only after exchanging stickers between their squares, or after turning a
sticker by a multiple of 90 degrees in its square, :func:`diagnose_markers`
says which; :func:`depthfix.evaluator.registration.register` adds what it finds
to its refusal, with :data:`STICKER_HINT` as the hint.
"""

from __future__ import annotations

import itertools

import cv2
import numpy as np

from depthfix.bundle import Bundle
from depthfix.camera import Intrinsics
from depthfix.evaluator.markers import Detection

__all__ = ["STICKER_HINT", "diagnose_markers"]

STICKER_HINT = ("place each sticker in its own square, this edge up, as stickers.pdf shows; or, if the fixture "
                "was built with these ids on purpose, give its bundle (--fixture)")
"""The hint of a refusal that swapped or turned stickers explain."""


def _normalised(pixels: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """(n, 2) pixels -> (n, 2) undistorted normalised image coordinates (x / z, y / z)."""
    return intrinsics.normalized(np.asarray(pixels, dtype=float).reshape(-1, 2))


def _plane_fit_px(model_xy: np.ndarray, image_xy: np.ndarray, focal_px: float) -> float:
    """RMS residual, px, of the homography that best maps the front-face points onto the image."""
    h, _ = cv2.findHomography(model_xy, image_xy, 0)
    if h is None:
        return float("inf")
    proj = cv2.perspectiveTransform(model_xy.reshape(-1, 1, 2), h).reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum((proj - image_xy) ** 2, axis=1)))) * focal_px


def diagnose_markers(detection: Detection, bundle: Bundle, intrinsics: Intrinsics,
                     limit_px: float) -> list[str]:
    """Explain a failed registration by swapped or turned stickers, from the image alone.

    The markers all lie on the backplate's front face, so their corners and
    the image are related by one homography. When the detected corners fit
    one only after exchanging some stickers between their squares, or after
    turning a sticker by a multiple of 90 degrees in its square, this says so.

    Parameters
    ----------
    detection : Detection
    bundle : Bundle
    intrinsics : Intrinsics
    limit_px : float, px
        A rearrangement explains the image when its homography leaves at
        most this RMS residual (and the arrangement as detected does not).

    Returns
    -------
    list of str
        The explanations found (empty when the stickers sit where the bundle
        says, or nothing simple explains the image).

    Examples
    --------
    >>> from depthfix.bundle import load_bundle
    >>> from depthfix.capture import read_capture
    >>> from depthfix.evaluator.markers import DetectedMarker, detect_markers
    >>> bundle, capture = load_bundle(bundle_path), read_capture(capture_path)
    >>> det = detect_markers(capture.color, bundle)
    >>> diagnose_markers(det, bundle, capture.intrinsics, limit_px=2.0)
    []
    >>> swapped = Detection(tuple(DetectedMarker(m.id, det.markers[(i + 1) % 2 if i < 2 else i].corners_px)
    ...                           for i, m in enumerate(det.markers)), (), (), (), det.image_size)
    >>> diagnose_markers(swapped, bundle, capture.intrinsics, limit_px=2.0)  # doctest: +ELLIPSIS
    ["the stickers of markers 123 and 231 are swapped: ..."]
    """
    markers = detection.markers
    if len(markers) < 2:
        return []
    squares = {m.id: m.corners_mm[:, :2] for m in bundle.markers}
    image = [_normalised(m.corners_px, intrinsics) for m in markers]
    focal = 0.5 * (intrinsics.fx + intrinsics.fy)

    def fit(assign: tuple[int, ...], turns: tuple[int, ...]) -> float:
        model = np.concatenate([np.roll(squares[s], -k, axis=0) for s, k in zip(assign, turns, strict=True)])
        return _plane_fit_px(model, np.concatenate(image), focal)

    ids = tuple(m.id for m in markers)
    none = (0,) * len(markers)
    if fit(ids, none) <= limit_px:
        return []
    best = min(itertools.permutations(squares, len(markers)), key=lambda a: fit(a, none))
    turns = list(none)
    for j in range(len(markers)):  # then each sticker's turn, the others held
        turns[j] = min(range(4), key=lambda k, j=j: fit(best, (*turns[:j], k, *turns[j + 1:])))
    if fit(best, tuple(turns)) > limit_px:
        return []
    out = []
    moved = [(i, s) for i, s in zip(ids, best, strict=True) if i != s]
    pairs = {tuple(sorted((i, s))) for i, s in moved if dict(moved).get(s) == i}
    for a, b in sorted(pairs):
        out.append(f"the stickers of markers {a} and {b} are swapped: with them exchanged, the corners fit the "
                   f"fixture's front face to {fit(best, tuple(turns)):.2f} px")
    for i, s in moved:
        if tuple(sorted((i, s))) not in pairs:
            out.append(f"the sticker of marker {i} sits in the square of marker {s}")
    for i, k in zip(ids, turns, strict=True):
        if k:
            out.append(f"the sticker of marker {i} is turned {90 * k} degrees clockwise in its square (as the camera "
                       "sees it)")
    return out
