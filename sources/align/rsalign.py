"""What the two RealSense readers share about alignment: the extrinsic, the reprojector and which rule aligns.

Depth is aligned by :mod:`depthfix.sources.align.reproject` (the one home of alignment);
this module holds only what is RealSense-specific:

- :func:`check_extrinsic`: the recorded depth-to-colour extrinsic must be a
  rigid motion;
- :func:`realsense_reprojector`: the :class:`~depthfix.sources.align.reproject.DepthReprojector`
  of a recording's streams, in the depth units the device recorded;
- :func:`librealsense_aligns`: whether librealsense's own ``rs.align``
  aligns the streams correctly. Its x86 build (measured: pyrealsense2
  2.59.1) projects a colour lens of ``brown_conrady`` or
  ``inverse_brown_conrady`` with non-zero coefficients as a pinhole (it
  applies only ``modified_brown_conrady``), and deprojects a distorted depth
  stream with the pre-2021 polynomial, so for those streams depth would land
  up to the lens's distortion away from where the colour image sees it.
  There both readers use depthfix's ``rs_align`` rule, which applies the
  lens models; elsewhere the rosbags reader's ``rs_align`` gives
  ``rs.align``'s output bit for bit;
- :func:`alignment_record`: the ``capture.json`` ``alignment`` record of
  either reader.

>>> import numpy as np
>>> from depthfix.camera import Intrinsics
>>> k = Intrinsics(4, 3, 10.0, 10.0, 1.5, 1.0, 0.001)
>>> r = realsense_reprojector(k, k, np.eye(3), np.array([0.01, 0.0, 0.002]), "rs_align")
>>> int(r(np.full((3, 4), 500, np.uint16))[1, 2])
502
"""

from __future__ import annotations

from typing import Any

import numpy as np

from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError
from depthfix.pose import Pose
from depthfix.sources.align.reproject import ALIGNED_DEPTH_SCALE, DepthReprojector, ReprojectParams

__all__ = ["ALIGNMENTS", "alignment_record", "check_alignment", "check_extrinsic", "librealsense_aligns",
           "realsense_reprojector"]

ALIGNMENTS = ("rs.align", "rs_align", "nearest")
"""How a RealSense recording's depth is aligned: librealsense's ``rs.align`` (pyrealsense2 only), or depthfix's
rules (:mod:`depthfix.sources.align.reproject`)."""


def check_extrinsic(rotation: np.ndarray, translation_m: np.ndarray, where: str) -> None:
    """Refuse an extrinsic that is no rigid motion (a zero or skewed matrix), which cannot align anything."""
    r = np.asarray(rotation, dtype=float)
    t = np.asarray(translation_m, dtype=float)
    if (r.shape != (3, 3) or t.shape != (3,) or not np.all(np.isfinite(r)) or not np.all(np.isfinite(t))
            or not np.allclose(r @ r.T, np.eye(3), atol=1e-4) or np.linalg.det(r) < 0):
        raise DepthfixError(f"{where}: the depth-to-colour extrinsic is not a rotation and translation "
                            f"(rotation {r.round(6).tolist()}), so depth cannot be aligned to colour",
                            hint="the camera's calibration is missing from the recording; record again")


def check_alignment(alignment: str) -> str:
    """The alignment name, or a refusal naming the choices."""
    if alignment not in ALIGNMENTS:
        raise DepthfixError(f"unknown alignment {alignment!r} for a RealSense recording",
                            hint=f"use one of {', '.join(ALIGNMENTS)}")
    return alignment


def realsense_reprojector(depth: Intrinsics, color: Intrinsics, rotation: np.ndarray, translation_m: np.ndarray,
                          method: str) -> DepthReprojector:
    """The reprojector of a RealSense recording's depth and colour streams.

    Parameters
    ----------
    depth, color : Intrinsics
        The streams, with the recorded depth scale.
    rotation : (3, 3) float
        Depth to colour, ``p_color = R @ p_depth + t``.
    translation_m : (3,) float, m
    method : str
        ``rs_align`` (also what converts ``rs.align``'s output to
        colour-camera z, in the recorded units) or ``nearest`` (output in
        0.1 mm, or the recorded unit if finer, as the other importers).

    Returns
    -------
    DepthReprojector
    """
    pose = Pose(np.asarray(rotation, dtype=float), np.asarray(translation_m, dtype=float) * 1000.0)
    if method == "nearest":
        return DepthReprojector(depth, color, pose, ReprojectParams("nearest"),
                                output_depth_scale=min(ALIGNED_DEPTH_SCALE, depth.depth_scale))
    return DepthReprojector(depth, color, pose, ReprojectParams("rs_align"))


def librealsense_aligns(depth: Intrinsics, color: Intrinsics) -> bool:
    """Whether librealsense's ``rs.align`` (its x86 build) applies both streams' lens models.

    It does for undistorted streams, and for a ``modified_brown_conrady``
    colour lens; it projects other colour lenses as pinholes and deprojects
    distorted depth with an older polynomial.
    """
    return not depth.distorted and (not color.distorted or color.model == "modified_brown_conrady")


def alignment_record(reprojector: DepthReprojector, method: str, **extra: Any) -> dict[str, Any]:
    """The ``capture.json`` ``alignment`` record of a RealSense reader.

    Parameters
    ----------
    reprojector : DepthReprojector
        The recording's (:func:`realsense_reprojector`).
    method : str
        What aligned: ``rs.align`` (librealsense) or the reprojector's rule.
    **extra
        Added (the library, why librealsense's rule was not used).

    Returns
    -------
    dict
    """
    record = reprojector.to_json()
    if reprojector.is_identity:
        return {**record, **extra}
    if method == "rs.align":
        record.update(method="rs.align",
                      implementation="librealsense rs.align (pyrealsense2), then depth-camera z "
                                     "converted to colour-camera z by depthfix.sources.align.reproject")
        for key in ("occlusion_fraction", "edge_angle_deg"):
            record.pop(key, None)
    return {**record, **extra}
