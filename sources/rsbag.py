"""RealSense ``.bag`` and ``.db3`` recordings without pyrealsense2 (rosbags only; macOS has no pyrealsense2 wheel).

It reads the same files as :mod:`depthfix.sources.realsense` and gives the
same frames: the raw depth and colour bit for bit, the same intrinsics,
depth scale, options and device record, and frames paired the same way
(:mod:`~depthfix.sources.pairing`). Where depth and colour are one camera
(identity extrinsic, equal intrinsics) depth passes through unchanged, as
there; otherwise it is aligned by :mod:`depthfix.sources.align.reproject`'s ``rs_align``
rule (``rs.align``'s, bit for bit on undistorted streams, with the lens
models applied where librealsense ignores them; see
:mod:`~depthfix.sources.align.rsalign`) and converted to colour-camera z, or by
its ``nearest`` rule (``alignment="nearest"``).

>>> sniff(Path("no/such.db3"))
False
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import replace
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np

from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError
from depthfix.limits import DEFAULT_LIMITS, Limits
from depthfix.sequence import CaptureInfo, Frame
from depthfix.sources import rsfile, rsframes
from depthfix.sources.align.rsalign import alignment_record, check_alignment, check_extrinsic, realsense_reprojector
from depthfix.sources.base import Listing, Source, Stream
from depthfix.sources.pairing import Arrival, Pairer

__all__ = [
    "COLOR_FORMATS",
    "RosbagRealSenseSource",
    "choose_streams",
    "list_recording",
    "missing_stream",
    "open_recording",
    "sniff",
    "stream_intrinsics",
]

COLOR_FORMATS = ("rgb8", "bgr8", "rgba8", "bgra8", "y8")
"""Colour formats both RealSense readers read (``y8``: a grayscale image, which markers are detected on too)."""


def sniff(path: Path) -> bool:
    """Whether ``path`` is a RealSense-written ``.bag`` or ``.db3``."""
    return rsfile.sniff(path)


def missing_stream(name: str, kind: str, streams: Sequence[str]) -> DepthfixError:
    """The refusal of a recording without a depth or colour stream, listing the streams it has."""
    have = ", ".join(streams) if streams else "no video stream at all"
    what = "RGB Camera" if kind == "colour" else "Stereo Module (depth)"
    return DepthfixError(f"{name} has no {kind} stream; it holds {have}",
                         hint=f"record again with the {what} stream turned on")


def _describe(st: rsfile.RsStream) -> str:
    return f"{st.name} ({st.encoding} {st.width}x{st.height} {st.fps:g} fps)" if st.fps else st.name


def choose_streams(rec: rsfile.RsRecording) -> tuple[rsfile.RsStream, rsfile.RsStream]:
    """The depth and colour streams depthfix reads: the first of each kind.

    Raises
    ------
    DepthfixError
        A missing stream (listing those that exist) or a format depthfix does not read.
    """
    depth, color = rec.stream("depth"), rec.stream("color")
    for kind, st in (("depth", depth), ("colour", color)):
        if st is None:
            raise missing_stream(str(rec.path), kind, [_describe(s) for s in rec.streams])
    if depth.encoding != "z16":
        raise DepthfixError(f"{rec.path}: depth in format {depth.encoding}, which depthfix does not read",
                            hint="record depth as z16")
    if color.encoding not in COLOR_FORMATS:
        raise DepthfixError(f"{rec.path}: colour in format {color.encoding}, which depthfix does not read",
                            hint="record colour as " + ", ".join(COLOR_FORMATS))
    return depth, color


def stream_intrinsics(stream: str, **fields: Any) -> Intrinsics:
    """``Intrinsics(**fields)`` of a RealSense stream; invalid ones are the camera's calibration, not a file's."""
    try:
        return Intrinsics(**fields)
    except DepthfixError as exc:
        raise DepthfixError(f"the {stream} stream's recorded calibration is invalid", problems=exc.problems,
                            hint="the camera holds a bad calibration; recalibrate it (the Dynamic Calibrator) "
                                 "and record again") from None


def _intrinsics(st: rsfile.RsStream, scale: float) -> Intrinsics:
    k = st.intrinsics
    return stream_intrinsics(st.name, width=int(st.width), height=int(st.height), fx=k["fx"], fy=k["fy"],
                             ppx=k["ppx"], ppy=k["ppy"], depth_scale=scale, model=k.get("model", "none"),
                             coeffs=tuple(k.get("coeffs", (0.0,) * 5)))


def stream_record(st: rsfile.RsStream, sensor: str) -> dict[str, Any]:
    """The ``capture.json`` ``streams`` entry both readers write."""
    return {"name": st.name, "kind": st.kind, "format": st.encoding, "width": st.width, "height": st.height,
            "fps": st.fps, "sensor": sensor, "count": st.count, "intrinsics": dict(st.intrinsics)}


class RosbagRealSenseSource(Source):
    """A RealSense recording read with rosbags (see the module docstring).

    Parameters
    ----------
    path : path
    limits : Limits
    alignment : str
        ``rs_align`` (the default: librealsense's rule, as the pyrealsense2
        reader aligns) or ``nearest`` (:mod:`depthfix.sources.align.reproject`).

    Raises
    ------
    DepthfixError
        A truncated or corrupt file; no depth or colour stream; an unknown
        encoding; no depth units; depth and colour that cannot be aligned
        (no extrinsic); an unknown alignment.
    """

    def __init__(self, path: str | Path, limits: Limits = DEFAULT_LIMITS, alignment: str = "rs_align") -> None:
        if check_alignment(alignment) == "rs.align":
            raise DepthfixError("rs.align is librealsense's, which needs pyrealsense2",
                                hint="install depthfix[realsense], or use alignment rs_align (the same rule)")
        self.rec = rec = rsfile.read_recording(path)
        self.kind = rec.kind
        self.limits = limits
        self._depth, self._color = choose_streams(rec)
        scale, text = rec.depth_units()
        if not isinstance(scale, float) or not 0 < scale < 1:
            raise DepthfixError(f"{rec.path} does not say its depth units (got {scale!r})",
                                hint="the depth sensor's depth_units option is missing; record again")
        self._depth_k = _intrinsics(self._depth, scale)
        color_k = _intrinsics(self._color, scale)
        ext = rec.depth_to(self._depth, self._color)
        if ext is None:
            if self._depth_k != color_k:
                raise DepthfixError(f"{rec.path}: depth ({self._depth_k.width}x{self._depth_k.height}) and colour "
                                    f"({color_k.width}x{color_k.height}) are different cameras and the recording "
                                    f"holds no extrinsic between them, so depth cannot be aligned to colour",
                                    hint="record with the camera's calibration (the RealSense Viewer keeps it)")
            ext = (np.eye(3), np.zeros(3))
        rotation, translation = ext
        check_extrinsic(rotation, translation, str(rec.path))
        self._reprojector = realsense_reprojector(self._depth_k, color_k, rotation, translation, alignment)
        source: dict[str, Any] = {"kind": rec.kind, "file": str(rec.path), "file_version": rec.file_version,
                                  "reader": f"rosbags {version('rosbags')}",
                                  "streams": {"depth": self._depth.name, "color": self._color.name},
                                  "extrinsics_from": rec.extrinsics_source}
        if rec.container == "db3":
            source["depth_units"] = rsfile.depth_units_record(scale, text)
        stereo = rsfile.stereo_fields(rec.options, self._depth_k.fx)
        super().__init__(replace(color_k, depth_scale=self._reprojector.output_depth_scale, **stereo), CaptureInfo(
            source=source, device=rec.device_record(),
            streams=(stream_record(self._depth, rec.sensors.get(self._depth.sensor, "")),
                     stream_record(self._color, rec.sensors.get(self._color.sensor, ""))),
            options=rec.options, filters=(),
            alignment=alignment_record(self._reprojector, alignment)))

    def _frames(self) -> Iterator[Frame]:
        pairer = Pairer(1000.0 / max(self._depth.fps or 30.0, self._color.fps or 30.0))
        reported = 0
        for raw in rsframes.iter_frames(self.rec, (self._depth, self._color), self.limits):
            kind = "depth" if raw.stream is self._depth else "color"
            pairs = pairer.add(Arrival(kind, raw.number, raw.timestamp_ms, raw, raw.domain))
            for u in pairer.dropped[reported:]:
                self.drop(u.arrival.number, u.arrival.timestamp_ms / 1000.0, u.reason)
            reported = len(pairer.dropped)
            for d, c in pairs:
                yield self._frame(d.payload, c.payload)
        pairer.finish()
        for u in pairer.dropped[reported:]:
            self.drop(u.arrival.number, u.arrival.timestamp_ms / 1000.0, u.reason)

    def _frame(self, d: rsframes.RawFrame, c: rsframes.RawFrame) -> Frame:
        k = self.intrinsics
        for f, kk in ((d, self._depth_k), (c, k)):
            if f.image.shape[:2] != (kk.height, kk.width):
                raise DepthfixError(f"{f.stream.topic} frame {f.number} is {f.image.shape[1]}x{f.image.shape[0]}, "
                                    f"not the {kk.width}x{kk.height} its stream profile says",
                                    hint="the recording is corrupt")
        depth = self._reprojector(d.image)
        meta = {"color_frame_number": c.number, "depth_frame_number": d.number,
                "color_timestamp_s": c.timestamp_ms / 1000.0, "depth_timestamp_s": d.timestamp_ms / 1000.0,
                "timestamp_domain": c.domain, "color_metadata": dict(c.metadata),
                "depth_metadata": dict(d.metadata)}
        return Frame(c.image, depth, timestamp_s=c.timestamp_ms / 1000.0, index=c.number, metadata=meta)


def open_recording(path: Path, *, topics: tuple[str, str] | None = None,
                   alignment: str = "rs_align") -> RosbagRealSenseSource:
    """Read a RealSense recording with rosbags (``topics`` does not apply and is refused)."""
    if topics is not None:
        raise DepthfixError("--topics applies to ROS bags from other drivers; a RealSense recording's depth and "
                            "colour streams are found by kind", hint="leave out --topics")
    return RosbagRealSenseSource(path, alignment=alignment)


def list_recording(path: Path) -> Listing:
    """Every recorded stream, and the depth and colour streams depthfix would read."""
    rec = rsfile.read_recording(path)
    streams = tuple(Stream(f"{s.name} ({rec.sensors.get(s.sensor, s.sensor)})", s.kind, s.encoding, s.width,
                           s.height, s.fps, s.count) for s in rec.streams)
    notes = [f"device: {rec.device.get('name', '?')}, serial {rec.device.get('serial_number', '?')}, firmware "
             f"{rec.device.get('firmware_version', '?')}; {rec.container} file version {rec.file_version}"]
    chosen: dict[str, str | None] = {"color": None, "depth": None}
    try:
        depth, color = choose_streams(rec)
        label = {s.name: st.name for s, st in zip(rec.streams, streams, strict=True)}
        chosen = {"color": label[color.name], "depth": label[depth.name]}
    except DepthfixError as exc:
        notes.append(f"cannot import: {exc.message}")
    scale, text = rec.depth_units()
    if scale is not None:
        note = f"depth units {scale:g} m"
        if text is not None:
            note += f" (recorded as text {text!r}: {rsfile.depth_units_record(scale, text)['note']})"
        notes.append(note)
    return Listing(rec.kind, streams, chosen, tuple(notes))
