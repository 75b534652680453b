"""ROS 1 and ROS 2 bags from any camera driver, through rosbags.

Reads a ROS 1 ``.bag``, a ROS 2 bag folder (``metadata.yaml`` with its
``.db3`` or ``.mcap``) or a bare ``.db3`` / ``.mcap`` file, as written by
``rosbag record`` / ``ros2 bag record`` with realsense-ros, orbbec_camera,
depthai-ros, zed-ros2-wrapper or any driver that publishes
``sensor_msgs/Image`` or ``CompressedImage`` with ``CameraInfo`` (decoding in
:mod:`depthfix.sources.rosmessages`). Files written by the RealSense SDK
itself (``/device_0/...`` topics) are left to the RealSense reader.

Topics are chosen automatically (:mod:`depthfix.sources.rostopics`): a colour topic (``color``, ``rgb``...; raw
before compressed; infrared last) and a depth topic, preferring one already
aligned to colour (``aligned_depth_to_color``, ``depth_registered``, or
depth in the colour camera's frame at its size). ``topics=(COLOR, DEPTH)``
overrides. Depth in its own frame is aligned with both ``CameraInfo``
messages and the ``/tf_static`` transform between the two optical frames,
through :mod:`depthfix.sources.align.reproject`. Colour and depth are paired by header
stamp within half a colour frame period; unpaired frames are dropped with
the reason.

>>> sniff(Path("no/such.bag"))
False
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from depthfix.errors import DepthfixError, one_line
from depthfix.sequence import CaptureInfo, Frame
from depthfix.sources.align.ahead import AlignAhead, RawFrame
from depthfix.sources.align.reproject import DepthReprojector
from depthfix.sources.base import Listing, Source
from depthfix.sources.pathlinks import openable
from depthfix.sources.rosmessages import (
    decode_color_image,
    decode_compressed_color,
    decode_depth_bytes,
    decode_depth_image,
)
from depthfix.sources.rostopics import IMAGE_TYPES, Topic, check_encodings, plan_topics, survey

__all__ = ["RosBagSource", "list_recording", "open_recording", "sniff"]


def _is_bag_path(path: Path) -> bool:
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    return path.is_file() and path.suffix in (".bag", ".db3", ".mcap")


def _reader(path: Path) -> Any:
    """An open rosbags AnyReader, with the default type store for bags that carry no definitions."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if path.suffix == ".bag" else Stores.ROS2_HUMBLE)
    reader = AnyReader([openable(path)], default_typestore=store)  # SQLite takes no non-UTF-8 path
    try:
        reader.open()
    except Exception as exc:  # rosbags raises many kinds for a damaged file
        raise DepthfixError(f"cannot read the bag {path}: {one_line(exc)}", hint=_damaged_hint(path)) from None
    return reader


def _damaged_hint(path: Path) -> str:
    mcap = path.suffix == ".mcap" or (path.is_dir() and any(path.glob("*.mcap")))
    fix = ("mcap recover (the mcap CLI) rebuilds an interrupted .mcap" if mcap else
           "ros2 bag reindex rebuilds a ROS 2 bag's metadata" if path.suffix != ".bag" else
           "rosbag reindex repairs an unindexed ROS 1 bag")
    return f"the recording is truncated or corrupt; {fix}"


def sniff(path: Path) -> bool:
    """Whether ``path`` is a ROS bag not written by the RealSense SDK itself."""
    if not _is_bag_path(path):
        return False
    try:
        reader = _reader(path)
    except DepthfixError:
        return True  # a damaged bag (any writer's) is still a bag: opening it reports what is wrong
    try:
        topics = list(reader.topics)
    finally:
        reader.close()
    return not any(t.startswith("/device_") or t == "/file_version" for t in topics)


def _kind(path: Path) -> str:
    if path.suffix == ".bag":
        return "ros1-bag"
    if path.suffix == ".mcap" or any(path.glob("*.mcap")):
        return "ros2-mcap"
    return "ros2-sqlite3"


def list_recording(path: Path) -> Listing:
    """The bag's topics and the colour, depth and camera_info topics that would be read."""
    reader = _reader(path)
    try:
        topics = survey(reader)
    finally:
        reader.close()
    streams = tuple(t.stream() for t in sorted(topics.values(), key=lambda t: t.name))
    try:
        plan = plan_topics(topics, None)
    except DepthfixError as exc:
        return Listing(_kind(path), streams, {"color": None, "depth": None}, (str(exc).split("\n")[0],))
    notes = [*plan.notes, "depth is aligned to colour" if plan.aligned else
             "depth is in its own frame: it will be aligned to colour with both camera_info topics and /tf_static"]
    return Listing(_kind(path), streams, {"color": plan.color.name, "depth": plan.depth.name,
                                          "color_info": plan.color_info.name if plan.color_info else None,
                                          "depth_info": plan.depth_info.name if plan.depth_info else None},
                   tuple(notes))


def _stamp_s(ns: int) -> float:
    return ns / 1e9


class RosBagSource(Source):
    """The colour and depth frames of a ROS bag, depth aligned to colour.

    Parameters
    ----------
    path : Path
        A ``.bag``, ``.db3``, ``.mcap`` or a ROS 2 bag folder.
    topics : (color, depth), optional
    alignment : str
        How depth in its own frame is aligned: ``nearest`` (the default) or
        ``rs_align`` (:mod:`depthfix.sources.align.reproject`).
    """

    def __init__(self, path: Path, topics: tuple[str, str] | None = None, alignment: str = "nearest") -> None:
        from depthfix.sources.align.reproject import ReprojectParams

        self.path = path
        self._params = ReprojectParams(alignment)
        self._reader = _reader(path)
        try:
            self._setup(topics)
        except BaseException:
            self._reader.close()
            raise

    def _setup(self, topics: tuple[str, str] | None) -> None:
        from depthfix.sources.align.rosalign import alignment_for, camera_infos, driver_parameters

        surveyed = survey(self._reader)
        plan = plan_topics(surveyed, topics)
        self.plan = plan
        check_encodings(plan)
        params = driver_parameters(self._reader, surveyed)
        color_k, depth_k, infos = camera_infos(self._reader, plan, params)
        self._reprojector: DepthReprojector | None = None
        alignment = {"method": "none", "note": "the depth topic is aligned to colour by the driver",
                     "depth_topic": plan.depth.name}
        if not plan.aligned:
            self._reprojector, alignment = alignment_for(self._reader, surveyed, plan, color_k, depth_k, self._params)
            color_k = dataclasses.replace(color_k, depth_scale=self._reprojector.output_depth_scale)
        self._color_k = color_k
        self.kind = _kind(self.path)
        info = CaptureInfo(
            source={"kind": self.kind, "file": str(self.path), "topics": {"color": plan.color.name,
                                                                         "depth": plan.depth.name},
                    "camera_info": infos, "frame_ids": {"color": plan.color.frame_id, "depth": plan.depth.frame_id},
                    "encodings": {"color": plan.color.encoding, "depth": plan.depth.encoding},
                    "notes": plan.notes, "reader": "rosbags"},
            streams=tuple({**t.stream().to_json(), "kind": t.kind} for t in (plan.color, plan.depth)),
            options=params,
            alignment=alignment)
        super().__init__(color_k, info)

    @property
    def fps(self) -> float | None:
        """The colour topic's rate from the bag's message times."""
        return self.plan.color.fps

    def _stamps(self, topic: Topic) -> list[int]:
        msgs = self._messages(topic.connections)
        return [_raw_stamp_ns(raw, self._reader.is2) for _, _, raw in msgs]

    def _messages(self, connections: list[Any]) -> Iterator[tuple[Any, int, bytes]]:
        """The bag's messages on ``connections``; a damaged bag is a DepthfixError, not rosbags' own."""
        try:
            yield from self._reader.messages(connections=connections)
        except DepthfixError:
            raise
        except Exception as exc:  # rosbags, sqlite3, zstd and lz4 raise many kinds for a damaged file
            raise DepthfixError(f"cannot read the bag {self.path}: {type(exc).__name__}: {one_line(exc)}",
                                hint=_damaged_hint(self.path)) from None

    def _frames(self) -> Iterator[Frame]:
        from depthfix.sources.align.rosalign import pair_stamps

        plan = self.plan
        cstamps, dstamps = self._stamps(plan.color), self._stamps(plan.depth)
        pairs, dropped = pair_stamps(cstamps, dstamps)
        for d in dropped:
            self.drop(*d)
        wanted_c = {c: d for c, d in pairs}
        wanted_d = {d for _, d in pairs}
        colors: dict[int, tuple[np.ndarray, int]] = {}
        depths: dict[int, tuple[np.ndarray, int]] = {}
        ci = di = 0
        order = [c for c, _ in pairs]
        nxt = 0
        ahead = AlignAhead(self._reprojector)
        try:
            for conn, _, raw in self._messages(plan.color.connections + plan.depth.connections):
                if conn.topic == plan.color.name:
                    i, ci = ci, ci + 1
                    if i in wanted_c:
                        colors[i] = (self._color(raw, conn, i), cstamps[i])
                else:
                    j, di = di, di + 1
                    if j in wanted_d:
                        depths[j] = (self._depth(raw, conn, j), dstamps[j])
                while nxt < len(order) and order[nxt] in colors and wanted_c[order[nxt]] in depths:
                    c = order[nxt]
                    d = wanted_c[c]
                    (color, cst), (depth, dst) = colors.pop(c), depths.pop(d)
                    nxt += 1
                    ahead.put(*self._frame(c, color, cst, d, depth, dst))
                    yield from self._ready(ahead.ready())
        except Exception:  # a damaged message: the frames read before it come first, as without the look-ahead
            yield from self._ready(ahead.ready(everything=True))
            raise
        else:
            yield from self._ready(ahead.ready(everything=True))
        finally:
            ahead.close()

    def _ready(self, items: Iterator[tuple[Frame | None, tuple | None]]) -> Iterator[Frame]:
        """The frames (and drops) that :class:`~depthfix.sources.align.ahead.AlignAhead` hands back, in order."""
        for frame, dropped in items:
            if dropped is not None:
                self.drop(*dropped)
            else:
                assert frame is not None
                yield frame

    def _color(self, raw: bytes, conn: Any, i: int) -> np.ndarray:
        msg = self._reader.deserialize(raw, conn.msgtype)
        what = f"{conn.topic} message {i}"
        return decode_color_image(msg, what) if conn.msgtype in IMAGE_TYPES else decode_compressed_color(msg, what)

    def _depth(self, raw: bytes, conn: Any, j: int) -> np.ndarray:
        msg = self._reader.deserialize(raw, conn.msgtype)
        what = f"{conn.topic} message {j}"
        if conn.msgtype in IMAGE_TYPES:
            depth, scale, _ = decode_depth_image(msg, what)
        else:
            depth, scale, _ = decode_depth_bytes(bytes(np.asarray(msg.data, np.uint8)), str(msg.format), what)
        expected = self._depth_scale()
        if not np.isclose(scale, expected):
            raise DepthfixError(f"{what} changes depth units mid-recording ({scale} m against {expected} m)")
        return depth

    def _depth_scale(self) -> float:
        if self._reprojector is not None:
            return self._reprojector.depth_intrinsics.depth_scale
        return self.intrinsics.depth_scale

    def _frame(self, c: int, color: np.ndarray, cst: int, d: int, depth: np.ndarray,
               dst: int) -> tuple[RawFrame | None, tuple | None]:
        """The frame (its depth not yet aligned when depthfix aligns it), or why it is dropped."""
        k = self._color_k
        if color.shape[:2] != (k.height, k.width):
            return None, (c, _stamp_s(cst), f"colour is {color.shape[1]}x{color.shape[0]}, camera_info says "
                                            f"{k.width}x{k.height}")
        if self._reprojector is not None:
            kd = self._reprojector.depth_intrinsics
            if depth.shape != (kd.height, kd.width):
                return None, (c, _stamp_s(cst), f"depth is {depth.shape[1]}x{depth.shape[0]}, its camera_info "
                                                f"says {kd.width}x{kd.height}")
        elif depth.shape != color.shape[:2]:
            return None, (c, _stamp_s(cst), f"aligned depth is {depth.shape[1]}x{depth.shape[0]} but colour is "
                                            f"{color.shape[1]}x{color.shape[0]}")
        return RawFrame(color, depth, _stamp_s(cst), c, {"color_stamp_ns": cst, "depth_stamp_ns": dst,
                                                          "depth_index": d}), None

    def close(self) -> None:
        """Close the bag."""
        if getattr(self._reader, "stack", None):
            self._reader.close()


def _raw_stamp_ns(raw: bytes, is2: bool) -> int:
    """The header stamp of a serialised message with a std_msgs/Header first, without deserialising."""
    if len(raw) < 12:
        raise DepthfixError(f"a message of {len(raw)} bytes holds no header", hint="the recording is corrupt")
    if is2:  # CDR: 4-byte encapsulation header (byte 1: 1 little-endian, 0 big), then int32 sec, uint32 nanosec
        order = "<" if raw[1] == 1 else ">"
        sec, nsec = np.frombuffer(raw, order + "i4", 1, 4)[0], np.frombuffer(raw, order + "u4", 1, 8)[0]
    else:  # ROS 1: uint32 seq, uint32 sec, uint32 nsec
        sec, nsec = np.frombuffer(raw, "<u4", 1, 4)[0], np.frombuffer(raw, "<u4", 1, 8)[0]
    return int(sec) * 1_000_000_000 + int(nsec)


def open_recording(path: Path, *, topics: tuple[str, str] | None = None, alignment: str = "nearest") -> RosBagSource:
    """Open a ROS bag as a source (``alignment``: how depth in its own frame is aligned, :class:`RosBagSource`)."""
    return RosBagSource(path, topics, alignment)

