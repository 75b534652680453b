r"""ROS messages to arrays: images, compressed images, compressedDepth, CameraInfo and TF.

Decoders for the messages of every ROS camera driver (realsense-ros,
orbbec_camera, depthai-ros, zed-ros2-wrapper...), ROS 1 and ROS 2 alike
(rosbags gives both the same field names, but for CameraInfo's ``K``/``k``).

- ``sensor_msgs/Image``: depth as ``16UC1`` (mm, REP 118) or ``32FC1``
  (metres); colour as ``rgb8``, ``bgr8``, ``mono8``, ``rgba8``, ``bgra8``,
  ``yuv422`` (UYVY) or ``yuv422_yuy2`` (YUYV); the row ``step`` and
  ``is_bigendian`` are honoured.
- ``sensor_msgs/CompressedImage``: JPEG or PNG colour; ``compressedDepth``
  (``compressed_depth_image_transport``): a 12-byte config header
  (int32 format, float32 depthQuantA, depthQuantB) then a PNG, either the
  16UC1 depth itself or, for 32FC1, the quantised inverse depth
  ``v = A / z + B`` (z = A / (v - B), 0 = no data).
- ``sensor_msgs/CameraInfo``: K and D with ``plumb_bob`` ->
  ``brown_conrady``, ``rational_polynomial`` -> ``rational_polynomial``,
  ``equidistant`` -> ``kannala_brandt4`` (depthfix.sources.align.reproject's lens models).
- ``tf2_msgs/TFMessage``: the transform between two frames, composed along
  the TF tree.

>>> decode_depth_bytes(b"\\x00" * 12 + b"junk", "16UC1; compressedDepth png", "depth")
Traceback (most recent call last):
...
depthfix.errors.DepthfixError: cannot read image depth: it is not a PNG or JPEG file...
"""

from __future__ import annotations

import math
import struct
from collections import deque
from typing import Any

import numpy as np

from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError
from depthfix.images import decode_image
from depthfix.pose import Pose

__all__ = ["COLOR_ENCODINGS", "DEPTH_ENCODINGS", "FLOAT_DEPTH_SCALE", "MM_DEPTH_SCALE", "camera_info_intrinsics",
           "decode_color_image", "decode_compressed_color", "decode_depth_bytes", "decode_depth_image",
           "header_stamp_ns", "tf_edges", "transform_between"]

COLOR_ENCODINGS = ("rgb8", "bgr8", "mono8", "rgba8", "bgra8", "yuv422", "yuv422_yuy2", "8UC1", "8UC3")
DEPTH_ENCODINGS = ("16UC1", "32FC1", "mono16")
MM_DEPTH_SCALE = 0.001
"""Metres per unit of a 16UC1 depth image (millimetres, REP 118)."""
FLOAT_DEPTH_SCALE = 0.0001
"""Metres per unit depthfix stores 32FC1 (metre) depth with: 0.1 mm, up to 6.5535 m."""
_CONFIG_HEADER = struct.Struct("<iff")
_DISTORTION = {"plumb_bob": "brown_conrady", "rational_polynomial": "rational_polynomial",
               "equidistant": "kannala_brandt4", "fisheye": "kannala_brandt4", "kannala_brandt": "kannala_brandt4",
               "": "none", "none": "none"}


def header_stamp_ns(msg: Any) -> int:
    """A message header's stamp, nanoseconds."""
    st = msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def _plane(msg: Any, dtype: str, channels: int, what: str) -> np.ndarray:
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    item = np.dtype(dtype).itemsize * channels
    data = np.asarray(msg.data, dtype=np.uint8)
    if h <= 0 or w <= 0 or step < w * item or data.size < step * (h - 1) + w * item:
        raise DepthfixError(f"{what} image message is malformed: {w}x{h}, step {step}, {data.size} bytes",
                            hint="the recording is truncated or corrupt")
    rows = np.lib.stride_tricks.as_strided(data, shape=(h, w * item), strides=(step, 1))
    order = ">" if getattr(msg, "is_bigendian", 0) else "<"
    arr = np.ascontiguousarray(rows).view(np.dtype(dtype).newbyteorder(order))
    arr = arr.astype(np.dtype(dtype).newbyteorder("="), copy=False)
    return arr.reshape(h, w, channels) if channels > 1 else arr.reshape(h, w)


def decode_depth_image(msg: Any, what: str = "depth") -> tuple[np.ndarray, float, int]:
    """A ``sensor_msgs/Image`` depth message as raw uint16 units.

    Returns
    -------
    depth : (h, w) uint16
        0 = no data.
    depth_scale : float
        Metres per unit (0.001 for 16UC1; :data:`FLOAT_DEPTH_SCALE` for 32FC1).
    beyond : int
        32FC1 pixels farther than the 16-bit range holds (kept as no data).
    """
    enc = str(msg.encoding)
    if enc in ("16UC1", "mono16"):
        return _plane(msg, "u2", 1, what).copy(), MM_DEPTH_SCALE, 0
    if enc == "32FC1":
        return (*_float_depth(_plane(msg, "f4", 1, what)),)
    raise DepthfixError(f"{what} has encoding {enc!r}, which is not a depth encoding depthfix reads",
                        hint="depth must be 16UC1 (mm) or 32FC1 (m); choose another topic with --topics")


def _float_depth(metres: np.ndarray) -> tuple[np.ndarray, float, int]:
    units = metres.astype(np.float64) / FLOAT_DEPTH_SCALE
    ok = np.isfinite(units) & (units >= 0.5)
    beyond = int((ok & (units > np.iinfo(np.uint16).max)).sum())
    ok &= units <= np.iinfo(np.uint16).max
    out = np.zeros(metres.shape, np.uint16)
    out[ok] = np.rint(units[ok]).astype(np.uint16)
    return out, FLOAT_DEPTH_SCALE, beyond


def decode_depth_bytes(data: bytes, fmt: str, what: str = "depth") -> tuple[np.ndarray, float, int]:
    """A ``compressedDepth`` (or plain PNG) CompressedImage's payload as raw uint16 units (see module docstring)."""
    enc, _, rest = fmt.partition(";")
    enc = enc.strip()
    if "compresseddepth" in rest.lower().replace(" ", "") or "compressedDepth" in fmt:
        if "rvl" in rest.lower():
            raise DepthfixError(f"{what} is compressedDepth RVL, which depthfix does not decode",
                                hint="record depth raw or as compressedDepth png, or pick a topic with --topics")
        if len(data) <= _CONFIG_HEADER.size:
            raise DepthfixError(f"{what}: the compressedDepth message is only {len(data)} bytes",
                                hint="the recording is truncated or corrupt")
        _, quant_a, quant_b = _CONFIG_HEADER.unpack_from(data)
        png = decode_image(bytes(data[_CONFIG_HEADER.size:]), what, depth=16)
        if enc == "32FC1":
            v = png.astype(np.float64)
            with np.errstate(divide="ignore", invalid="ignore"):
                metres = np.where(png > 0, quant_a / (v - quant_b), np.nan)
            return _float_depth(metres.astype(np.float32))
        if enc not in ("16UC1", "mono16", ""):
            raise DepthfixError(f"{what} has compressedDepth encoding {enc!r}", hint="expected 16UC1 or 32FC1")
        return png, MM_DEPTH_SCALE, 0
    return decode_image(bytes(data), what, depth=16), MM_DEPTH_SCALE, 0


def decode_color_image(msg: Any, what: str = "colour") -> np.ndarray:
    """A ``sensor_msgs/Image`` colour message as RGB (h, w, 3) or grey (h, w) uint8."""
    enc = str(msg.encoding)
    if enc in ("mono8", "8UC1"):
        return _plane(msg, "u1", 1, what).copy()
    if enc in ("rgb8", "bgr8", "8UC3"):
        img = _plane(msg, "u1", 3, what)
        return np.ascontiguousarray(img if enc == "rgb8" else img[..., ::-1])
    if enc in ("rgba8", "bgra8"):
        img = _plane(msg, "u1", 4, what)
        return np.ascontiguousarray(img[..., :3] if enc == "rgba8" else img[..., 2::-1])
    if enc in ("yuv422", "yuv422_yuy2", "uyvy", "yuyv"):
        import cv2

        code = cv2.COLOR_YUV2RGB_UYVY if enc in ("yuv422", "uyvy") else cv2.COLOR_YUV2RGB_YUY2
        return cv2.cvtColor(_plane(msg, "u1", 2, what), code)
    raise DepthfixError(f"{what} has encoding {enc!r}, which depthfix does not read",
                        hint=f"colour must be one of {', '.join(COLOR_ENCODINGS)}; choose another topic with --topics")


def decode_compressed_color(msg: Any, what: str = "colour") -> np.ndarray:
    """A ``sensor_msgs/CompressedImage`` (JPEG or PNG) as RGB or grey uint8."""
    return decode_image(bytes(np.asarray(msg.data, dtype=np.uint8)), what, depth=8)


def camera_info_intrinsics(msg: Any, depth_scale: float, *, rectified: bool = False,
                           what: str = "camera_info") -> Intrinsics:
    """The :class:`~depthfix.camera.Intrinsics` of a ``sensor_msgs/CameraInfo``.

    Parameters
    ----------
    msg : CameraInfo
    depth_scale : float
        Metres per depth unit, recorded in the intrinsics.
    rectified : bool
        The image is rectified (``image_rect*``): use the projection matrix
        P and no distortion when P is given.
    """
    k = [float(x) for x in getattr(msg, "k", getattr(msg, "K", []))]
    d = [float(x) for x in getattr(msg, "d", getattr(msg, "D", []))]
    p = [float(x) for x in getattr(msg, "p", getattr(msg, "P", []))]
    model_name = str(msg.distortion_model or "").lower()
    if len(k) != 9 or k[0] <= 0 or k[4] <= 0:
        raise DepthfixError(f"{what} holds no camera matrix (K = {k})",
                            hint="the driver published no calibration; check the camera_info topic")
    if rectified and len(p) == 12 and p[0] > 0 and p[5] > 0:
        fx, fy, cx, cy, model, coeffs = p[0], p[5], p[2], p[6], "none", (0.0,) * 5
    else:
        if model_name not in _DISTORTION:
            raise DepthfixError(f"{what} has distortion model {msg.distortion_model!r}, which depthfix does not know",
                                hint="depthfix reads plumb_bob, rational_polynomial and equidistant")
        model = _DISTORTION[model_name] if any(d) else "none"
        fx, fy, cx, cy = k[0], k[4], k[2], k[5]
        coeffs = tuple(d) if model != "none" else (0.0,) * 5
        if model == "brown_conrady" and len(coeffs) > 5:
            model = "rational_polynomial"
    try:
        return Intrinsics(int(msg.width), int(msg.height), fx, fy, cx, cy, depth_scale=depth_scale, model=model,
                          coeffs=coeffs)
    except DepthfixError as exc:  # the message's own fields, not an intrinsics file
        raise DepthfixError(f"{what} holds an invalid calibration (K, D, width, height)", problems=exc.problems,
                            hint="the driver published a bad camera_info; re-record after calibrating the camera, "
                                 "or record with a driver that publishes its factory calibration") from None


def tf_edges(msg: Any) -> list[tuple[str, str, Pose]]:
    """``(parent, child, parent_from_child)`` of each transform of a ``tf2_msgs/TFMessage`` (mm)."""
    out = []
    for tr in msg.transforms:
        q = tr.transform.rotation
        v = tr.transform.translation
        parent, child = str(tr.header.frame_id).lstrip("/"), str(tr.child_frame_id).lstrip("/")
        norm = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w) if all(
            math.isfinite(c) and abs(c) < 1e150 for c in (q.x, q.y, q.z, q.w)) else math.nan
        if not math.isfinite(norm) or norm < 1e-9:
            raise DepthfixError(f"the TF transform {parent!r} -> {child!r} has rotation quaternion "
                                f"({q.x:g}, {q.y:g}, {q.z:g}, {q.w:g}), which is no rotation",
                                hint="the recording's TF is malformed; record the driver's aligned depth topic")
        with np.errstate(over="ignore", invalid="ignore"):
            t = np.array([v.x, v.y, v.z], dtype=float) * 1000.0
        if not np.isfinite(t).all():
            raise DepthfixError(f"the TF transform {parent!r} -> {child!r} has translation ({v.x:g}, {v.y:g}, "
                                f"{v.z:g}) m", hint="the recording's TF is malformed; record the driver's aligned "
                                                    "depth topic")
        x, y, z, w = q.x / norm, q.y / norm, q.z / norm, q.w / norm
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        out.append((parent, child, Pose(R, t)))
    return out


def _compose(a: Pose, b: Pose) -> Pose:
    """``a`` after ``b``."""
    return Pose(a.R_camera_from_fixture @ b.R_camera_from_fixture,
                a.R_camera_from_fixture @ b.t_camera_from_fixture_mm + a.t_camera_from_fixture_mm)


def transform_between(edges: list[tuple[str, str, Pose]], target: str, source: str) -> tuple[Pose, list[str]] | None:
    """``target_from_source`` composed along the TF tree, and the frames on the way; None if unconnected."""
    target, source = target.lstrip("/"), source.lstrip("/")
    graph: dict[str, list[tuple[str, Pose]]] = {}
    for parent, child, pose in edges:
        graph.setdefault(child, []).append((parent, pose))  # child -> parent: parent_from_child
        graph.setdefault(parent, []).append((child, pose.inverse()))
    if source == target:
        return Pose.identity(), [source]
    seen = {source: (Pose.identity(), [source])}
    todo = deque([source])
    while todo:
        frame = todo.popleft()
        here, path = seen[frame]
        for nxt, step in graph.get(frame, []):
            if nxt in seen:
                continue
            seen[nxt] = (_compose(step, here), [*path, nxt])
            if nxt == target:
                return seen[nxt]
            todo.append(nxt)
    return None
