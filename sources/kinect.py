"""Azure Kinect recordings (``k4arecorder`` ``.mkv``), read through PyAV, depth aligned to colour.

A recording holds a ``COLOR`` track (MJPG, BGRA32, NV12 or YUY2 at the
``K4A_COLOR_MODE``), a ``DEPTH`` track (``b16g``: 16-bit big-endian
millimetres at the ``K4A_DEPTH_MODE``), an ``IR`` track and the device's
``calibration.json`` attachment. The calibration is the factory one, for the
full sensors and normalised (``cx cy fx fy k1..k6 codx cody p2 p1
metric_radius``, pixel corners at 0); the Azure Kinect SDK's mode-specific
rule (binning, crop, half-pixel shift; ``mode_specific_calibration.c``) turns
it into the intrinsics of the recorded modes, and the colour camera's ``Rt``
is the depth-to-colour transform (metres). Depth is aligned to colour with
:mod:`depthfix.sources.align.reproject` through the ``rational_polynomial`` lens model,
the Azure Kinect's Brown-Conrady model with six radial terms.

Exact alignment needs that model; a recording whose calibration uses another
(``Rational6KT`` with tangential terms, whose tangential formula differs,
``Theta``, ``Polynomial3K``) or a distortion centre off the principal point is
refused, as is one without ``calibration.json``.

>>> sniff(Path("no/such.mkv"))
False
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError
from depthfix.jsonio import loads_object
from depthfix.pose import Pose
from depthfix.sequence import CaptureInfo, Frame
from depthfix.sources.align.reproject import ALIGNED_DEPTH_SCALE, DepthReprojector
from depthfix.sources.base import Listing, Source, Stream

__all__ = ["DEPTH_MODES", "KinectSource", "kinect_calibration", "list_recording", "open_recording", "sniff"]


_EBML = b"\x1a\x45\xdf\xa3"
DEPTH_SCALE = 0.001
"""Metres per unit of Azure Kinect depth (millimetres)."""
DEPTH_MODES = {  # binned calibration resolution, crop offset, output size (mode_specific_calibration.c)
    "NFOV_2X2BINNED": ((512, 512), (96, 90), (320, 288)),
    "NFOV_UNBINNED": ((1024, 1024), (192, 180), (640, 576)),
    "WFOV_2X2BINNED": ((512, 512), (0, 0), (512, 512)),
    "WFOV_UNBINNED": ((1024, 1024), (0, 0), (1024, 1024)),
}
_COLOR_MODES = {
    "720P": ((1280, 960), (0, 120), (1280, 720)),
    "1080P": ((1920, 1440), (0, 180), (1920, 1080)),
    "1440P": ((2560, 1920), (0, 240), (2560, 1440)),
    "1536P": ((2048, 1536), (0, 0), (2048, 1536)),
    "2160P": ((3840, 2880), (0, 360), (3840, 2160)),
    "3072P": ((4096, 3072), (0, 0), (4096, 3072)),
}
_MODELS = ("CALIBRATION_LensDistortionModelBrownConrady", "CALIBRATION_LensDistortionModelRational6KT")


def sniff(path: Path) -> bool:
    """Whether ``path`` is a Matroska file named ``.mkv``."""
    if not (path.is_file() and path.suffix.lower() == ".mkv"):
        return False
    with path.open("rb") as f:
        return f.read(4) == _EBML


@dataclass(frozen=True)
class KinectCalibration:
    """The recorded modes' calibration.

    Attributes
    ----------
    depth, color : Intrinsics
        Mode-specific, OpenCV pixel-centre convention.
    color_from_depth : Pose
        ``p_color = R @ p_depth + t``, mm.
    depth_metric_radius : float
        Normalised radius beyond which the depth camera's calibration is not valid (0: none).
    record : dict
        What ``capture.json`` records of it.
    """

    depth: Intrinsics
    color: Intrinsics
    color_from_depth: Pose
    depth_metric_radius: float
    record: dict


def _camera(cams: list, location: str, what: str) -> dict:
    for c in cams:
        if isinstance(c, dict) and c.get("Location") == location:
            return c
    raise DepthfixError(f"{what}: calibration.json has no camera {location}",
                        hint="the calibration is not an Azure Kinect device calibration")


def _mode_intrinsics(cam: dict, mode: tuple, scale: float, what: str, color: bool) -> tuple[Intrinsics, float]:
    intr = cam.get("Intrinsics") or {}
    model = intr.get("ModelType")
    p = [float(x) for x in intr.get("ModelParameters") or []]
    if model not in _MODELS or len(p) < 15:
        raise DepthfixError(f"{what}: the calibration's lens model {model!r} is not one depthfix reproduces exactly",
                            hint="depthfix aligns Azure Kinect depth through the Brown-Conrady model only; export "
                                 "aligned frames with the Azure Kinect SDK instead")
    cx, cy, fx, fy, k1, k2, k3, k4, k5, k6, codx, cody, p2, p1, radius = p[:15]
    if codx or cody:
        raise DepthfixError(f"{what}: the calibration has a distortion centre off the principal point "
                            f"({codx}, {cody})", hint="depthfix cannot reproduce it; align with the Azure Kinect SDK")
    if model.endswith("Rational6KT") and (p1 or p2):
        raise DepthfixError(f"{what}: the calibration uses the Rational6KT model with tangential terms, which the "
                            "SDK evaluates with a tangential formula of its own",
                            hint="depthfix cannot align it exactly; align with the Azure Kinect SDK")
    w, h = int(cam.get("SensorWidth", 0)), int(cam.get("SensorHeight", 0))
    if color and w * 9 // 16 == h:  # a 16:9 calibration: brought to the 4:3 sensor first
        cx, cy, fx, fy = cx * 4096 / 4096, (cy * 2304 + 384) / 3072, fx, fy * 2304 / 3072
    elif color and w * 3 // 4 != h:
        raise DepthfixError(f"{what}: the colour calibration is for a {w}x{h} sensor", hint="expected 4:3 or 16:9")
    (bw, bh), (ox, oy), (ow, oh) = mode
    k = Intrinsics(ow, oh, fx * bw, fy * bh, cx * bw - ox - 0.5, cy * bh - oy - 0.5, depth_scale=scale,
                   model="rational_polynomial", coeffs=(k1, k2, p1, p2, k3, k4, k5, k6))
    return k, float(cam.get("MetricRadius", radius) or 0.0)


def kinect_calibration(raw: bytes, depth_mode: str, color_mode: str,
                       what: str = "calibration.json") -> KinectCalibration:
    """Parse ``calibration.json`` into the intrinsics of the recorded modes and the depth-to-colour transform.

    Parameters
    ----------
    raw : bytes
    depth_mode : str
        ``K4A_DEPTH_MODE`` (``NFOV_2X2BINNED``...).
    color_mode : str
        ``K4A_COLOR_MODE`` (``MJPG_720P``...); its resolution part is used.
    """
    try:
        data = loads_object(raw.rstrip(b"\x00"), what)
        cams = data["CalibrationInformation"]["Cameras"]
    except DepthfixError as exc:
        raise DepthfixError(f"{what} is not an Azure Kinect calibration: {exc.message}",
                            hint="the recording is corrupt, or was not written by k4arecorder") from None
    except (KeyError, TypeError) as exc:
        raise DepthfixError(f"{what} is not an Azure Kinect calibration: {exc}",
                            hint="the recording is corrupt, or was not written by k4arecorder") from None
    if depth_mode not in DEPTH_MODES:
        raise DepthfixError(f"depth mode {depth_mode!r} records no depth depthfix can align",
                            hint=f"record with one of {', '.join(DEPTH_MODES)}")
    res = color_mode.rsplit("_", 1)[-1]
    if res not in _COLOR_MODES:
        raise DepthfixError(f"colour mode {color_mode!r} is unknown", hint="record with a colour stream")
    d, c = _camera(cams, "CALIBRATION_CameraLocationD0", what), _camera(cams, "CALIBRATION_CameraLocationPV0", what)
    depth_k, radius = _mode_intrinsics(d, DEPTH_MODES[depth_mode], DEPTH_SCALE, what, color=False)
    color_k, _ = _mode_intrinsics(c, _COLOR_MODES[res], DEPTH_SCALE, what, color=True)

    def rt(cam: dict) -> Pose:
        r = cam.get("Rt") or {}
        return Pose(np.asarray(r.get("Rotation"), float).reshape(3, 3), np.asarray(r.get("Translation"), float) * 1e3)

    try:
        depth_pose, color_pose = rt(d), rt(c)
    except (TypeError, ValueError) as exc:
        raise DepthfixError(f"{what}: a camera's Rt is malformed: {exc}") from None
    # Each Rt maps the reference frame to the camera's: colour_from_depth = colour_from_ref @ ref_from_depth.
    inv = depth_pose.inverse()
    R = color_pose.R_camera_from_fixture @ inv.R_camera_from_fixture
    t = color_pose.R_camera_from_fixture @ inv.t_camera_from_fixture_mm + color_pose.t_camera_from_fixture_mm
    record = {"file": what, "depth_mode": depth_mode, "color_mode": color_mode,
              "depth_model": (d.get("Intrinsics") or {}).get("ModelType"), "depth_metric_radius": radius,
              "serial": ((data["CalibrationInformation"].get("Metadata") or {}).get("SerialId"))}
    return KinectCalibration(depth_k, color_k, Pose(R, t), radius, record)


def _open(path: Path) -> Any:
    try:
        import av
    except ImportError:  # pragma: no cover - the registry checks the extra first
        raise DepthfixError("reading Azure Kinect recordings needs the 'kinect' extra",
                            hint="pip install 'depthfix[kinect]'") from None
    try:
        return av.open(str(path))
    except (av.error.FFmpegError, OSError) as exc:
        raise DepthfixError(f"cannot read the Azure Kinect recording {path}: {exc}",
                            hint="the recording is truncated or corrupt") from None


def _tracks(container: Any) -> dict[str, Any]:
    return {str(s.metadata.get("title", "")).upper(): s for s in container.streams
            if s.type == "video" and s.metadata.get("title")}


def _attachment(container: Any, name: str) -> bytes | None:
    for s in container.streams:
        if s.type == "attachment" and (s.metadata.get("filename") == name or getattr(s, "name", None) == name):
            return bytes(s.data)
    return None


class KinectSource(Source):
    """The frames of an Azure Kinect ``.mkv``, depth aligned to colour.

    Parameters
    ----------
    path : Path
    alignment : str
        ``nearest`` (the default) or ``rs_align`` (:mod:`depthfix.sources.align.reproject`).
    """

    kind = "kinect-mkv"

    def __init__(self, path: Path, alignment: str = "nearest") -> None:
        from depthfix.sources.align.reproject import ReprojectParams

        self.path = path
        self._params = ReprojectParams(alignment)
        self._container = _open(path)
        try:
            self._setup()
        except BaseException:
            self._container.close()
            raise

    def _setup(self) -> None:
        c = self._container
        tags = {str(k): str(v) for k, v in c.metadata.items()}
        tracks = _tracks(c)
        if "COLOR" not in tracks or "DEPTH" not in tracks:
            missing = "colour" if "COLOR" not in tracks else "depth"
            raise DepthfixError(f"{self.path} has no {missing} track (tracks: {', '.join(tracks) or 'none'})",
                                hint="record with both the colour and the depth camera on (k4arecorder -c 720p -d "
                                     "NFOV_2X2BINNED)")
        self._color, self._depth = tracks["COLOR"], tracks["DEPTH"]
        self.color_mode = str(self._color.metadata.get("K4A_COLOR_MODE", ""))
        self.depth_mode = str(self._depth.metadata.get("K4A_DEPTH_MODE", ""))
        name = tags.get("K4A_CALIBRATION_FILE", "calibration.json")
        raw = _attachment(c, name)
        if raw is None:
            raise DepthfixError(f"{self.path} has no {name} attachment, so depth cannot be aligned to colour",
                                hint="record with k4arecorder, which stores the device calibration")
        cal = kinect_calibration(raw, self.depth_mode, self.color_mode, f"{self.path.name}: {name}")
        self.calibration = cal
        self._reprojector = DepthReprojector(cal.depth, cal.color, cal.color_from_depth, self._params,
                                             output_depth_scale=min(ALIGNED_DEPTH_SCALE, cal.depth.depth_scale))
        self._outside = None
        if cal.depth_metric_radius > 0:
            k = cal.depth
            u, v = np.meshgrid(np.arange(k.width, dtype=float), np.arange(k.height, dtype=float))
            xy = k.normalized(np.column_stack((u.ravel(), v.ravel())))
            self._outside = (np.hypot(xy[:, 0], xy[:, 1]) > cal.depth_metric_radius).reshape(k.height, k.width)
        self._delay_ns = int(tags.get("K4A_DEPTH_DELAY_NS", "0") or 0)
        # Matroska timestamps start at the first capture; the device clock is them plus this offset.
        self._start_ns = int(tags.get("K4A_START_OFFSET_NS", "0") or 0)
        rate = self._color.average_rate
        self._fps = float(rate) if rate else None
        streams = tuple({"name": t.metadata.get("title"), "kind": kind, "width": t.codec_context.width,
                         "height": t.codec_context.height, "fps": self._fps,
                         "format": t.metadata.get(f"K4A_{t.metadata.get('title')}_MODE")}
                        for t, kind in ((self._color, "color"), (self._depth, "depth")))
        device = {"name": "Azure Kinect", "serial": tags.get("K4A_DEVICE_SERIAL_NUMBER") or cal.record.get("serial"),
                  "firmware": {"color": tags.get("K4A_COLOR_FIRMWARE_VERSION"),
                               "depth": tags.get("K4A_DEPTH_FIRMWARE_VERSION")}, "sdk": tags.get("encoder")}
        info = CaptureInfo(source={"kind": self.kind, "file": str(self.path), "reader": "PyAV",
                                   "calibration": cal.record},
                           device=device, streams=streams,
                           options={"recording": {k: v for k, v in tags.items() if k.startswith("K4A_")},
                                    "color": dict(self._color.metadata), "depth": dict(self._depth.metadata)},
                           alignment={**self._reprojector.to_json(), "note": "depth aligned to colour by depthfix "
                                      "(z-buffered reprojection) from calibration.json"})
        super().__init__(dataclasses.replace(cal.color, depth_scale=self._reprojector.output_depth_scale), info)

    @property
    def fps(self) -> float | None:
        """The colour track's nominal rate."""
        return self._fps

    def _packets(self) -> Iterator[tuple[str, int, bytes]]:
        tb = {self._color.index: self._color.time_base, self._depth.index: self._depth.time_base}
        container = _open(self.path)  # each pass reads the file from its start
        try:
            streams = [container.streams[self._color.index], container.streams[self._depth.index]]
            for pkt in container.demux(*streams):
                if pkt.size == 0 or pkt.pts is None:
                    continue
                role = "color" if pkt.stream.index == self._color.index else "depth"
                ts = round(pkt.pts * tb[pkt.stream.index] * 1_000_000_000) + self._start_ns
                yield role, ts, bytes(pkt)
        except Exception as exc:  # PyAV raises its own errors for a damaged file
            raise DepthfixError(f"cannot read the Azure Kinect recording {self.path}: {exc}",
                                hint="the recording is truncated or corrupt") from None
        finally:
            container.close()

    def depth_images(self) -> Iterator[tuple[int, np.ndarray]]:
        """The depth track as recorded: ``(timestamp_ns, (h, w) uint16 mm)`` in the depth camera's frame."""
        kd = self.calibration.depth
        for role, ts, data in self._packets():
            if role == "depth" and len(data) == kd.width * kd.height * 2:
                yield ts, np.frombuffer(data, ">u2").reshape(kd.height, kd.width).astype(np.uint16)

    def _frames(self) -> Iterator[Frame]:
        period_ns = 1e9 / self._fps if self._fps else 33_333_333
        pending_color: list[tuple[int, int, bytes]] = []
        pending_depth: list[tuple[int, int, bytes]] = []
        counts = {"color": 0, "depth": 0}
        for role, ts, data in self._packets():
            i = counts[role]
            counts[role] += 1
            (pending_color if role == "color" else pending_depth).append((i, ts, data))
            while pending_color and pending_depth:
                ci, cts, cdata = pending_color[0]
                di, dts, ddata = pending_depth[0]
                dt = (dts - self._delay_ns) - cts
                if abs(dt) <= period_ns / 2:
                    pending_color.pop(0)
                    pending_depth.pop(0)
                    frame = self._frame(ci, cts, cdata, di, dts, ddata)
                    if frame is not None:
                        yield frame
                elif dt > 0:
                    pending_color.pop(0)
                    self.drop(ci, cts / 1e9, "no depth image within half a frame period")
                else:
                    pending_depth.pop(0)
                    self.drop(None, dts / 1e9, f"depth image {di} has no colour image within half a frame period")
        for ci, cts, _ in pending_color:
            self.drop(ci, cts / 1e9, "no depth image within half a frame period")

    def _frame(self, ci: int, cts: int, cdata: bytes, di: int, dts: int, ddata: bytes) -> Frame | None:
        kc, kd = self.calibration.color, self.calibration.depth
        if len(ddata) != kd.width * kd.height * 2:
            self.drop(ci, cts / 1e9, f"depth image {di} holds {len(ddata)} bytes, not {kd.width}x{kd.height}x2")
            return None
        depth = np.frombuffer(ddata, ">u2").reshape(kd.height, kd.width).astype(np.uint16)
        if self._outside is not None:
            depth = np.where(self._outside, 0, depth).astype(np.uint16)
        color = self._decode_color(cdata, ci)
        if color.shape[:2] != (kc.height, kc.width):
            self.drop(ci, cts / 1e9, f"colour image is {color.shape[1]}x{color.shape[0]}, the mode says "
                                     f"{kc.width}x{kc.height}")
            return None
        return Frame(color, self._reprojector(depth), timestamp_s=cts / 1e9, index=ci,
                     metadata={"color_timestamp_ns": cts, "depth_timestamp_ns": dts, "depth_index": di})

    def _decode_color(self, data: bytes, i: int) -> np.ndarray:
        import cv2

        from depthfix.images import decode_image

        fmt = self.color_mode.split("_", 1)[0]
        kc = self.calibration.color
        w, h = kc.width, kc.height
        if fmt == "MJPG":
            return decode_image(data, f"{self.path.name} colour image {i}", depth=8)
        sizes = {"BGRA": w * h * 4, "NV12": w * h * 3 // 2, "YUY2": w * h * 2}
        if fmt not in sizes:
            raise DepthfixError(f"colour format {fmt!r} of {self.path} is unknown", hint="record MJPG or BGRA32")
        if len(data) != sizes[fmt]:
            raise DepthfixError(f"{self.path.name} colour image {i} holds {len(data)} bytes, not {sizes[fmt]}",
                                hint="the recording is truncated or corrupt")
        buf = np.frombuffer(data, np.uint8)
        if fmt == "BGRA":
            return np.ascontiguousarray(buf.reshape(h, w, 4)[..., 2::-1])
        if fmt == "NV12":
            return cv2.cvtColor(buf.reshape(h * 3 // 2, w), cv2.COLOR_YUV2RGB_NV12)
        return cv2.cvtColor(buf.reshape(h, w, 2), cv2.COLOR_YUV2RGB_YUY2)

    def close(self) -> None:
        """Close the file."""
        self._container.close()


def open_recording(path: Path, *, topics: tuple[str, str] | None = None, alignment: str = "nearest") -> KinectSource:
    """Open an Azure Kinect recording (``topics`` does not apply and is refused; ``alignment``: see KinectSource)."""
    if topics is not None:
        raise DepthfixError("--topics applies to ROS bags, not to an Azure Kinect recording")
    return KinectSource(path, alignment)


def list_recording(path: Path) -> Listing:
    """The recording's tracks and attachments, and the two that would be read."""
    c = _open(path)
    try:
        streams = []
        for s in c.streams:
            title = str(s.metadata.get("title") or s.metadata.get("filename") or s.index)
            if s.type == "video":
                kind = {"COLOR": "color", "DEPTH": "depth", "IR": "infrared"}.get(title.upper(), "other")
                mode = s.metadata.get(f"K4A_{title.upper()}_MODE", s.codec_context.name)
                streams.append(Stream(title, kind, str(mode), s.codec_context.width, s.codec_context.height,
                                      float(s.average_rate) if s.average_rate else None, s.frames or None))
            else:
                streams.append(Stream(title, "other", str(s.type)))
        tracks = _tracks(c)
        chosen = {"color": "COLOR" if "COLOR" in tracks else None, "depth": "DEPTH" if "DEPTH" in tracks else None}
        has_cal = _attachment(c, c.metadata.get("K4A_CALIBRATION_FILE", "calibration.json")) is not None
        notes = ("depth is aligned to colour with calibration.json" if has_cal
                 else "no calibration.json: depth cannot be aligned",)
        return Listing("kinect-mkv", tuple(streams), chosen, notes)
    finally:
        c.close()
