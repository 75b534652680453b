"""What ``depthfix live SOURCE`` opens: a RealSense camera or any recording ``depthfix import`` reads.

``realsense`` or ``realsense:SERIAL`` is a live camera, streamed through
:mod:`depthfix.sources.rslive` (the same :class:`~depthfix.sources.realsense.RealSenseSource`
that plays recordings); anything else is a path given to
:func:`depthfix.sources.registry.open_recording` (a RealSense ``.bag`` or
``.db3``, a ROS 1 or ROS 2 bag, an Azure Kinect ``.mkv``, a depthfix sequence
or capture folder).

>>> is_camera("realsense:819312071234"), is_camera("captures/seq")
(True, False)
"""

from __future__ import annotations

from pathlib import Path

from depthfix.errors import DepthfixError
from depthfix.sources.base import Source

__all__ = ["CAMERA_PREFIX", "is_camera", "open_source"]

CAMERA_PREFIX = "realsense"


def is_camera(spec: str) -> bool:
    """Whether ``spec`` names a live camera (``realsense`` or ``realsense:SERIAL``) rather than a path."""
    kind, sep, _ = spec.partition(":")
    return kind == CAMERA_PREFIX and (bool(sep) or not Path(spec).exists())


def open_source(spec: str, *, topics: tuple[str, str] | None = None, settings=None) -> Source:
    """Open a camera or a recording as a :class:`~depthfix.sources.base.Source`.

    Parameters
    ----------
    spec : str
        ``realsense[:SERIAL]``, or the path of a recording.
    topics : (color, depth), optional
        ROS bags: the topics to read.
    settings : depthfix.sources.rslive.CameraSettings, optional
        For a camera (default: the camera's own, after a 2 s warm-up).

    Raises
    ------
    DepthfixError
        No camera (or pyrealsense2 missing), or a recording no format reads.
    """
    if not is_camera(spec):
        from depthfix.sources.registry import open_recording

        return open_recording(spec, topics=topics)
    if topics is not None:
        raise DepthfixError("--topics applies to ROS bags, not to a camera")
    from depthfix.sources.registry import FORMATS

    next(f for f in FORMATS if f.name == "realsense").load()  # names the extra when pyrealsense2 is missing
    from depthfix.sources.rslive import CameraSettings, find_camera, open_device

    serial = spec.partition(":")[2] or None
    device = find_camera(serial)
    return open_device(device, settings or CameraSettings(), label=spec)
