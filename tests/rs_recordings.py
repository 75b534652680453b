"""Genuine RealSense recordings, written at test time by librealsense itself.

pyrealsense2's ``software_device`` is a camera made of software: we give it a
depth sensor and a colour sensor with real stream profiles, intrinsics, an
extrinsic and sensor options, wrap it in ``rs.recorder`` and push frames into
it. The file that comes out is what the RealSense Viewer would write for a
real camera: pyrealsense2 2.59 writes a ROS 2 ``.db3``, 2.57 a ROS 1 ``.bag``
(``tests/data/make_realsense_bags.py`` runs this module under 2.57.7 to make
the committed ``.bag`` files).

Only numpy and pyrealsense2 are imported, so the module runs in a bare
environment holding an older pyrealsense2.
"""

from __future__ import annotations

import gc
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["DEVICE", "StreamSpec", "write_recording"]

DEVICE = {"name": "Intel RealSense D415", "serial": "819312071234", "firmware": "5.16.0.1"}

_BPP = {"z16": 2, "rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "y8": 1, "y16": 2, "yuyv": 2, "raw16": 2}


@dataclass(frozen=True)
class StreamSpec:
    """One video stream of the software camera.

    Attributes
    ----------
    width, height : int
    fx, fy, ppx, ppy : float
        Pixels; stored by librealsense as float32.
    fps : int
    model : str
        ``rs.distortion`` name.
    coeffs : tuple of float
    """

    width: int
    height: int
    fx: float
    fy: float
    ppx: float
    ppy: float
    fps: int = 30
    model: str = "brown_conrady"
    coeffs: tuple[float, ...] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))


def _video_stream(rs, spec: StreamSpec, kind: str, fmt: str, uid: int):
    intr = rs.intrinsics()
    intr.width, intr.height = spec.width, spec.height
    intr.fx, intr.fy, intr.ppx, intr.ppy = spec.fx, spec.fy, spec.ppx, spec.ppy
    intr.model = getattr(rs.distortion, spec.model)
    intr.coeffs = list(spec.coeffs)
    vs = rs.video_stream()
    vs.type = getattr(rs.stream, kind)
    vs.index, vs.uid = 0, uid
    vs.width, vs.height, vs.fps = spec.width, spec.height, spec.fps
    vs.bpp = _BPP[fmt]
    vs.fmt = getattr(rs.format, fmt)
    vs.intrinsics = intr
    return vs


def _add_options(rs, sensor, options: Mapping[str, float]) -> None:
    for name, value in options.items():
        opt = getattr(rs.option, name)
        # Measured: pyrealsense2's option_range(min, max, c, d) keeps c as the default and d as the step,
        # though its signature names them (step, default).
        sensor.add_option(opt, rs.option_range(min(0.0, value), max(1000.0, value), float(value), 1.0), True)
        sensor.set_option(opt, float(value))


def write_recording(path: str | Path, *, depths: Sequence[np.ndarray] | None, colors: Sequence[np.ndarray] | None,
                    depth_spec: StreamSpec | None = None, color_spec: StreamSpec | None = None,
                    depth_units: float = 0.001, rotation: Sequence[Sequence[float]] | None = None,
                    translation_m: Sequence[float] = (0.0, 0.0, 0.0), color_format: str = "rgb8",
                    timestamps_ms: Sequence[float] | None = None, frame_numbers: Sequence[int] | None = None,
                    color_frame_numbers: Sequence[int] | None = None,
                    depth_options: Mapping[str, float] | None = None, device: Mapping[str, str] | None = None,
                    skip_color: Sequence[int] = (), extrinsic: bool = True, baseline_mm: float | None = None) -> Path:
    """Record frames through a software camera with ``rs.recorder``.

    Parameters
    ----------
    path : path
        ``.db3`` (pyrealsense2 >= 2.58) or ``.bag`` (up to 2.57).
    depths : list of (h, w) uint16, or None for no depth stream
    colors : list of (h, w, c) uint8 in ``color_format`` byte order, or None for no colour stream
    depth_spec, color_spec : StreamSpec
    depth_units : float
        The depth sensor's read-only ``depth_units`` option, metres per unit.
    baseline_mm : float, optional
        The depth sensor's read-only ``stereo_baseline`` option, mm (a D400 reports its imagers' distance).
    rotation : (3, 3) row-major, optional
        Depth-to-colour rotation (``p_color = R @ p_depth + t``); identity by default.
    translation_m : (3,) float, m
    color_format : str
        ``rs.format`` name of the colour stream (``rgb8``, ``bgr8``, ``y16``...).
    timestamps_ms : list of float, optional
        Per frame (both streams); 1000 + k * 1000 / fps by default. A 0 plants the timestamp-0 quirk.
    frame_numbers, color_frame_numbers : list of int, optional
        Per frame; 1, 2, ... by default, the colour's equal to the depth's.
    depth_options : dict, optional
        ``rs.option`` name -> value, writable options of the depth sensor.
    device : dict, optional
        ``name``, ``serial``, ``firmware``.
    skip_color : list of int
        Frames whose colour is not recorded.
    extrinsic : bool
        Register the depth-to-colour extrinsic (False: a recording that cannot be aligned).
    """
    import pyrealsense2 as rs

    path = Path(path)
    n = len(depths if depths is not None else colors)
    spec_d = depth_spec or color_spec
    spec_c = color_spec or depth_spec
    fps = (spec_c or spec_d).fps
    stamps = list(timestamps_ms) if timestamps_ms is not None else [1000.0 + k * 1000.0 / fps for k in range(n)]
    numbers = list(frame_numbers) if frame_numbers is not None else list(range(1, n + 1))
    cnumbers = list(color_frame_numbers) if color_frame_numbers is not None else numbers
    dev = dict(DEVICE, **(device or {}))

    sd = rs.software_device()
    sd.register_info(rs.camera_info.name, dev["name"])
    sd.register_info(rs.camera_info.serial_number, dev["serial"])
    sd.register_info(rs.camera_info.firmware_version, dev["firmware"])
    plan = []
    if depths is not None:
        ds = sd.add_sensor("Stereo Module")
        dprof = ds.add_video_stream(_video_stream(rs, spec_d, "depth", "z16", 0)).as_video_stream_profile()
        ds.add_read_only_option(rs.option.depth_units, float(depth_units))
        if baseline_mm is not None:
            ds.add_read_only_option(rs.option.stereo_baseline, float(baseline_mm))
        _add_options(rs, ds, depth_options or {})
        plan.append(("depth", ds, dprof, depths, "z16", numbers))
    if colors is not None:
        cs = sd.add_sensor("RGB Camera")
        cprof = cs.add_video_stream(_video_stream(rs, spec_c, "color", color_format, 1)).as_video_stream_profile()
        plan.append(("color", cs, cprof, colors, color_format, cnumbers))
    if depths is not None and colors is not None and extrinsic:
        ext = rs.extrinsics()
        r = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
        ext.rotation = [float(x) for x in r.T.ravel()]  # librealsense stores it column-major
        ext.translation = [float(x) for x in translation_m]
        dprof.register_extrinsics_to(cprof, ext)

    recorder = rs.recorder(str(path), sd)
    for _, sensor, prof, *_ in plan:
        sensor.open(prof)
    sink = rs.frame_queue(4 * n + 8)
    for _, sensor, *_ in plan:
        sensor.start(sink)
    for k in range(n):
        for kind, sensor, prof, images, fmt, nums in plan:
            if kind == "color" and k in skip_color:
                continue
            img = np.ascontiguousarray(images[k])
            f = rs.software_video_frame()
            f.pixels = img
            f.bpp = _BPP[fmt]
            f.stride = img.shape[1] * _BPP[fmt]
            f.timestamp = float(stamps[k])
            f.domain = rs.timestamp_domain.hardware_clock
            f.frame_number = int(nums[k])
            f.profile = prof
            sensor.on_video_frame(f)
    for _, sensor, *_ in plan:
        sensor.stop()
    for _, sensor, *_ in plan:
        sensor.close()
    recorder.pause()
    # The file is finalised only when the recorder's last reference goes.
    del recorder, sink, plan, sd
    gc.collect()
    return path


# -- The scenes of the committed .bag files and of the matching .db3 files made at test time ----------------------

RAW_SPEC = StreamSpec(64, 48, 60.123456, 60.5, 31.7, 24.2)
RAW_UNITS = 0.00012345
RAW_OPTIONS = {"laser_power": 210.0, "visual_preset": 3.0}
RAW_BASELINE_MM = 55.0  # a D415's (the committed 2.57 .bag was recorded without it)
PLANE_DEPTH = StreamSpec(64, 48, 58.0, 58.0, 31.6, 23.4)
PLANE_COLOR = StreamSpec(64, 48, 62.0, 62.5, 32.2, 24.1)
PLANE_UNITS = 0.0001
PLANE_TRANSLATION_M = (0.015, 0.0003, 0.0008)
PLANES = ((0.0, 0.0, 1.0, 0.6), (0.15, -0.1, 1.0, 0.6))  # (nx, ny, nz, d): n . p = d |n| in the depth camera, m


def raw_frames(n: int, spec: StreamSpec = RAW_SPEC) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Closed-form depth (uint16) and RGB colour frames, all values distinct enough to catch any mix-up."""
    v, u = np.mgrid[0:spec.height, 0:spec.width]
    depths = [((u * 131 + v * 977 + k * 7919) % 60000 + 1).astype(np.uint16) for k in range(n)]
    colors = [np.stack(((u * 3 + k) % 256, (v * 5 + 2 * k) % 256, (u + v + 7 * k) % 256), axis=-1).astype(np.uint8)
              for k in range(n)]
    return depths, colors


def plane_rotation() -> np.ndarray:
    """The depth-to-colour rotation of the plane scene (1.2 deg about x, -0.8 about y, 0.5 about z), exact."""
    ax, ay, az = np.radians([1.2, -0.8, 0.5])
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    rz = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
    return rz @ ry @ rx


def plane_z(spec: StreamSpec, plane: Sequence[float]) -> np.ndarray:
    """z (m) at each pixel centre of a camera looking at the plane ``n . p = d |n|``."""
    n = np.asarray(plane[:3], dtype=float)
    d = float(plane[3]) * np.linalg.norm(n)
    v, u = np.mgrid[0:spec.height, 0:spec.width]
    return d / (n[0] * (u - spec.ppx) / spec.fx + n[1] * (v - spec.ppy) / spec.fy + n[2])


def plane_depths() -> list[np.ndarray]:
    """The plane scene's depth frames, raw units."""
    return [np.rint(plane_z(PLANE_DEPTH, p) / PLANE_UNITS).astype(np.uint16) for p in PLANES]


def plane_in_color(plane: Sequence[float]) -> np.ndarray:
    """z (m) the colour camera sees of a depth-camera plane (the oracle of aligned depth)."""
    r = plane_rotation()
    n = np.asarray(plane[:3], dtype=float)
    d = float(plane[3]) * np.linalg.norm(n)
    nc = r @ n
    dc = d + nc @ np.asarray(PLANE_TRANSLATION_M)
    return plane_z(PLANE_COLOR, (*nc, dc / np.linalg.norm(nc)))


def write_raw(path: str | Path, n: int = 5, zero_timestamp: int | None = 4) -> Path:
    """The raw scene: depth and colour one camera (pass-through), frame ``zero_timestamp`` with timestamp 0."""
    depths, colors = raw_frames(n)
    stamps = [1000.0 + k * 1000.0 / 30 for k in range(n)]
    if zero_timestamp is not None:
        stamps[zero_timestamp] = 0.0
    return write_recording(path, depths=depths, colors=colors, depth_spec=RAW_SPEC, color_spec=RAW_SPEC,
                           depth_units=RAW_UNITS, timestamps_ms=stamps, depth_options=RAW_OPTIONS,
                           baseline_mm=RAW_BASELINE_MM)


def write_plane(path: str | Path) -> Path:
    """The plane scene: a fronto-parallel and a tilted plane, colour rotated and moved from depth."""
    depths = plane_depths()
    colors = [np.full((PLANE_COLOR.height, PLANE_COLOR.width, 3), 90 + 40 * k, np.uint8) for k in range(len(depths))]
    return write_recording(path, depths=depths, colors=colors, depth_spec=PLANE_DEPTH, color_spec=PLANE_COLOR,
                           depth_units=PLANE_UNITS, rotation=plane_rotation(), translation_m=PLANE_TRANSLATION_M)
