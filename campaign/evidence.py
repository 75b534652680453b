"""One result folder read back for its report: the result, its errors.ply, and the capture and bundle it came from.

Everything is checked as it is read (a ``result.json`` of the wrong shape is
an error naming the key, never a traceback), and every file read is listed,
so that the report is never written over one of them.

>>> locate_capture({"inputs": {"color.png": {"path": "/c/D415/000/color.png"}}})
(PosixPath('/c/D415/000'), None)
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np

from depthfix.bundle import Bundle
from depthfix.camera import Intrinsics
from depthfix.campaign.results import (
    ERRORS_FILE,
    RESULT_FILE,
    RESULT_SCHEMAS,
    SIGMA_FILE,
    SIGMA_PICTURE,
    check_result,
    read_json,
)
from depthfix.errors import DepthfixError
from depthfix.evaluator.headline import upgrade_headline
from depthfix.pose import Pose

__all__ = ["CaptureReport", "load_capture_report", "locate_capture"]


@dataclass(frozen=True, eq=False)
class CaptureReport:
    """Everything the report of one capture shows, read and checked (nothing formatted yet).

    Attributes
    ----------
    folder : Path
        The result folder.
    data : dict
        Its ``result.json``, checked (:func:`~depthfix.campaign.results.check_result`).
    capture : Path
        The capture folder it was measured from.
    color : (h, w, 3) uint8 RGB or (h, w) uint8
        The image the markers were detected on (of the frame evaluated).
    intrinsics : Intrinsics
    bundle : Bundle
    pose : Pose
        The registration.
    points_mm : (n, 3) float, mm
        The cropped points, fixture frame (from ``errors.ply``).
    signed_mm : (n,) float, mm
        Their signed errors.
    detected : dict
        ``{marker id: (4, 2) float px}``.
    inputs : tuple of Path
        Every file and folder the report reads (never to be written over).
    notes : tuple of str
        What the reading noticed (a capture changed since it was evaluated).
    sigma_mm : (h, w) float or None, mm
        A whole sequence's temporal sigma per pixel (from ``temporal_sigma_um.png``,
        placed at its rectangle in the image; NaN without a value).
    """

    folder: Path
    data: dict[str, Any]
    capture: Path
    color: np.ndarray
    intrinsics: Intrinsics
    bundle: Bundle
    pose: Pose
    points_mm: np.ndarray
    signed_mm: np.ndarray
    detected: dict[int, np.ndarray]
    inputs: tuple[Path, ...]
    notes: tuple[str, ...] = ()
    sigma_mm: np.ndarray | None = None


def _recorded_inputs(data: Mapping[str, Any]) -> dict[str, Path]:
    inputs = data.get("inputs")
    if not isinstance(inputs, dict):
        return {}
    return {str(role): Path(e["path"]) for role, e in inputs.items()
            if isinstance(e, dict) and isinstance(e.get("path"), str)}


def locate_capture(data: Mapping[str, Any], capture: str | Path | None = None) -> tuple[Path, str | None]:
    """Where a result's capture is, and which of its frames was evaluated.

    The capture is found from the roles recorded in ``result.json``
    ``inputs`` (:class:`depthfix.capture.CaptureFiles`): a role of a frame or
    sequence capture is a file name relative to the capture folder
    (``color.png``, ``frames/000000/color.png``), so the folder is the recorded
    path without the role; a published capture is its ``ply``.

    Parameters
    ----------
    data : mapping
        ``result.json``.
    capture : path, optional
        The capture, if it moved since evaluation.

    Returns
    -------
    path : Path
        For :func:`depthfix.capture.capture_files`.
    frame : str or None
        The frame folder name of a sequence (``"000002"``), else ``None``.

    >>> locate_capture({"inputs": {"frames/000002/color.png": {"path": "/c/seq/frames/000002/color.png"},
    ...                            "fixture.json": {"path": "/b/fixture.json"}}})
    (PosixPath('/c/seq'), '000002')
    """
    from depthfix.bundle import FIXTURE_FILE
    from depthfix.capture import FRAMES_DIR

    recorded = {role: p for role, p in _recorded_inputs(data).items()
                if role not in (FIXTURE_FILE, "as-built", "reference-scan")}
    roles = {role: PurePosixPath(role).parts for role in recorded}
    frame = next((parts[1] for parts in roles.values() if len(parts) == 3 and parts[0] == FRAMES_DIR), None)
    if capture is not None:
        return Path(capture), frame
    if "ply" in recorded:
        return recorded["ply"], None
    for role, path in recorded.items():
        parts = roles[role]
        if parts and path.parts[-len(parts):] == parts:
            return Path(*path.parts[:-len(parts)]), frame
    raise DepthfixError("result.json records no capture files", hint="pass --capture DIR, the capture folder")


def _detected_corners(reg: Mapping[str, Any], source: str) -> dict[int, np.ndarray]:
    detected: dict[int, np.ndarray] = {}
    corners = reg.get("corners", [])
    if not isinstance(corners, list):
        raise DepthfixError(f"{source}: registration.corners must be a list", hint="re-run the evaluation")
    for i, c in enumerate(corners):
        try:
            ident, k, px = int(c["id"]), int(c["corner"]), np.asarray(c["pixel"], float).reshape(2)
            if not 0 <= k < 4:
                raise ValueError
        except (KeyError, TypeError, ValueError, OverflowError):
            raise DepthfixError(f"{source}: registration.corners[{i}] must hold an id, a corner 0 to 3 and a "
                                "pixel [u, v]", hint="re-run the evaluation") from None
        detected.setdefault(ident, np.full((4, 2), np.nan))[k] = px
    return {k: v for k, v in detected.items() if np.isfinite(v).all()}


def _errors_cloud(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(points_mm, signed_mm)`` of an ``errors.ply`` (the one place here that knows its units)."""
    from depthfix.evaluator.errorsply import read_errors_ply

    ply = read_errors_ply(path)  # millimetres, fixture frame (files written in metres are converted on reading)
    points_mm = np.column_stack((ply["x"], ply["y"], ply["z"])).astype(float)
    return points_mm, np.asarray(ply["scalar_signed_error_mm"], float)


def load_capture_report(result_dir: str | Path, *, capture: str | Path | None = None,
                        fixture: str | Path | None = None) -> CaptureReport:
    """Read and check everything the report of one evaluated capture shows.

    Parameters
    ----------
    result_dir : path
        A folder with ``result.json`` and ``errors.ply``.
    capture : path, optional
        The capture (default: where ``result.json`` says it was); any kind,
        read through :func:`depthfix.capture.capture_files`.
    fixture : path, optional
        The bundle folder (default: where ``result.json`` says it was).

    Raises
    ------
    DepthfixError
        For an unreadable or malformed result, or a capture or bundle that
        cannot be found.
    """
    from depthfix.bundle import FIXTURE_FILE, load_bundle
    from depthfix.capture import capture_files, hash_inputs, read_found

    folder = Path(result_dir)
    source = folder / RESULT_FILE
    data = read_json(source)
    if data.get("schema") not in RESULT_SCHEMAS:
        raise DepthfixError(f"{source} has schema {data.get('schema')!r}, expected "
                            + " or ".join(map(repr, RESULT_SCHEMAS)))
    check_result(data, source)
    data = upgrade_headline(data)  # an older sequence result: its per-frame medians are the headline
    reg = data.get("registration")
    if not isinstance(reg, dict) or not isinstance(reg.get("pose"), dict):
        raise DepthfixError(f"{source} lacks registration.pose", hint="re-run the evaluation")
    pose = Pose.from_json(reg["pose"], f"{source}: registration.pose")
    detected = _detected_corners(reg, str(source))
    path, frame = locate_capture(data, capture)
    try:
        found = capture_files(path)
        index = found.frames.index(frame) if frame in found.frames else (0 if found.kind == "sequence" else None)
        found = capture_files(path, frame=index) if index is not None else found
        cap = read_found(found)
    except DepthfixError as exc:
        raise DepthfixError(f"the capture of {folder} is not where result.json says ({path}): {exc.message}",
                            hint="pass --capture DIR, the capture folder") from None
    recorded = data.get("inputs") if isinstance(data.get("inputs"), dict) else {}
    changed = [role for role, e in hash_inputs(found.files).items()
               if isinstance(recorded.get(role), dict) and recorded[role].get("sha256") != e["sha256"]]
    bundle_root = Path(fixture) if fixture is not None else _recorded_inputs(data).get(FIXTURE_FILE, Path()).parent
    bundle = load_bundle(bundle_root)
    points_mm, signed = _errors_cloud(folder / ERRORS_FILE)
    notes = (f"the capture's {', '.join(changed)} changed since it was evaluated",) if changed else ()
    sigma = _sigma_map(folder, data, cap.intrinsics, str(source))
    read = (source, folder / ERRORS_FILE, *((folder / SIGMA_FILE, folder / SIGMA_PICTURE) if sigma is not None else ()),
            *found.files.values(), bundle.root)
    return CaptureReport(folder=folder, data=data, capture=found.root, color=cap.color, intrinsics=cap.intrinsics,
                         bundle=bundle, pose=pose, points_mm=points_mm, signed_mm=signed, detected=detected,
                         inputs=read, notes=notes, sigma_mm=sigma)


def _sigma_map(folder: Path, data: Mapping[str, Any], intrinsics: Intrinsics, source: str) -> np.ndarray | None:
    """A sequence result's temporal sigma over the image, mm (NaN without a value), or ``None``."""
    seq = data.get("sequence")
    entry = seq.get("sigma_map") if isinstance(seq, dict) else None
    if not isinstance(entry, dict):
        return None
    from depthfix.images import read_image_file

    try:
        u0, v0, u1, v1 = (int(x) for x in entry["rect_px"])
    except (KeyError, TypeError, ValueError):
        raise DepthfixError(f"{source}: sequence.sigma_map.rect_px must be four pixel bounds",
                            hint="re-run the evaluation") from None
    name = entry.get("file", SIGMA_FILE)  # an older result: its 16-bit data in temporal_sigma.png
    if name not in (SIGMA_FILE, SIGMA_PICTURE):
        raise DepthfixError(f"{source}: sequence.sigma_map.file is {name!r}, not {SIGMA_FILE!r}",
                            hint="re-run the evaluation")
    raw = read_image_file(folder / name, depth=16)
    if raw.shape != (v1 - v0, u1 - u0) or not (0 <= u0 < u1 <= intrinsics.width and 0 <= v0 < v1 <= intrinsics.height):
        raise DepthfixError(f"{folder / name} is {raw.shape[1]}x{raw.shape[0]}, not the rectangle "
                            f"{[u0, v0, u1, v1]} that {source} names", hint="re-run the evaluation")
    out = np.full((intrinsics.height, intrinsics.width), np.nan)
    none = int(entry.get("no_value", 65535)) if isinstance(entry.get("no_value"), int) else 65535
    out[v0:v1, u0:u1] = np.where(raw != none, raw / 1000.0, np.nan)
    return out
