"""ROS 1 and ROS 2 bags from any camera driver, through rosbags.

Reads a ROS 1 ``.bag``, a ROS 2 bag folder (``metadata.yaml`` with its
``.db3`` or ``.mcap``) or a bare ``.db3`` / ``.mcap`` file, as written by
``rosbag record`` / ``ros2 bag record`` with realsense-ros, orbbec_camera,
depthai-ros, zed-ros2-wrapper or any driver that publishes
``sensor_msgs/Image`` or ``CompressedImage`` with ``CameraInfo`` (decoding in
:mod:`depthfix.sources.rosmessages`). Files written by the RealSense SDK
itself (``/device_0/...`` topics) are left to the RealSense reader.

Topics are chosen automatically: a colour topic (``color``, ``rgb``...; raw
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
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from depthfix.errors import DepthfixError, one_line
from depthfix.sequence import CaptureInfo, Frame
from depthfix.sources.align.ahead import AlignAhead, RawFrame
from depthfix.sources.align.reproject import DepthReprojector
from depthfix.sources.base import Listing, Source, Stream
from depthfix.sources.pathlinks import openable
from depthfix.sources.rosmessages import (
    COLOR_ENCODINGS,
    DEPTH_ENCODINGS,
    decode_color_image,
    decode_compressed_color,
    decode_depth_bytes,
    decode_depth_image,
)

__all__ = ["RosBagSource", "list_recording", "open_recording", "sniff"]

_IMAGE = ("sensor_msgs/msg/Image", "sensor_msgs/Image")
_COMPRESSED = ("sensor_msgs/msg/CompressedImage", "sensor_msgs/CompressedImage")
_INFO = ("sensor_msgs/msg/CameraInfo", "sensor_msgs/CameraInfo")
_TF = ("tf2_msgs/msg/TFMessage", "tf2_msgs/TFMessage")
_PARAMS = ("rcl_interfaces/msg/ParameterEvent",)
_ALIGNED = re.compile(r"aligned_depth_to_(color|colour|rgb)|depth_registered|registered_depth|/registered")
_COLOR_WORDS = re.compile(r"colou?r|rgb|/left/|image_color")
_IR_WORDS = re.compile(r"infra|/ir/|/ir$|mono|confidence|disparity")
_INFRARED = re.compile(r"infra|/ir/|/ir$|/ir_")
_IMAGE_KINDS = ("color", "infrared", "depth")
_TRANSPORT = re.compile(r"/(compressed|compressedDepth|theora|zstd)$")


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


@dataclass
class _Topic:
    name: str
    msgtype: str
    count: int
    connections: list[Any] = field(default_factory=list)
    first: Any = None
    kind: str = "other"
    encoding: str = ""
    frame_id: str = ""
    width: int | None = None
    height: int | None = None
    fps: float | None = None

    def stream(self) -> Stream:
        return Stream(self.name, self.kind, self.encoding or self.msgtype.rsplit("/", 1)[-1], self.width,
                      self.height, self.fps, self.count)


def _first(reader: Any, conns: list[Any]) -> Any:
    for conn, _, raw in reader.messages(connections=conns):
        return reader.deserialize(raw, conn.msgtype)
    return None


def _survey(reader: Any) -> dict[str, _Topic]:
    """Every topic, with the image topics' encoding, size and frame from their first message."""
    topics: dict[str, _Topic] = {}
    for name, info in reader.topics.items():
        t = _Topic(name, str(info.msgtype), int(info.msgcount or 0), list(info.connections))
        topics[name] = t
        if t.msgtype in _INFO:
            t.kind = "camera_info"
        elif t.msgtype in _TF:
            t.kind = "tf"
        elif t.msgtype in _IMAGE + _COMPRESSED and t.count:
            msg = _first(reader, t.connections)
            if msg is None:
                continue
            t.first = msg
            t.frame_id = str(msg.header.frame_id).lstrip("/")
            t.kind = _image_kind(t, msg)
    _rates(reader, topics)
    return topics


def _image_kind(t: _Topic, msg: Any) -> str:
    """``depth``, ``infrared``, ``color``, or ``other`` for an encoding depthfix reads as neither (set on ``t``)."""
    if t.msgtype in _IMAGE:
        t.encoding, t.width, t.height = str(msg.encoding), int(msg.width), int(msg.height)
        if t.encoding in ("16UC1", "32FC1") or (t.encoding == "mono16" and "depth" in t.name):
            return "depth"
        if t.encoding not in COLOR_ENCODINGS:
            return "other"
    else:
        t.encoding = str(msg.format)
        if "compresseddepth" in t.encoding.lower() or t.name.endswith("/compressedDepth"):
            return "depth"
    return "infrared" if _INFRARED.search(t.name.lower()) else "color"


def _rates(reader: Any, topics: dict[str, _Topic]) -> None:
    """Each image topic's rate from the bag's message times (median period)."""
    for t in topics.values():
        if t.kind in _IMAGE_KINDS and t.count > 1:
            times = [ts for _, ts, _ in _limited(reader.messages(connections=t.connections), 30)]
            if len(times) > 1:
                period = float(np.median(np.diff(times)))
                t.fps = 1e9 / period if period > 0 else None


def _limited(it: Iterator[Any], n: int) -> Iterator[Any]:
    for i, x in enumerate(it):
        if i >= n:
            return
        yield x


def _base(name: str) -> str:
    return _TRANSPORT.sub("", name)


def _info_for(topics: dict[str, _Topic], image: _Topic) -> _Topic | None:
    """The CameraInfo of an image topic: ``<namespace>/camera_info`` walking up, else the same frame."""
    ns = _base(image.name).rsplit("/", 1)[0]
    while ns:
        cand = topics.get(f"{ns}/camera_info")
        if cand is not None and cand.kind == "camera_info" and cand.count:
            return cand
        ns = ns.rsplit("/", 1)[0]
    return None


def _color_score(t: _Topic) -> tuple[int, ...]:
    n = t.name.lower()
    return (0 if _IR_WORDS.search(n) else 1, 1 if _COLOR_WORDS.search(n) else 0,
            1 if t.msgtype in _IMAGE else 0, 0 if "rect" in n else 1, t.count)


def _depth_score(t: _Topic, color: _Topic | None) -> tuple[int, ...]:
    aligned = _is_aligned(t, color)
    return (1 if aligned else 0, 1 if t.msgtype in _IMAGE else 0, 1 if "depth" in t.name.lower() else 0, t.count)


def _is_aligned(depth: _Topic, color: _Topic | None) -> bool:
    if _ALIGNED.search(depth.name.lower()):
        return True
    return (color is not None and bool(depth.frame_id) and depth.frame_id == color.frame_id
            and (depth.width, depth.height) == (color.width, color.height))


def _choose(topics: dict[str, _Topic], override: tuple[str, str] | None) -> tuple[_Topic, _Topic, list[str]]:
    notes: list[str] = []
    images = [t for t in topics.values() if t.kind in _IMAGE_KINDS]
    if override is not None:
        chosen = []
        for role, name in zip(("colour", "depth"), override, strict=True):
            t = topics.get(name)
            if t is None or t.first is None:
                raise DepthfixError(f"--topics: the bag has no {role} image topic {name}",
                                    problems=[f"{x.name} ({x.msgtype.rsplit('/', 1)[-1]}, {x.encoding})"
                                              for x in images] or ["(no image topics)"],
                                    hint="give two of the image topics listed, COLOR,DEPTH")
            chosen.append(t)
        notes.append("topics given with --topics")
        return chosen[0], chosen[1], notes
    colors = sorted((t for t in images if t.kind != "depth"), key=_color_score, reverse=True)
    depths = [t for t in images if t.kind == "depth"]
    if not colors or not depths:
        _refuse_missing("colour" if not colors else "depth", topics)
    color = colors[0]
    depth = max(depths, key=lambda t: _depth_score(t, color))
    if len(colors) > 1:
        notes.append(f"colour: {color.name} chosen of {len(colors)} colour topics")
    if len(depths) > 1:
        notes.append(f"depth: {depth.name} chosen of {len(depths)} depth topics"
                     + (" (aligned to colour)" if _is_aligned(depth, color) else ""))
    return color, depth, notes


def _refuse_missing(missing: str, topics: dict[str, _Topic]) -> None:
    """Refuse a bag without a usable colour or depth topic, saying what its image topics hold."""
    listing = [f"{t.name} ({t.msgtype.rsplit('/', 1)[-1]}, {t.count} messages{', ' * bool(t.encoding)}{t.encoding})"
               for t in topics.values()] or ["(no topics)"]
    unread = [t for t in topics.values() if t.kind == "other" and t.first is not None  # meant as depth, or not:
              and ("depth" in t.name.lower() or bool(re.search(r"16|32|64", t.encoding))) == (missing == "depth")]
    empty = [t.name for t in topics.values() if t.msgtype in _IMAGE + _COMPRESSED and not t.count]
    if unread:
        raise DepthfixError(f"the bag has no {missing} image topic depthfix reads: "
                            + ", ".join(f"{t.name} has encoding {t.encoding!r}" for t in unread), problems=listing,
                            hint=f"depth must be {', '.join(DEPTH_ENCODINGS)} (16UC1 in mm, 32FC1 in m) and colour "
                                 f"one of {', '.join(COLOR_ENCODINGS)}; record the driver's raw topics")
    if empty:
        raise DepthfixError(f"the bag has no {missing} image topic with messages: {', '.join(empty)} "
                            f"{'holds' if len(empty) == 1 else 'hold'} 0 messages", problems=listing,
                            hint="the recording ended before the camera published a frame; record again for longer")
    raise DepthfixError(f"the bag has no {missing} image topic", problems=listing,
                        hint="record the camera's colour and depth image topics (with their camera_info), "
                             "or name them with --topics COLOR,DEPTH")


@dataclass
class _Plan:
    color: _Topic
    depth: _Topic
    color_info: _Topic | None
    depth_info: _Topic | None
    aligned: bool
    notes: list[str]


def _plan(topics: dict[str, _Topic], override: tuple[str, str] | None) -> _Plan:
    color, depth, notes = _choose(topics, override)
    aligned = _is_aligned(depth, color)
    if not aligned and override is not None and depth.frame_id == color.frame_id and depth.frame_id:
        aligned = (depth.width, depth.height) == (color.width, color.height)
    return _Plan(color, depth, _info_for(topics, color), _info_for(topics, depth), aligned, notes)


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
        topics = _survey(reader)
    finally:
        reader.close()
    streams = tuple(t.stream() for t in sorted(topics.values(), key=lambda t: t.name))
    try:
        plan = _plan(topics, None)
    except DepthfixError as exc:
        return Listing(_kind(path), streams, {"color": None, "depth": None}, (str(exc).split("\n")[0],))
    notes = [*plan.notes, "depth is aligned to colour" if plan.aligned else
             "depth is in its own frame: it will be aligned to colour with both camera_info topics and /tf_static"]
    return Listing(_kind(path), streams, {"color": plan.color.name, "depth": plan.depth.name,
                                          "color_info": plan.color_info.name if plan.color_info else None,
                                          "depth_info": plan.depth_info.name if plan.depth_info else None},
                   tuple(notes))


def _check_encodings(plan: _Plan) -> None:
    """Refuse, before reading frames, a colour or depth topic whose encoding depthfix cannot decode."""
    c, d = plan.color, plan.depth
    if c.msgtype in _IMAGE and c.encoding not in COLOR_ENCODINGS:
        raise DepthfixError(f"the colour topic {c.name} has encoding {c.encoding!r}, which depthfix does not read",
                            hint=f"colour must be one of {', '.join(COLOR_ENCODINGS)}; pick a topic with --topics")
    if d.msgtype in _IMAGE and d.encoding not in DEPTH_ENCODINGS:
        raise DepthfixError(f"the depth topic {d.name} has encoding {d.encoding!r}, which is not a depth encoding "
                            "depthfix reads", hint="depth must be 16UC1 (mm) or 32FC1 (m); pick a topic with --topics")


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

        survey = _survey(self._reader)
        plan = _plan(survey, topics)
        self.plan = plan
        _check_encodings(plan)
        params = driver_parameters(self._reader, survey)
        color_k, depth_k, infos = camera_infos(self._reader, plan, params)
        self._reprojector: DepthReprojector | None = None
        alignment = {"method": "none", "note": "the depth topic is aligned to colour by the driver",
                     "depth_topic": plan.depth.name}
        if not plan.aligned:
            self._reprojector, alignment = alignment_for(self._reader, survey, plan, color_k, depth_k, self._params)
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

    def _stamps(self, topic: _Topic) -> list[int]:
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
        return decode_color_image(msg, what) if conn.msgtype in _IMAGE else decode_compressed_color(msg, what)

    def _depth(self, raw: bytes, conn: Any, j: int) -> np.ndarray:
        msg = self._reader.deserialize(raw, conn.msgtype)
        what = f"{conn.topic} message {j}"
        if conn.msgtype in _IMAGE:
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

