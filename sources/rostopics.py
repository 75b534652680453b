"""Which topics of a ROS bag hold colour and depth: every topic surveyed, the two read chosen.

For :mod:`depthfix.sources.ros`. Each topic's message type, count and rate,
and an image topic's encoding, size and frame from its first message
(:func:`survey`); then a colour topic (``color``, ``rgb``...; raw before
compressed; infrared last) and a depth topic, preferring one already aligned
to colour (``aligned_depth_to_color``, ``depth_registered``, or depth in the
colour camera's frame at its size), each with its ``CameraInfo``
(:func:`plan_topics`); ``--topics COLOR,DEPTH`` overrides the choice.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from depthfix.errors import DepthfixError
from depthfix.sources.base import Stream
from depthfix.sources.rosmessages import COLOR_ENCODINGS, DEPTH_ENCODINGS

__all__ = ["IMAGE_TYPES", "Plan", "Topic", "check_encodings", "plan_topics", "survey"]

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/Image")
"""The raw image message types, ROS 2 and ROS 1 (the compressed ones are decoded otherwise)."""
_COMPRESSED = ("sensor_msgs/msg/CompressedImage", "sensor_msgs/CompressedImage")
_INFO = ("sensor_msgs/msg/CameraInfo", "sensor_msgs/CameraInfo")
_TF = ("tf2_msgs/msg/TFMessage", "tf2_msgs/TFMessage")
_ALIGNED = re.compile(r"aligned_depth_to_(color|colour|rgb)|depth_registered|registered_depth|/registered")
_COLOR_WORDS = re.compile(r"colou?r|rgb|/left/|image_color")
_IR_WORDS = re.compile(r"infra|/ir/|/ir$|mono|confidence|disparity")
_INFRARED = re.compile(r"infra|/ir/|/ir$|/ir_")
_IMAGE_KINDS = ("color", "infrared", "depth")
_TRANSPORT = re.compile(r"/(compressed|compressedDepth|theora|zstd)$")


@dataclass
class Topic:
    """One topic of a bag, with what its first message says of an image topic.

    Attributes
    ----------
    name, msgtype : str
    count : int
        Messages recorded.
    connections : list
        rosbags connections of the topic.
    first : message or None
        The first message of an image topic.
    kind : str
        ``color``, ``infrared``, ``depth``, ``camera_info``, ``tf`` or ``other``.
    encoding, frame_id : str
    width, height : int or None
    fps : float or None
        From the bag's message times (median period).
    """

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
        """The topic as a listed :class:`~depthfix.sources.base.Stream`."""
        return Stream(self.name, self.kind, self.encoding or self.msgtype.rsplit("/", 1)[-1], self.width,
                      self.height, self.fps, self.count)


def _first(reader: Any, conns: list[Any]) -> Any:
    for conn, _, raw in reader.messages(connections=conns):
        return reader.deserialize(raw, conn.msgtype)
    return None


def survey(reader: Any) -> dict[str, Topic]:
    """Every topic, with the image topics' encoding, size and frame from their first message.

    Parameters
    ----------
    reader : rosbags.highlevel.AnyReader
        Open.

    Returns
    -------
    dict
        ``{topic name: Topic}``.
    """
    topics: dict[str, Topic] = {}
    for name, info in reader.topics.items():
        t = Topic(name, str(info.msgtype), int(info.msgcount or 0), list(info.connections))
        topics[name] = t
        if t.msgtype in _INFO:
            t.kind = "camera_info"
        elif t.msgtype in _TF:
            t.kind = "tf"
        elif t.msgtype in IMAGE_TYPES + _COMPRESSED and t.count:
            msg = _first(reader, t.connections)
            if msg is None:
                continue
            t.first = msg
            t.frame_id = str(msg.header.frame_id).lstrip("/")
            t.kind = _image_kind(t, msg)
    _rates(reader, topics)
    return topics


def _image_kind(t: Topic, msg: Any) -> str:
    """``depth``, ``infrared``, ``color``, or ``other`` for an encoding depthfix reads as neither (set on ``t``)."""
    if t.msgtype in IMAGE_TYPES:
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


def _rates(reader: Any, topics: dict[str, Topic]) -> None:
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


def _info_for(topics: dict[str, Topic], image: Topic) -> Topic | None:
    """The CameraInfo of an image topic: ``<namespace>/camera_info`` walking up, else the same frame."""
    ns = _base(image.name).rsplit("/", 1)[0]
    while ns:
        cand = topics.get(f"{ns}/camera_info")
        if cand is not None and cand.kind == "camera_info" and cand.count:
            return cand
        ns = ns.rsplit("/", 1)[0]
    return None


def _color_score(t: Topic) -> tuple[int, ...]:
    n = t.name.lower()
    return (0 if _IR_WORDS.search(n) else 1, 1 if _COLOR_WORDS.search(n) else 0,
            1 if t.msgtype in IMAGE_TYPES else 0, 0 if "rect" in n else 1, t.count)


def _depth_score(t: Topic, color: Topic | None) -> tuple[int, ...]:
    aligned = _is_aligned(t, color)
    return (1 if aligned else 0, 1 if t.msgtype in IMAGE_TYPES else 0, 1 if "depth" in t.name.lower() else 0, t.count)


def _is_aligned(depth: Topic, color: Topic | None) -> bool:
    if _ALIGNED.search(depth.name.lower()):
        return True
    return (color is not None and bool(depth.frame_id) and depth.frame_id == color.frame_id
            and (depth.width, depth.height) == (color.width, color.height))


def _choose(topics: dict[str, Topic], override: tuple[str, str] | None) -> tuple[Topic, Topic, list[str]]:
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


def _refuse_missing(missing: str, topics: dict[str, Topic]) -> None:
    """Refuse a bag without a usable colour or depth topic, saying what its image topics hold."""
    listing = [f"{t.name} ({t.msgtype.rsplit('/', 1)[-1]}, {t.count} messages{', ' * bool(t.encoding)}{t.encoding})"
               for t in topics.values()] or ["(no topics)"]
    unread = [t for t in topics.values() if t.kind == "other" and t.first is not None  # meant as depth, or not:
              and ("depth" in t.name.lower() or bool(re.search(r"16|32|64", t.encoding))) == (missing == "depth")]
    empty = [t.name for t in topics.values() if t.msgtype in IMAGE_TYPES + _COMPRESSED and not t.count]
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
class Plan:
    """The topics a bag is read from.

    Attributes
    ----------
    color, depth : Topic
    color_info, depth_info : Topic or None
        Their ``CameraInfo`` topics.
    aligned : bool
        Depth is already aligned to colour (by the driver).
    notes : list of str
        How the topics were chosen.
    """

    color: Topic
    depth: Topic
    color_info: Topic | None
    depth_info: Topic | None
    aligned: bool
    notes: list[str]


def plan_topics(topics: dict[str, Topic], override: tuple[str, str] | None) -> Plan:
    """The colour and depth topics to read (``override``: ``--topics COLOR,DEPTH``) and their camera_info.

    Raises
    ------
    DepthfixError
        An ``override`` the bag lacks, or no colour or depth image topic depthfix reads.
    """
    color, depth, notes = _choose(topics, override)
    aligned = _is_aligned(depth, color)
    if not aligned and override is not None and depth.frame_id == color.frame_id and depth.frame_id:
        aligned = (depth.width, depth.height) == (color.width, color.height)
    return Plan(color, depth, _info_for(topics, color), _info_for(topics, depth), aligned, notes)


def check_encodings(plan: Plan) -> None:
    """Refuse, before reading frames, a colour or depth topic whose encoding depthfix cannot decode."""
    c, d = plan.color, plan.depth
    if c.msgtype in IMAGE_TYPES and c.encoding not in COLOR_ENCODINGS:
        raise DepthfixError(f"the colour topic {c.name} has encoding {c.encoding!r}, which depthfix does not read",
                            hint=f"colour must be one of {', '.join(COLOR_ENCODINGS)}; pick a topic with --topics")
    if d.msgtype in IMAGE_TYPES and d.encoding not in DEPTH_ENCODINGS:
        raise DepthfixError(f"the depth topic {d.name} has encoding {d.encoding!r}, which is not a depth encoding "
                            "depthfix reads", hint="depth must be 16UC1 (mm) or 32FC1 (m); pick a topic with --topics")
