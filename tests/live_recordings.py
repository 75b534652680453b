"""Small recordings for the live tests, made at test time with the simulator.

A 640 x 360 camera at 305 mm sees the fixture at the scale a 1280 x 720 D415
sees it at 610 mm (1.52 px/mm), so markers are as large in pixels and the
frames render four times faster. Frames are written as a depthfix sequence
(``SequenceWriter``) with chosen timestamps, optionally with stickers painted
over (a hand in front of a marker) in chosen frames.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np

from depthfix.atomic import atomic_directory
from depthfix.sequence import CaptureInfo, Frame, SequenceWriter

SMALL = {"width": 640, "height": 360, "fx": 465.0, "fy": 465.0, "ppx": None, "ppy": None, "min_depth_mm": 100.0}
DISTANCE_MM = 305.0


def small_camera():
    from depthfix.simulator.cameras import PRESETS

    return dataclasses.replace(PRESETS["D415"], name="D415-small", **SMALL)


def raw_depth(capture) -> np.ndarray:
    units = np.nan_to_num(capture.depth_mm, nan=0.0) / (capture.intrinsics.depth_scale * 1000.0)
    return np.rint(units).astype(np.uint16)


def hide_markers(color: np.ndarray, bundle, pose, intrinsics, ids: Sequence[int]) -> np.ndarray:
    """The image with the stickers of ``ids`` painted over in grey, 4 px beyond their edges."""
    from depthfix.campaign.figures import project

    out = color.copy()
    for m in bundle.markers:
        if m.id in ids:
            uv = project(m.corners_mm, pose.R_camera_from_fixture, pose.t_camera_from_fixture_mm, intrinsics)
            c = uv.mean(axis=0)
            grown = c + (uv - c) * 1.0 + np.sign(uv - c) * 4.0
            cv2.fillPoly(out, [np.rint(grown).astype(np.int32)], (128, 128, 128))
    return out


def render_frames(bundle, n: int, *, noise: str | Sequence[str] = "none", drift_mm: float = 0.0):
    """``n`` captures of the small camera, seeds 0..n-1, drifting by ``drift_mm`` a frame in x."""
    from depthfix.simulator import render_capture

    noises = [noise] * n if isinstance(noise, str) else list(noise)
    return [render_capture(bundle, camera=small_camera(), distance_mm=DISTANCE_MM, noise=noises[k], seed=k,
                           shift_mm=(drift_mm * k, 0.0)) for k in range(n)]


def write_sequence(folder: Path, bundle, captures, *, timestamps_s: Sequence[float] | None = None,
                   hidden: Mapping[int, Sequence[int]] | None = None) -> Path:
    """Write ``captures`` as a sequence; ``hidden``: ``{frame: marker ids painted over}``."""
    hidden = hidden or {}
    times = list(timestamps_s) if timestamps_s is not None else [k / 30 for k in range(len(captures))]
    with atomic_directory(folder, force=False, inputs=[]) as tmp:
        writer = SequenceWriter(tmp, captures[0].intrinsics, CaptureInfo(source={"kind": "simulator"}))
        for k, cap in enumerate(captures):
            color = cap.color
            if k in hidden:
                color = hide_markers(color, bundle, cap.truth.pose, cap.intrinsics, hidden[k])
            writer.add(Frame(color, raw_depth(cap), timestamp_s=times[k], index=k, truth=cap.truth))
        writer.close()
    return folder
