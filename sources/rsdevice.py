"""What a librealsense device says about itself, through pyrealsense2.

For :mod:`depthfix.sources.realsense` (and :mod:`depthfix.sources.rslive`):
the device's and sensors' camera info, every sensor's options and filters,
the stream profiles a recording holds and the sensor that streams each, and
a profile's intrinsics and ``capture.json`` stream record. Each function
takes the pyrealsense2 objects it reads (and the ``pyrealsense2`` module as
``rs`` where it needs its enums), so importing this module imports no
pyrealsense2.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError
from depthfix.sources import rsfile
from depthfix.sources.rsbag import COLOR_FORMATS, missing_stream, stream_intrinsics, stream_record

__all__ = ["camera_info", "db3_depth_units_text", "enum_name", "profile_intrinsics", "profile_record",
           "recorded_profiles", "sensor_filters", "sensor_of", "sensor_options", "stream_name"]


def enum_name(value: Any) -> str:
    """The member name of a pyrealsense2 enum value (``rs.option.laser_power`` -> ``laser_power``).

    ``str()`` rather than ``.name``: ``rs.camera_info`` has a member called ``name``, which shadows the
    attribute.
    """
    return str(value).split(".", 1)[-1]


def camera_info(rs: Any, obj: Any) -> dict[str, str]:
    """``{camera info name: value}`` of a device or sensor, for what it supports."""
    return {enum_name(k): obj.get_info(k) for k in rs.camera_info.__members__.values() if obj.supports(k)}


def profile_intrinsics(profile: Any, depth_scale: float) -> Intrinsics:
    """A video stream profile's intrinsics (float32 values), with ``depth_scale`` (m per unit)."""
    i = profile.as_video_stream_profile().get_intrinsics()
    return stream_intrinsics(stream_name(profile), width=i.width, height=i.height, fx=rsfile.float32(i.fx),
                             fy=rsfile.float32(i.fy), ppx=rsfile.float32(i.ppx), ppy=rsfile.float32(i.ppy),
                             depth_scale=depth_scale, model=i.model.name, coeffs=tuple(map(rsfile.float32, i.coeffs)))


def stream_name(profile: Any) -> str:
    """A profile's name as librealsense's recordings spell it (``Depth_0``, ``Color_0``, ``Infrared_1``)."""
    return f"{profile.stream_type().name.capitalize()}_{profile.stream_index()}"


def profile_record(profile: Any, k: Intrinsics, sensor: str, counts: Mapping[str, int]) -> dict[str, Any]:
    """The ``capture.json`` ``streams`` entry of a profile (``counts``: frames per stream name, when known)."""
    name = stream_name(profile)
    st = rsfile.RsStream(sensor=0, name=name, kind=profile.stream_type().name, encoding=profile.format().name,
                         fps=float(profile.fps()), width=k.width, height=k.height,
                         intrinsics={"fx": k.fx, "fy": k.fy, "ppx": k.ppx, "ppy": k.ppy, "model": k.model,
                                     "coeffs": list(k.coeffs)}, topic="", count=counts.get(name))
    return stream_record(st, sensor)


def sensor_options(sensor: Any) -> tuple[dict[str, float], dict[str, str]]:
    """A sensor's option values (float32) and, where librealsense gives one, what each value means."""
    values, meanings = {}, {}
    for opt in sensor.get_supported_options():
        try:
            v = sensor.get_option(opt)
        except RuntimeError:
            continue
        values[opt.name] = rsfile.float32(v)
        try:
            text = sensor.get_option_value_description(opt, v)
        except RuntimeError:
            text = None
        if text:
            meanings[opt.name] = text
    return values, meanings


def sensor_filters(rs: Any, sensor: Any) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(filters the camera applies itself, filters librealsense recommends but nobody applied).

    Each is ``{name, sensor, options}``; an applied one adds ``where``.
    """
    def describe(block: Any) -> dict[str, Any]:
        opts = {}
        for o in block.get_supported_options():
            try:
                opts[o.name] = rsfile.float32(block.get_option(o))
            except RuntimeError:
                continue
        name = block.get_info(rs.camera_info.name) if block.supports(rs.camera_info.name) else type(block).__name__
        return {"name": name, "sensor": sensor.name, "options": opts}

    applied, recommended = [], []
    try:
        for f in sensor.query_embedded_filters():
            d = describe(f)
            if d["options"].get("enabled", 1):
                applied.append({**d, "where": "on the camera"})
    except (RuntimeError, AttributeError):
        pass
    try:
        recommended = [describe(f) for f in sensor.get_recommended_filters()]
    except RuntimeError:
        pass
    return applied, recommended


def sensor_of(device: Any, profile: Any) -> Any:
    """The sensor of ``device`` that streams ``profile``."""
    for s in device.query_sensors():
        if any(p.unique_id() == profile.unique_id() for p in s.get_stream_profiles()):
            return s
    raise DepthfixError(f"no sensor of the device streams {profile.stream_name()}")


def recorded_profiles(rs: Any, device: Any, name: str) -> tuple[Any, Any]:
    """The recording's depth and colour profiles (the first of each), refusing what cannot be read."""
    found = [(s, p) for s in device.query_sensors() for p in s.get_stream_profiles() if p.is_video_stream_profile()]
    depth = [p for _, p in found if p.stream_type() == rs.stream.depth]
    color = [p for _, p in found if p.stream_type() == rs.stream.color]
    streams = [f"{stream_name(p)} ({p.format().name} {p.as_video_stream_profile().width()}x"
               f"{p.as_video_stream_profile().height()} {p.fps():g} fps)" for _, p in found]
    for kind, profs in (("depth", depth), ("colour", color)):
        if not profs:
            raise missing_stream(name, kind, streams)
    if depth[0].format() != rs.format.z16:
        raise DepthfixError(f"{name}: depth in format {depth[0].format().name}, which depthfix does not read",
                            hint="record depth as z16")
    if color[0].format().name not in COLOR_FORMATS:
        raise DepthfixError(f"{name}: colour in format {color[0].format().name}, which depthfix does not read",
                            hint="record colour as " + ", ".join(COLOR_FORMATS))
    return depth[0], color[0]


def db3_depth_units_text(file: Any) -> str | None:
    """The depth units as a ``.db3`` recording's text holds them (6 decimals), or None without a file."""
    if not file:
        return None
    _, text = rsfile.read_recording(Path(file)).depth_units()
    return text
