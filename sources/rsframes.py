"""The frames of a RealSense recording read with rosbags alone, decoded.

:mod:`depthfix.sources.rsfile` reads what the recording says besides its
frames (device, options, stream profiles, extrinsics); this module decodes
the frames of the streams chosen, in recorded order, handling the quirks
that module's docstring lists: a ``.bag`` ``sensor_msgs/Image`` carries 4
bytes more than the message holds, and ``.db3`` depth is a
``CompressedImage`` with a 12-byte compressedDepth header before its PNG.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from depthfix.errors import DepthfixError
from depthfix.images import decode_image
from depthfix.limits import DEFAULT_LIMITS, Limits
from depthfix.sources.rsfile import (
    ENCODINGS,
    RsRecording,
    RsStream,
    corrupt,
    kv_text,
    open_reader,
    rs_name,
    text_number,
)

__all__ = ["RawFrame", "iter_frames"]

_COMPRESSED_DEPTH_HEADER = 12
_BAG_IMAGE_TRAILER = 4


@dataclass(frozen=True, eq=False)
class RawFrame:
    """One recorded frame of one stream, decoded.

    Attributes
    ----------
    stream : RsStream
    number : int
    timestamp_ms : float
    domain : str
    image : (h, w) uint16 depth, (h, w, 3) uint8 RGB colour or (h, w) uint8
    metadata : dict
    """

    stream: RsStream
    number: int
    timestamp_ms: float
    domain: str
    image: np.ndarray = field(repr=False)
    metadata: Mapping[str, Any] = field(default_factory=dict)


def iter_frames(rec: RsRecording, streams: tuple[RsStream, ...], limits: Limits = DEFAULT_LIMITS
                ) -> Iterator[RawFrame]:
    """The frames of ``streams`` in recorded order, decoded (see the module docstring for the quirks)."""
    reader = open_reader(rec.path)
    try:
        yield from _iter(rec, reader, streams, limits)
    except DepthfixError:
        raise
    except Exception as exc:
        raise corrupt(rec.path, exc) from None
    finally:
        reader.close()


def _iter(rec: RsRecording, reader: Any, streams: tuple[RsStream, ...], limits: Limits) -> Iterator[RawFrame]:
    by_topic: dict[str, tuple[RsStream, str]] = {}
    for st in streams:
        prefix = f"/device_0/sensor_{st.sensor}/{st.name}/image/"
        by_topic[st.topic] = (st, "image")
        by_topic[prefix + "metadata"] = (st, "metadata")
    conns = [c for c in reader.connections if c.topic in by_topic]
    groups: dict[str, dict[str, Any]] = {}
    for conn, t, raw in reader.messages(connections=conns):
        st, role = by_topic[conn.topic]
        g = groups.get(st.name)
        if g is not None and g["t"] != t:
            if "image" in g:
                yield _frame(rec, reader, st, g, limits)
            g = None
        if g is None:
            g = groups[st.name] = {"t": t, "meta": {}}
        if role == "image":
            g["image"] = (conn, raw)
        else:
            msg = reader.deserialize(raw, conn.msgtype)
            if hasattr(msg, "key"):
                g["meta"][msg.key] = msg.value
            else:
                g["meta"].update(kv_text(msg.data))
    for name, g in groups.items():
        if "image" in g:
            yield _frame(rec, reader, next(s for s in streams if s.name == name), g, limits)
    groups.clear()


def _frame(rec: RsRecording, reader: Any, st: RsStream, g: dict[str, Any], limits: Limits) -> RawFrame:
    conn, raw = g["image"]
    meta = {rs_name(k): text_number(v) for k, v in g["meta"].items()}
    store = reader.typestore
    if conn.msgtype.endswith("CompressedImage"):
        msg = store.deserialize_cdr(bytes(raw), conn.msgtype)
        data, fmt = bytes(msg.data), msg.format.lower()
        if "compresseddepth" in fmt:
            image = decode_image(data[_COMPRESSED_DEPTH_HEADER:], f"{st.topic} frame", depth=16, limits=limits)
        else:
            image = decode_image(data, f"{st.topic} frame", depth=8, limits=limits)
        header = msg.header
        stamp_ms = None
    else:
        if rec.container == "bag":
            msg = store.deserialize_ros1(bytes(raw[:-_BAG_IMAGE_TRAILER]), conn.msgtype)
        else:
            msg = store.deserialize_cdr(bytes(raw), conn.msgtype)
        image = _raw_image(st, msg, limits)
        header = msg.header
        stamp_ms = header.stamp.sec * 1e3 + header.stamp.nanosec * 1e-6
    number = int(meta.pop("frame_number", getattr(header, "seq", 0)))
    ts = meta.pop("timestamp", None)
    timestamp_ms = float(ts) if isinstance(ts, float) else (stamp_ms if stamp_ms is not None else 0.0)
    domain = rs_name(str(meta.pop("timestamp_domain", "")))
    return RawFrame(stream=st, number=number, timestamp_ms=timestamp_ms, domain=domain, image=image, metadata=meta)


def _raw_image(st: RsStream, msg: Any, limits: Limits) -> np.ndarray:
    enc = ENCODINGS.get(msg.encoding.lower(), msg.encoding)
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h * w > limits.max_image_pixels or h <= 0 or w <= 0:
        raise DepthfixError(f"{st.topic}: a frame of {w}x{h} px, outside 1 to {limits.max_image_pixels:,} pixels")
    channels = {"z16": (np.uint16, 1), "y16": (np.uint16, 1), "rgb8": (np.uint8, 3), "bgr8": (np.uint8, 3),
                "rgba8": (np.uint8, 4), "bgra8": (np.uint8, 4), "y8": (np.uint8, 1)}
    if enc not in channels:
        raise DepthfixError(f"{st.topic}: frames in encoding {msg.encoding!r}, which depthfix does not read",
                            hint="record colour as rgb8, bgr8, rgba8, bgra8 or y8 and depth as z16")
    dtype, c = channels[enc]
    row = w * c * np.dtype(dtype).itemsize
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if step < row or data.size < step * h:
        raise DepthfixError(f"{st.topic}: a frame holds {data.size} bytes, not {step * h} for {w}x{h} {enc}",
                            hint="the recording is truncated or corrupt")
    rows = data[: step * h].reshape(h, step)[:, :row]
    img = rows.copy().view(dtype).reshape((h, w) if c == 1 else (h, w, c))
    if dtype is np.uint16 and msg.is_bigendian:
        img = img.byteswap()
    if enc in ("bgr8", "bgra8"):
        img = img[..., 2::-1]
    elif enc == "rgba8":
        img = img[..., :3]
    return np.ascontiguousarray(img)
