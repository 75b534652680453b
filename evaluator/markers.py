"""Detect a bundle's ArUco markers in a colour, grayscale or IR image.

Detection uses OpenCV's :class:`cv2.aruco.ArucoDetector` with subpixel corner
refinement and the dictionary named in ``fixture.json``. Markers whose ids are
not the bundle's are ignored and reported as *stray*; fewer than
``Tolerances.min_markers`` of the bundle's markers is an error that lists what
was seen. Corners follow OpenCV's pixel-centre convention and order (the
marker's own top-left, top-right, bottom-right, bottom-left).

OpenCV's subpixel corners are biased toward the marker's inside (0.5 px on our
simulated captures, 0.3 mm at 610 mm), so each corner is then refined from the
square's four outer edges, through the camera's lens when one is given
(:mod:`depthfix.evaluator.edgerefine`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import cv2
import numpy as np

from depthfix.aruco import dictionary
from depthfix.bundle import Bundle
from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError
from depthfix.evaluator.edgerefine import refine_quads
from depthfix.tolerances import DEFAULT_TOLERANCES, Tolerances

__all__ = ["DetectedMarker", "Detection", "MarkerSearch", "detect_markers", "gray_image", "require_markers",
           "search_markers"]


@dataclass(frozen=True)
class DetectedMarker:
    """One of the bundle's markers as found in the image.

    Attributes
    ----------
    id : int
        Dictionary id.
    corners_px : (4, 2) float, px
        Subpixel corners in OpenCV order, pixel-centre convention.
    """

    id: int
    corners_px: np.ndarray = field(repr=False)

    @property
    def area_px2(self) -> float:
        """Area of the corner quadrilateral, px²."""
        x, y = self.corners_px[:, 0], self.corners_px[:, 1]
        return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


@dataclass(frozen=True)
class Detection:
    """What the detector found.

    Attributes
    ----------
    markers : tuple of DetectedMarker
        The bundle's markers that were found, in ``fixture.json`` order.
    missing_ids : tuple of int
        The bundle's markers that were not found.
    stray_ids : tuple of int
        Ids found that are not the bundle's (ignored).
    duplicate_ids : tuple of int
        Bundle ids found more than once; the largest quadrilateral is kept.
    image_size : (int, int)
        Width and height of the image, px.
    """

    markers: tuple[DetectedMarker, ...]
    missing_ids: tuple[int, ...]
    stray_ids: tuple[int, ...]
    duplicate_ids: tuple[int, ...]
    image_size: tuple[int, int]

    @property
    def ids(self) -> tuple[int, ...]:
        """Ids of the bundle's markers that were found."""
        return tuple(m.id for m in self.markers)

    def marker(self, marker_id: int) -> DetectedMarker:
        """The detected marker with id ``marker_id``."""
        for m in self.markers:
            if m.id == marker_id:
                return m
        raise KeyError(marker_id)

    def notes(self) -> list[str]:
        """Human-readable remarks: stray, duplicate and missing ids."""
        out = []
        if self.missing_ids:
            out.append("not detected: " + _ids(self.missing_ids))
        if self.stray_ids:
            out.append(f"ignored ids that are not this fixture's: {_ids(self.stray_ids)}")
        if self.duplicate_ids:
            out.append(f"detected more than once (kept the largest): {_ids(self.duplicate_ids)}")
        return out

    def to_json(self) -> dict[str, object]:
        """A JSON-ready summary."""
        return {
            "markers": [{"id": m.id, "corners_px": np.round(m.corners_px, 4).tolist()} for m in self.markers],
            "missing_ids": list(self.missing_ids),
            "stray_ids": list(self.stray_ids),
            "duplicate_ids": list(self.duplicate_ids),
        }


def _ids(ids: Iterable[int]) -> str:
    return ", ".join(str(i) for i in ids) or "none"


def gray_image(image: np.ndarray) -> np.ndarray:
    """An image as contiguous 8-bit gray: (h, w), (h, w, 1), RGB (h, w, 3) or RGBA (h, w, 4) in.

    Parameters
    ----------
    image : (h, w) or (h, w, c) uint8 array

    Returns
    -------
    (h, w) uint8 array

    Raises
    ------
    DepthfixError
        For another shape or a dtype other than uint8.
    """
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 3 and img.shape[2] in (3, 4):
        code = cv2.COLOR_RGB2GRAY if img.shape[2] == 3 else cv2.COLOR_RGBA2GRAY
        img = cv2.cvtColor(np.ascontiguousarray(img), code)
    if img.ndim != 2:
        raise DepthfixError(f"image has shape {img.shape}; expected (h, w) gray or (h, w, 3) colour")
    if img.dtype != np.uint8:
        raise DepthfixError(f"image is {img.dtype}, not 8-bit", hint="convert the frame to 8-bit")
    return np.ascontiguousarray(img)



@dataclass(frozen=True, eq=False)
class MarkerSearch:
    """OpenCV's search of one image for a bundle's markers: where :func:`detect_markers` starts.

    Its work is native code that releases the GIL, so a sequence's read-ahead
    thread searches each frame while the frame before is evaluated.

    Attributes
    ----------
    gray : (h, w) uint8
        The image searched (:func:`gray_image`).
    intensity : (h, w) float32 or None
        ``gray`` as float32, what the corners are refined on (None when no
        wanted marker was found, or the search was made with ``refine=False``).
    dictionary : str
        The bundle's dictionary.
    wanted : tuple of int
        The bundle's marker ids, in its order.
    quads : dict
        ``{id: (4, 2) float px}``: each wanted marker's corners before they
        are refined (the largest of duplicates).
    stray_ids, duplicate_ids : frozenset of int
        Ids seen that the bundle lacks; wanted ids seen more than once.
    """

    gray: np.ndarray = field(repr=False)
    intensity: np.ndarray | None = field(repr=False)
    dictionary: str
    wanted: tuple[int, ...]
    quads: dict[int, np.ndarray] = field(repr=False)
    stray_ids: frozenset[int]
    duplicate_ids: frozenset[int]

    def serves(self, bundle: Bundle, shape: tuple[int, ...]) -> bool:
        """Whether this is the search of an image of ``shape`` (h, w, ...) for ``bundle``'s markers."""
        return (self.dictionary == bundle.dictionary and self.wanted == tuple(m.id for m in bundle.markers)
                and self.gray.shape == tuple(shape[:2]))


def search_markers(image: np.ndarray, bundle: Bundle, *, refine: bool = True) -> MarkerSearch:
    """OpenCV's detection of ``bundle``'s markers in ``image`` (any layout :func:`gray_image` takes).

    Parameters
    ----------
    image : (h, w), (h, w, 1), (h, w, 3) or (h, w, 4) uint8
    bundle : Bundle
    refine : bool
        Make the float32 image the corners are refined on (``intensity``),
        for a :func:`detect_markers` that refines them.

    Returns
    -------
    MarkerSearch

    Examples
    --------
    >>> from depthfix.bundle import load_bundle
    >>> from depthfix.capture import read_capture
    >>> bundle, capture = load_bundle(bundle_path), read_capture(capture_path)
    >>> found = search_markers(capture.color, bundle)
    >>> sorted(found.quads), sorted(found.stray_ids)
    ([114, 123, 141, 231], [])
    """
    gray = gray_image(image)
    d = dictionary(bundle.dictionary)
    wanted = tuple(m.id for m in bundle.markers)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.cornerRefinementWinSize = 5
    params.cornerRefinementMaxIterations = 50
    params.cornerRefinementMinAccuracy = 0.001
    corners, ids, _ = cv2.aruco.ArucoDetector(d, params).detectMarkers(gray)
    found: dict[int, np.ndarray] = {}
    stray: set[int] = set()
    dup: set[int] = set()
    for c, i in zip(corners, [] if ids is None else ids.reshape(-1), strict=False):
        mid = int(i)
        quad = np.asarray(c, dtype=float).reshape(4, 2)
        if mid not in wanted:
            stray.add(mid)
            continue
        if mid in found:
            dup.add(mid)
            if DetectedMarker(mid, quad).area_px2 <= DetectedMarker(mid, found[mid]).area_px2:
                continue
        found[mid] = quad
    intensity = gray.astype(np.float32) if refine and found else None  # here, so that a read-ahead thread makes it
    return MarkerSearch(gray, intensity, bundle.dictionary, wanted, found, frozenset(stray), frozenset(dup))


def detect_markers(image: np.ndarray, bundle: Bundle, tolerances: Tolerances = DEFAULT_TOLERANCES,
                   require: bool = True, refine: bool = True, *, intrinsics: Intrinsics | None = None,
                   search: MarkerSearch | None = None) -> Detection:
    """Detect the bundle's markers with subpixel corners.

    Parameters
    ----------
    image : (h, w, 3) uint8 RGB, (h, w, 4) uint8 RGBA or (h, w) uint8
        Colour, grayscale or IR frame.
    bundle : Bundle
        Gives the dictionary and the marker ids.
    tolerances : Tolerances
        ``min_markers`` is the least number of bundle markers required.
    require : bool
        Raise when fewer than ``tolerances.min_markers`` markers are found.
    refine : bool
        Refine the corners from the square's edges (:func:`~depthfix.evaluator.edgerefine.refine_quads`).
    intrinsics : Intrinsics, optional
        The image's camera. With a lens model that moves pixels the edges are
        fitted where they are straight, in ideal coordinates; without it they
        are fitted in the image's pixels (biased by the edges' curvature
        under distortion). The corners are observed pixels either way.
    search : MarkerSearch, optional
        :func:`search_markers` of this image and bundle, made beforehand
        (e.g. in another thread): used instead of searching again. One that
        does not :meth:`~MarkerSearch.serves` them is ignored.

    Returns
    -------
    Detection

    Raises
    ------
    DepthfixError
        With ``require``, when too few of the bundle's markers are found; the
        message names the missing ones and every id seen. Intrinsics of
        another image size.

    Examples
    --------
    >>> from depthfix.bundle import load_bundle
    >>> from depthfix.capture import read_capture
    >>> bundle, capture = load_bundle(bundle_path), read_capture(capture_path)
    >>> det = detect_markers(capture.color, bundle)
    >>> det.ids, det.missing_ids, det.stray_ids
    ((231, 123, 114, 141), (), ())
    >>> det.marker(231).corners_px.shape
    (4, 2)
    >>> detect_markers(np.full((480, 640), 200, np.uint8), bundle)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    depthfix.errors.DepthfixError: only 0 of the 4 markers of fixture 'vertical-cylinders' are usable; ...
    """
    if search is None or not search.serves(bundle, np.shape(image)):
        search = search_markers(image, bundle, refine=refine)
    gray = search.gray
    if intrinsics is not None and (intrinsics.width, intrinsics.height) != (gray.shape[1], gray.shape[0]):
        raise DepthfixError(f"the image is {gray.shape[1]}x{gray.shape[0]} but the intrinsics say "
                            f"{intrinsics.width}x{intrinsics.height}", hint="give the intrinsics of this image")
    d = dictionary(bundle.dictionary)
    found, stray, dup = dict(search.quads), search.stray_ids, search.duplicate_ids
    if refine and found:
        img = search.intensity if search.intensity is not None else gray.astype(np.float32)  # once for every marker
        refined = refine_quads([img] * len(found), list(found.values()), d.markerSize + 2, intrinsics=intrinsics)
        found = dict(zip(found, refined, strict=True))
    wanted = [m.id for m in bundle.markers]
    det = Detection(
        markers=tuple(DetectedMarker(mid, found[mid]) for mid in wanted if mid in found),
        missing_ids=tuple(mid for mid in wanted if mid not in found),
        stray_ids=tuple(sorted(stray)),
        duplicate_ids=tuple(sorted(dup)),
        image_size=(int(gray.shape[1]), int(gray.shape[0])),
    )
    if require:
        require_markers(det, det.ids, bundle, tolerances)
    return det


def require_markers(detection: Detection, usable_ids: Iterable[int], bundle: Bundle,
                    tolerances: Tolerances = DEFAULT_TOLERANCES, reason: str = "not detected") -> None:
    """Raise unless at least ``tolerances.min_markers`` markers are usable.

    Parameters
    ----------
    detection : Detection
    usable_ids : iterable of int
        The ids that survived the caller's checks (detection, depth, ...).
    bundle : Bundle
    tolerances : Tolerances
    reason : str
        Why a detected marker can be unusable, for the message.

    Raises
    ------
    DepthfixError
        Listing the missing markers and every id seen, with a hint.
    """
    usable = [i for i in usable_ids]
    need = tolerances.min_markers
    if len(usable) >= need:
        return
    all_ids = [m.id for m in bundle.markers]
    problems = [f"marker {m.id} ({m.position}) not detected" for m in bundle.markers
                if m.id in detection.missing_ids]
    problems += [f"marker {i} detected but {reason}" for i in detection.ids if i not in usable]
    seen = list(detection.ids) + list(detection.stray_ids)
    problems.append(f"saw {_ids(seen)}" if seen else "saw no ArUco markers at all")
    if detection.stray_ids:
        problems.append(f"ids {_ids(detection.stray_ids)} are not markers of fixture {bundle.name!r} "
                        f"(which uses {_ids(all_ids)} from {bundle.dictionary})")
    if detection.stray_ids and not detection.ids:
        hint = "these are another fixture's markers: is --fixture the right bundle?"
    else:
        hint = ("is a sticker covered, out of view, glared or badly lit? is --fixture the right bundle? "
                "run depthfix detect to see what is found")
    raise DepthfixError(f"only {len(usable)} of the {len(all_ids)} markers of fixture {bundle.name!r} are "
                        f"usable; at least {need} are needed", problems=problems, hint=hint)
