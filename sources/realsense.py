"""RealSense recordings and cameras through pyrealsense2 (``depthfix[realsense]``).

One :class:`RealSenseSource` reads a librealsense *device*: the playback
device of a ``.bag`` / ``.db3`` file, or a live camera (:mod:`depthfix.sources.rslive`
finds and configures it). Both go through the same code: choose the depth
and colour stream profiles (the device's info, options, filters and profiles
are read by :mod:`depthfix.sources.rsdevice`), open the two sensors into one callback, pair
the frames (:mod:`~depthfix.sources.pairing`), align depth to colour with
``rs.align`` and convert its depth-camera z to colour-camera z
(:meth:`~depthfix.sources.align.reproject.DepthReprojector.target_z`). Where ``rs.align``
would ignore a stream's lens model (:func:`~depthfix.sources.align.rsalign.librealsense_aligns`),
and on request (``alignment``), depth is aligned by :mod:`depthfix.sources.align.reproject`
instead.

Measured with pyrealsense2 2.59.1 (``.db3``) and 2.57.7-written ``.bag``
files, and handled here:

- ``rs.pipeline`` playback loses frames: in real time most of a short file;
  in non-real-time, the first frame unless playback is paused, set to
  non-real-time and seeked to 0 before reading, and a slow reader still
  lost the first 68 of 300 frames in one run of five. The sensors are
  therefore opened directly, playback paused, non-real-time, all sensors
  started, then seeked to 0 and resumed: every frame arrives, in file order.
- A ``frame_queue`` fed non-real-time (blocking) frames deadlocks Python;
  a Python callback with a bounded queue gives back-pressure instead.
- A playback status callback stalls ``resume()`` for 10 s (the player's
  thread waits for the GIL the caller holds); the status is polled instead.
- The pipeline's syncer pairs depth ``k + 1`` with colour ``k`` every other
  set; frames are paired here by frame number and timestamp.
- A frame with timestamp 0 is dropped, with that reason.
- Stopping playback mid-file aborted the process ("FATAL: exception not
  rethrown") in 3 of 15 runs unless playback is paused and the queue
  drained first, as :meth:`RealSenseSource.close` does.
- ``rs.align`` writes depth-camera z and fattens edges (each depth pixel's
  footprint is filled, nearest wins) even with an identity extrinsic; where
  depth and colour are one camera (same intrinsics, identity extrinsic) the
  depth is passed through unchanged instead.

>>> sniff(Path("no/such.bag"))
False
"""

from __future__ import annotations

import datetime
import gc
import queue
import threading
from collections.abc import Iterator, Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from depthfix.errors import DepthfixError
from depthfix.limits import DEFAULT_LIMITS, Limits
from depthfix.sequence import CaptureInfo, Frame
from depthfix.sources import rsfile
from depthfix.sources.align.rsalign import (
    alignment_record,
    check_alignment,
    check_extrinsic,
    librealsense_aligns,
    realsense_reprojector,
)
from depthfix.sources.base import Listing, Source
from depthfix.sources.pairing import Arrival, Pairer, WarmUp
from depthfix.sources.pathlinks import openable
from depthfix.sources.rsbag import list_recording as _list_with_rosbags
from depthfix.sources.rsdevice import (
    camera_info,
    db3_depth_units_text,
    profile_intrinsics,
    profile_record,
    recorded_profiles,
    sensor_filters,
    sensor_of,
    sensor_options,
    stream_name,
)

__all__ = ["RealSenseSource", "list_recording", "open_recording", "sdk_version", "sniff"]

_QUEUE = 8
_POLL_S = 0.05
_CAMERA_TIMEOUT_S = 5.0


def _rs() -> Any:
    import pyrealsense2 as rs

    return rs


def sdk_version() -> str:
    """The pyrealsense2 (librealsense) version in use."""
    from importlib.metadata import version

    return version("pyrealsense2")


def sniff(path: Path) -> bool:
    """Whether ``path`` is a RealSense ``.bag`` or ``.db3`` (see :func:`depthfix.sources.rsfile.sniff`)."""
    return rsfile.sniff(path)


def _color_image(rs: Any, frame: Any) -> np.ndarray:
    a = np.asanyarray(frame.get_data())
    fmt = frame.profile.format()
    if fmt == rs.format.bgr8:
        a = a[..., ::-1]
    elif fmt == rs.format.rgba8:
        a = a[..., :3]
    elif fmt == rs.format.bgra8:
        a = a[..., 2::-1]
    return np.ascontiguousarray(a)


def _metadata(rs: Any, frame: Any) -> dict[str, int]:
    return {m.name: int(frame.get_frame_metadata(m)) for m in rs.frame_metadata_value.__members__.values()
            if frame.supports_frame_metadata(m)}


class _Aligner:
    """``rs.align`` on a (depth, colour) pair that need not have come in one frameset."""

    def __init__(self, rs: Any) -> None:
        self._pair: tuple[Any, Any] | None = None
        self._out: list[Any] = []
        self._block = rs.processing_block(self._compose)
        self._block.start(self._out.append)
        self._align = rs.align(rs.stream.color)

    def _compose(self, _frame: Any, source: Any) -> None:
        source.frame_ready(source.allocate_composite_frame(list(self._pair)))

    def __call__(self, depth: Any, color: Any) -> np.ndarray:
        self._pair = (depth, color)
        self._block.invoke(depth)
        frameset = self._out.pop().as_frameset()
        self._pair = None
        aligned = self._align.process(frameset).get_depth_frame()
        return np.asanyarray(aligned.get_data()).copy()


class RealSenseSource(Source):
    """Frames of a librealsense device: a recording's playback device or a live camera.

    Parameters
    ----------
    device : pyrealsense2.device
        A playback device (``context.load_device``), a camera, or a
        ``recorder`` wrapping one.
    kind : str
        ``realsense-bag``, ``realsense-db3`` or ``realsense-live``.
    source : dict
        What to record as ``capture.json`` ``source`` besides what is read here.
    profiles : (depth profile, colour profile), optional
        For a camera; a recording's own profiles are used otherwise.
    counts : dict, optional
        Frames per stream name, when known (a recording's).
    described : pyrealsense2.device, optional
        The device whose info and options are recorded, when ``device`` is a
        ``recorder`` wrapping it (a recorder's sensors list no options).
    warmup_s : float
        Skip the frames of the first ``warmup_s`` seconds (auto-exposure settling).
    limits : Limits
    alignment : str
        ``rs.align`` (the default: librealsense's own, where it applies both
        lens models, else depthfix's ``rs_align``, the same rule with the
        lenses), ``rs_align`` or ``nearest`` (:mod:`depthfix.sources.align.reproject`).

    Raises
    ------
    DepthfixError
        No depth or no colour stream (the streams that exist are listed),
        a colour format depthfix does not read, or an unknown alignment.
    """

    def __init__(self, device: Any, *, kind: str, source: Mapping[str, Any] | None = None,
                 profiles: tuple[Any, Any] | None = None, counts: Mapping[str, int] | None = None,
                 described: Any = None, warmup_s: float = 0.0,
                 limits: Limits = DEFAULT_LIMITS, alignment: str = "rs.align") -> None:
        check_alignment(alignment)
        rs = self._rs = _rs()
        self.kind = kind
        self._device = device
        self._playback = device.as_playback() if device.is_playback() else None
        self._sensors: list[Any] = []
        self._started = False
        self._closing = threading.Event()
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=_QUEUE)
        self._overflow: list[Any] = []
        self.warmup_s = float(warmup_s)
        name = str(source.get("file") if source else "") or "the camera"
        depth_p, color_p = profiles or recorded_profiles(rs, device, name)
        self._profiles = (depth_p, color_p)
        self._depth_sensor = sensor_of(device, depth_p)
        self._color_sensor = sensor_of(device, color_p)
        scale = rsfile.float32(self._depth_sensor.get_option(rs.option.depth_units))
        self._depth_k = profile_intrinsics(depth_p, scale)
        color_k = profile_intrinsics(color_p, scale)
        try:
            ext = depth_p.get_extrinsics_to(color_p)
        except RuntimeError:
            raise DepthfixError(f"{name}: no extrinsic between depth ({self._depth_k.width}x{self._depth_k.height}) "
                                f"and colour ({color_k.width}x{color_k.height}), so depth cannot be aligned to colour",
                                hint="record with the camera's calibration (the RealSense Viewer keeps it)") from None
        rotation = np.array(ext.rotation, dtype=float).reshape(3, 3).T
        translation = np.array(ext.translation, dtype=float)
        check_extrinsic(rotation, translation, name)
        extra: dict[str, Any] = {"library": f"pyrealsense2 {sdk_version()}"}
        if alignment == "rs.align" and not librealsense_aligns(self._depth_k, color_k):
            alignment = "rs_align"
            extra["note"] = (f"librealsense's rs.align does not apply the lens models of these streams (depth "
                             f"{self._depth_k.model}, colour {color_k.model}): depth aligned by "
                             f"depthfix.sources.align.reproject with the same rule, through the lenses")
        self._reprojector = realsense_reprojector(self._depth_k, color_k, rotation, translation,
                                                  "rs_align" if alignment == "rs.align" else alignment)
        self._librealsense = alignment == "rs.align" and not self._reprojector.is_identity
        options, meanings, applied, recommended = {}, {}, [], []
        described = described if described is not None else device
        for s in described.query_sensors():
            options[s.name], m = sensor_options(s)
            if m:
                meanings[s.name] = m
            a, r = sensor_filters(rs, s)
            applied += a
            recommended += r
        info = camera_info(rs, described)
        rec = dict(source or {})
        rec.setdefault("kind", kind)
        rec.update(reader=f"pyrealsense2 {sdk_version()}", streams={"depth": stream_name(depth_p),
                                                                    "color": stream_name(color_p)},
                   option_meanings=meanings, recommended_filters=recommended, warmup_s=self.warmup_s)
        if kind == "realsense-db3":
            rec["depth_units"] = rsfile.depth_units_record(scale, db3_depth_units_text(rec.get("file")))
        stereo = rsfile.stereo_fields(options, self._depth_k.fx)  # the baseline, for the DQT's subpixel RMS
        super().__init__(replace(color_k, depth_scale=self._reprojector.output_depth_scale, **stereo), CaptureInfo(
            source=rec,
            device={"name": info.get("name"), "serial": info.get("serial_number"),
                    "firmware": info.get("firmware_version"),
                    "sdk": sdk_version() if kind == "realsense-live" else None, "info": info},
            streams=(profile_record(depth_p, self._depth_k, self._depth_sensor.name, counts or {}),
                     profile_record(color_p, color_k, self._color_sensor.name, counts or {})),
            options=options, filters=tuple(applied),
            alignment=alignment_record(self._reprojector, alignment, **extra)))
        self.limits = limits

    # -- streaming --------------------------------------------------------------------------------
    def _on_frame(self, frame: Any) -> None:
        frame.keep()
        if self._playback is None:  # a camera: never block its thread
            try:
                self._queue.put_nowait(frame)
            except queue.Full:
                self.drop(int(frame.get_frame_number()), frame.get_timestamp() / 1000.0,
                          f"{frame.profile.stream_name()} frame discarded: depthfix could not keep up")
            return
        while not self._closing.is_set():
            try:
                self._queue.put(frame, timeout=_POLL_S)
                return
            except queue.Full:
                continue
        self._overflow.append(frame)

    def _start(self) -> None:
        depth_p, color_p = self._profiles
        self._depth_sensor.open(depth_p)
        self._sensors.append(self._depth_sensor)
        self._color_sensor.open(color_p)
        self._sensors.append(self._color_sensor)
        pb = self._playback
        if pb is not None:
            pb.set_real_time(False)
            pb.pause()
        for s in self._sensors:
            s.start(self._on_frame)
        self._started = True
        if pb is not None:
            pb.seek(datetime.timedelta(0))
            pb.resume()

    def _arrivals(self) -> Iterator[Any]:
        idle = 0.0
        while True:
            try:
                frame = self._queue.get(timeout=_POLL_S)
            except queue.Empty:
                frame = None
            if frame is not None:
                idle = 0.0
                yield frame
                continue
            idle += _POLL_S
            if self._playback is not None and self._playback.current_status() == self._rs.playback_status.stopped:
                # End of file: stop the sensors (their dispatchers flush into the overflow list), then drain.
                self._closing.set()
                self._stop_sensors()
                while not self._queue.empty():
                    yield self._queue.get_nowait()
                yield from self._overflow
                self._overflow = []
                return
            if self._playback is None and idle > _CAMERA_TIMEOUT_S:
                raise DepthfixError(f"the camera sent no frame for {_CAMERA_TIMEOUT_S:g} s",
                                    hint="check the USB 3 cable and port, then try again")

    def _frames(self) -> Iterator[Frame]:
        rs = self._rs
        if not self._started:
            self._start()
        depth_p, color_p = self._profiles
        pairer = Pairer(1000.0 / max(depth_p.fps(), color_p.fps()))
        aligner = _Aligner(rs) if self._librealsense else None
        warmup = WarmUp(self.warmup_s)
        self.info.source["warmup_frames_skipped"] = 0  # type: ignore[index]
        reported = 0
        for f in self._arrivals():
            kind = "depth" if f.profile.stream_type() == rs.stream.depth else "color"
            pairs = pairer.add(Arrival(kind, int(f.get_frame_number()), float(f.get_timestamp()), f,
                                       f.get_frame_timestamp_domain().name))
            reported = self._report(pairer, reported)
            for d, c in pairs:
                if warmup.skips(c.timestamp_ms):
                    self.info.source["warmup_frames_skipped"] = warmup.skipped  # type: ignore[index]
                    continue
                yield self._frame(aligner, d, c)
        pairer.finish()
        self._report(pairer, reported)

    def _report(self, pairer: Pairer, reported: int) -> int:
        for u in pairer.dropped[reported:]:
            self.drop(u.arrival.number, u.arrival.timestamp_ms / 1000.0, u.reason)
        return len(pairer.dropped)

    def _frame(self, aligner: _Aligner | None, d: Arrival, c: Arrival) -> Frame:
        rs = self._rs
        color = _color_image(rs, c.payload)
        if aligner is None:
            depth = self._reprojector(np.asanyarray(d.payload.get_data()))
        else:
            depth = self._reprojector.target_z(aligner(d.payload, c.payload))
        meta = {"color_frame_number": c.number, "depth_frame_number": d.number,
                "color_timestamp_s": c.timestamp_ms / 1000.0, "depth_timestamp_s": d.timestamp_ms / 1000.0,
                "timestamp_domain": c.domain, "color_metadata": _metadata(rs, c.payload),
                "depth_metadata": _metadata(rs, d.payload)}
        return Frame(color, depth, timestamp_s=c.timestamp_ms / 1000.0, index=c.number, metadata=meta)

    def _stop_sensors(self) -> None:
        for s in self._sensors:
            try:
                s.stop()
            except RuntimeError:
                pass
        for s in self._sensors:
            try:
                s.close()
            except RuntimeError:
                pass
        self._sensors = []

    def close(self) -> None:
        """Stop streaming and release the device (a recorder's file is finalised here)."""
        self._closing.set()
        if self._playback is not None and self._started:
            try:
                self._playback.pause()
            except RuntimeError:
                pass
        while not self._queue.empty():
            self._queue.get_nowait()
        self._stop_sensors()
        self._overflow = []
        self._queue = queue.Queue()
        self._profiles = (None, None)  # type: ignore[assignment]
        self._depth_sensor = self._color_sensor = self._device = self._playback = None
        gc.collect()


def open_recording(path: Path, *, topics: tuple[str, str] | None = None,
                   limits: Limits = DEFAULT_LIMITS, alignment: str = "rs.align") -> RealSenseSource:
    """Play a RealSense ``.bag`` or ``.db3`` through pyrealsense2.

    Raises
    ------
    DepthfixError
        ``topics`` given (a RealSense recording's streams are chosen by
        kind), a truncated or corrupt file, or missing streams.
    """
    path = Path(path)
    if topics is not None:
        raise DepthfixError("--topics applies to ROS bags from other drivers; a RealSense recording's depth and "
                            "colour streams are found by kind", hint="leave out --topics")
    header = rsfile.read_recording(path)  # refuses truncated or corrupt files with one clear message
    rs = _rs()
    try:
        device = rs.context().load_device(str(openable(path)))  # pyrealsense2 takes UTF-8 paths only
    except RuntimeError as exc:
        raise DepthfixError(f"pyrealsense2 cannot play {path}: {exc}",
                            hint="copy or record it again; a .bag is complete only once the recorder closed it") \
            from None
    return RealSenseSource(device, kind=header.kind, source={"file": str(path), "file_version": header.file_version},
                           counts={s.name: s.count for s in header.streams}, limits=limits, alignment=alignment)


def list_recording(path: Path) -> Listing:
    """The recording's streams and the two depthfix would read (read with rosbags; pyrealsense2 picks the same)."""
    listing = _list_with_rosbags(path)
    return Listing(listing.kind, listing.streams, listing.chosen,
                   (*listing.notes, f"read with pyrealsense2 {sdk_version()}: depth aligned with rs.align"))
