"""The geometry and timing of a ROS bag's camera topics: CameraInfo, TF alignment, stamp pairing, parameters.

Helpers of :mod:`depthfix.sources.ros`: the colour and depth intrinsics from
their ``CameraInfo`` topics, the depth-to-colour transform composed along
``/tf_static`` into a :class:`~depthfix.sources.align.reproject.DepthReprojector`, the
pairing of colour and depth by header stamp, and the driver's parameters
when the bag recorded ``/parameter_events``.

>>> pair_stamps([10_000_000, 43_000_000, 76_000_000], [11_000_000, 80_000_000])
([(0, 0), (2, 1)], [(1, 0.043, 'no depth frame within half a frame period (16.5 ms) of its stamp')])
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np

from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError
from depthfix.sources.align.reproject import ALIGNED_DEPTH_SCALE, DepthReprojector, ReprojectParams
from depthfix.sources.rosmessages import (
    FLOAT_DEPTH_SCALE,
    MM_DEPTH_SCALE,
    camera_info_intrinsics,
    tf_edges,
    transform_between,
)

__all__ = ["alignment_for", "camera_infos", "check_tf_tree", "depth_scale_of", "driver_parameters", "pair_stamps",
           "recorded_depth_units"]

MAX_CAMERA_TF_MM = 10_000.0
"""Longest translation of a transform between a camera's optical frames, mm: a stereo baseline is centimetres."""


def depth_scale_of(encoding: str) -> float:
    """Metres per raw unit of a depth topic's frames as depthfix stores them."""
    return FLOAT_DEPTH_SCALE if encoding.split(";")[0].strip() == "32FC1" else MM_DEPTH_SCALE


def _first_message(reader: Any, topic: Any) -> Any:
    for conn, _, raw in reader.messages(connections=topic.connections):
        return reader.deserialize(raw, conn.msgtype)
    return None


def _intrinsics(reader: Any, info_topic: Any, image: Any, scale: float, role: str) -> tuple[Intrinsics, dict]:
    if info_topic is None:
        raise DepthfixError(f"the bag has no camera_info topic for the {role} topic {image.name}",
                            hint="record the driver's camera_info topics with the images "
                                 "(ros2 bag record ... <namespace>/camera_info)")
    msg = _first_message(reader, info_topic)
    rectified = "rect" in image.name.lower()
    k = camera_info_intrinsics(msg, scale, rectified=rectified, what=info_topic.name)
    if image.width and (k.width, k.height) != (image.width, image.height):
        raise DepthfixError(f"{info_topic.name} describes {k.width}x{k.height} images but {image.name} is "
                            f"{image.width}x{image.height}",
                            hint="binned or cropped streams are not supported; record at the calibrated size")
    record = {"topic": info_topic.name, "frame_id": str(msg.header.frame_id), "distortion_model":
              str(msg.distortion_model), "D": [float(x) for x in getattr(msg, "d", getattr(msg, "D", []))],
              "K": [float(x) for x in getattr(msg, "k", getattr(msg, "K", []))], "model": k.model,
              "used": "P (rectified image)" if rectified and k.model == "none" else "K and D"}
    return k, record


def recorded_depth_units(params: dict) -> float | None:
    """The driver's depth units (m), when the bag recorded them (realsense-ros ``depth_module.depth_units``).

    realsense-ros publishes 16UC1 depth in the device's units, which are not
    millimetres when changed (the D405's default is 0.0001 m).
    """
    for node in (params.get("ros_parameters") or {}).values():
        for name, value in node.items():
            if name.endswith("depth_units") and isinstance(value, float) and 0 < value < 1:
                return value
    return None


def camera_infos(reader: Any, plan: Any, params: dict | None = None) -> tuple[Intrinsics, Intrinsics | None, dict]:
    """The colour intrinsics (with the frames' depth scale), the depth camera's (None when aligned) and their record."""
    scale = depth_scale_of(plan.depth.encoding)
    units = recorded_depth_units(params or {})
    if units is not None and scale == MM_DEPTH_SCALE:
        scale = units
    color_k, color_rec = _intrinsics(reader, plan.color_info, plan.color, scale, "colour")
    records = {"color": color_rec, "depth_scale_from": "the driver's depth_units parameter" if units else
               "the encoding (16UC1: mm, REP 118; 32FC1: m)"}
    depth_k = None
    if not plan.aligned:
        depth_k, records["depth"] = _intrinsics(reader, plan.depth_info, plan.depth, scale, "depth")
    return color_k, depth_k, records


def _tf_edges(reader: Any, survey: dict) -> tuple[list, list[str]]:
    edges: list = []
    used = []
    for name in ("/tf_static", "tf_static", "/tf", "tf"):
        t = survey.get(name)
        if t is None or t.kind != "tf":
            continue
        used.append(name)
        for i, (conn, _, raw) in enumerate(reader.messages(connections=t.connections)):
            if name.endswith("/tf") and i >= 200:  # dynamic TF: the first messages are enough for camera frames
                break
            edges += tf_edges(reader.deserialize(raw, conn.msgtype))
    return edges, used


def check_tf_tree(edges: list, used: list[str]) -> dict[tuple[str, str], Any]:
    """Refuse a TF tree no driver publishes: a frame with two parents, or a loop.

    (A non-finite transform or a zero quaternion is refused when it is read, by
    :func:`~depthfix.sources.rosmessages.tf_edges`.)

    Parameters
    ----------
    edges : list of (parent, child, Pose)
        In bag order; a pair repeated (a latched or dynamic transform) keeps its first value.
    used : list of str
        The TF topics read, for messages.

    Returns
    -------
    dict
        ``{(parent, child): parent_from_child}``.
    """
    topics = ", ".join(used) or "TF"
    parent: dict[str, str] = {}
    pairs: dict[tuple[str, str], Any] = {}
    for a, b, pose in edges:
        if a == b:
            raise DepthfixError(f"{topics} holds a transform from frame {a!r} to itself (a loop)",
                                hint="the recording's TF is malformed; record the driver's aligned depth topic")
        if b in parent and parent[b] != a:
            raise DepthfixError(f"{topics} gives frame {b!r} two parents, {parent[b]!r} and {a!r}",
                                hint="each TF frame has one parent; record the driver's aligned depth topic, or "
                                     "one driver's /tf_static")
        parent[b] = a
        pairs.setdefault((a, b), pose)
    for start in parent:
        seen, frame = {start}, start
        while frame in parent:
            frame = parent[frame]
            if frame in seen:
                raise DepthfixError(f"{topics} holds a loop through frame {frame!r}",
                                    hint="the recording's TF is malformed; record the driver's aligned depth topic")
            seen.add(frame)
    return pairs


def _check_path(pairs: dict[tuple[str, str], Any], path: list[str], topics: str) -> None:
    """Refuse a camera-to-camera TF path with a translation over :data:`MAX_CAMERA_TF_MM`."""
    for a, b in itertools.pairwise(path):
        pose = pairs.get((a, b), pairs.get((b, a)))
        far = math.hypot(*pose.t_camera_from_fixture_mm) if pose is not None else 0.0  # no overflow at 1e300
        if far > MAX_CAMERA_TF_MM:
            raise DepthfixError(f"{topics}: the transform between {a!r} and {b!r} on the way from depth to colour "
                                f"moves {far / 1000:.4g} m, more than {MAX_CAMERA_TF_MM / 1000:g} m",
                                hint="a camera's optical frames are centimetres apart; the TF is in another unit "
                                     "or wrong")


def alignment_for(reader: Any, survey: dict, plan: Any, color_k: Intrinsics, depth_k: Intrinsics | None,
                  params: ReprojectParams | None = None) -> tuple[DepthReprojector, dict]:
    """The reprojector that aligns the depth topic to colour, and the ``alignment`` record.

    ``params`` chooses the rule (default ``nearest``).

    Raises
    ------
    DepthfixError
        No depth camera_info, no frame ids, or no TF path between the frames.
    """
    assert depth_k is not None
    cf, df = plan.color.frame_id, plan.depth.frame_id
    if not cf or not df:
        raise DepthfixError(f"colour ({plan.color.name}) and depth ({plan.depth.name}) carry no frame ids, so "
                            "depth cannot be aligned to colour",
                            hint="record the aligned depth topic (realsense-ros: align_depth.enable:=true)")
    edges, used = _tf_edges(reader, survey)
    pairs = check_tf_tree(edges, used)
    found = transform_between(edges, cf, df) if cf != df else None
    if cf == df:
        from depthfix.pose import Pose

        pose, path = Pose.identity(), [df]
    elif found is None:
        size = ("" if (color_k.width, color_k.height) == (depth_k.width, depth_k.height) else
                f" (colour {color_k.width}x{color_k.height}, depth {depth_k.width}x{depth_k.height})")
        raise DepthfixError(f"depth ({plan.depth.name}, frame {df}) is not aligned to colour ({plan.color.name}, "
                            f"frame {cf}){size} and the bag's TF ({', '.join(used) or 'none recorded'}) does not "
                            "connect the two frames", hint="record /tf_static with the images, or record the "
                                                           "driver's aligned depth topic (aligned_depth_to_color)")
    else:
        pose, path = found
        _check_path(pairs, path, ", ".join(used))
    reprojector = DepthReprojector(depth_k, color_k, pose, params,
                                   output_depth_scale=min(ALIGNED_DEPTH_SCALE, depth_k.depth_scale))
    record = {**reprojector.to_json(), "depth_topic": plan.depth.name, "tf_path": path, "tf_topics": used,
              "note": "depth aligned to colour by depthfix (z-buffered reprojection)"}
    return reprojector, record


def pair_stamps(color_ns: list[int], depth_ns: list[int]) -> tuple[list[tuple[int, int]], list[tuple]]:
    """Pair colour and depth messages by header stamp, within half a colour frame period.

    Parameters
    ----------
    color_ns, depth_ns : list of int
        Header stamps in bag order, nanoseconds.

    Returns
    -------
    pairs : list of (colour index, depth index)
        In colour order; each depth message is used once (the nearest colour wins).
    dropped : list of (index, timestamp_s, reason)
        Colour frames without depth, depth frames without colour, and zero stamps.
    """
    c = np.asarray(color_ns, dtype=np.int64)
    d = np.asarray(depth_ns, dtype=np.int64)
    dropped: list[tuple] = []
    ref = c[c > 0] if (c > 0).sum() > 1 else d[d > 0]
    period = float(np.median(np.diff(np.sort(ref)))) if len(ref) > 1 else float("inf")
    half = period / 2.0
    order = np.argsort(d, kind="stable")
    ds = d[order]
    best: dict[int, tuple[int, int]] = {}  # depth index -> (|dt|, colour index)
    for i, st in enumerate(c):
        if st <= 0:
            dropped.append((i, 0.0, "colour header stamp is 0"))
            continue
        k = int(np.searchsorted(ds, st))
        cand = [j for j in (k - 1, k) if 0 <= j < len(ds) and ds[j] > 0]
        if not cand:
            dropped.append((i, float(st) / 1e9, "no depth frame in the recording"))
            continue
        j = min(cand, key=lambda j: abs(int(ds[j]) - int(st)))
        dt = abs(int(ds[j]) - int(st))
        if dt > half:
            reason = f"no depth frame within half a frame period ({half / 1e6:.4g} ms) of its stamp"
            dropped.append((i, float(st) / 1e9, reason))
            continue
        dj = int(order[j])
        if dj in best:
            prev_dt, prev_i = best[dj]
            loser = i if dt >= prev_dt else prev_i
            reason = "its nearest depth frame is paired with a nearer colour frame"
            dropped.append((loser, float(c[loser]) / 1e9, reason))
            if dt >= prev_dt:
                continue
        best[dj] = (dt, i)
    pairs = sorted(((i, dj) for dj, (_, i) in best.items()), key=lambda p: p[0])
    used = {dj for _, dj in pairs}
    for j, st in enumerate(d):
        if j not in used:
            dropped.append((None, float(st) / 1e9, f"depth message {j} has no colour frame within half a frame period"))
    return pairs, dropped


def _param_value(v: Any) -> Any:
    kinds = {1: "bool_value", 2: "integer_value", 3: "double_value", 4: "string_value", 5: "byte_array_value",
             6: "bool_array_value", 7: "integer_array_value", 8: "double_array_value", 9: "string_array_value"}
    name = kinds.get(int(v.type))
    if name is None:
        return None
    out = getattr(v, name)
    if isinstance(out, np.ndarray):
        return out.tolist()
    if isinstance(out, list | tuple):
        return list(out)
    return out


def driver_parameters(reader: Any, survey: dict) -> dict[str, Any]:
    """``{node: {parameter: value}}`` from ``/parameter_events`` (the last value of each), if recorded."""
    t = survey.get("/parameter_events")
    if t is None or t.msgtype != "rcl_interfaces/msg/ParameterEvent":
        return {}
    nodes: dict[str, dict[str, Any]] = {}
    for conn, _, raw in reader.messages(connections=t.connections):
        ev = reader.deserialize(raw, conn.msgtype)
        params = nodes.setdefault(str(ev.node), {})
        for p in list(ev.new_parameters) + list(ev.changed_parameters):
            params[str(p.name)] = _param_value(p.value)
        for p in ev.deleted_parameters:
            params.pop(str(p.name), None)
    return {"ros_parameters": nodes} if nodes else {}
