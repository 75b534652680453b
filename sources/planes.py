"""The Depth Quality Tool's flat-target measurement of any capture, sequence or recording.

:func:`depthfix.evaluator.metrology.flatplane.measure_plane` reads capture and
sequence folders; this adds every recording :mod:`depthfix.sources.registry`
reads (RealSense, ROS, Azure Kinect), its depth aligned to colour, with the
depth stream's focal length and baseline where the reader knows them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from depthfix.errors import DepthfixError
from depthfix.evaluator.metrology.flatplane import PlaneMeasurement, measure_plane, measure_plane_frames
from depthfix.sources.registry import open_recording

__all__ = ["measure_source_plane"]


def measure_source_plane(path: str | Path, **options: Any) -> PlaneMeasurement:
    """:func:`~depthfix.evaluator.metrology.flatplane.measure_plane` of a capture folder, sequence or recording.

    Parameters
    ----------
    path : path
        A folder with ``depth.png`` and ``intrinsics.json``, a sequence
        folder, or a recording file (or ROS 2 bag folder).
    **options
        ``roi``, ``roi_percent``, ``ground_truth_mm``, ``baseline_mm``,
        ``tolerances`` (see :func:`~depthfix.evaluator.metrology.flatplane.measure_plane_frames`).

    Raises
    ------
    DepthfixError
        A path that is neither, or what the measurement refuses.
    """
    path = Path(path)
    if not path.exists():
        raise DepthfixError(f"capture or recording {path} not found")
    if path.is_dir() and ((path / "depth.png").is_file() or (path / "frames").is_dir()):
        return measure_plane(path, **options)
    with open_recording(path) as source:
        frames = ((f"{path} frame {i}", f.depth) for i, f in enumerate(source.frames()))
        return measure_plane_frames(str(path), "recording", source.intrinsics, frames, **options)
