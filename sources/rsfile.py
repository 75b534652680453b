"""RealSense recordings read with rosbags alone: what a ``.bag`` or ``.db3`` holds.

librealsense records to ROS files: ROS 1 ``.bag`` up to SDK 2.57, a bare ROS 2
sqlite3 ``.db3`` from 2.58. Both use the same topic tree
(``/device_0/sensor_N/<Stream>_<index>/...``) with different message types.
This module reads the tree: the device, each sensor's options, the stream
profiles with their intrinsics and the extrinsics; :mod:`depthfix.sources.rsframes`
decodes the frames. Neither imports pyrealsense2, so they work where
pyrealsense2 has no wheel (macOS).

Measured quirks it handles (pyrealsense2 2.57.7 and 2.59.1 writing,
rosbags 0.11.9 reading):

- a ``.bag`` ``sensor_msgs/Image`` has 4 bytes more than the message holds,
  which a strict reader refuses; they are cut;
- ``.db3`` depth is a ``CompressedImage`` ``16UC1; compressedDepth png``: a
  12-byte compressedDepth header, then a 16-bit PNG;
- ``.db3`` colour recorded as ``rgb8`` is labelled ``rgb8; png compressed
  bgr8`` but the PNG holds RGB (a PNG reader's RGB is the frame's RGB);
- ``.db3`` text messages keep 6 decimals: depth units 0.00012345 read
  0.000123 (:func:`depth_units_record` says so in the capture record);
- the ``.db3`` extrinsic is also in ``/tf_static`` (full precision, as the
  stream-to-reference transform), which is preferred to the 6-decimal text.

>>> sniff(Path("no/such.db3"))
False
>>> rs_name("Frame Laser Power"), rs_name("Hardware Clock")
('frame_laser_power', 'hardware_clock')
"""

from __future__ import annotations

import math
import sqlite3
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from depthfix.errors import DepthfixError
from depthfix.sources.pathlinks import openable

__all__ = ["ENCODINGS", "RsRecording", "RsStream", "corrupt", "depth_units_record", "float32", "kv_text",
           "open_reader", "read_recording", "rs_name", "sniff", "stereo_fields", "text_number"]

BAG_MAGIC = b"#ROSBAG V2.0\n"
SQLITE_MAGIC = b"SQLite format 3\x00"
_SNIFF_BYTES = 1 << 20
ENCODINGS = {"mono16": "z16", "16uc1": "z16", "z16": "z16", "rgb8": "rgb8", "bgr8": "bgr8", "rgba8": "rgba8",
              "bgra8": "bgra8", "mono8": "y8", "8uc1": "y8", "y8": "y8", "y16": "y16", "yuyv": "yuyv",
              "yuv422": "yuyv", "uyvy": "uyvy", "raw16": "raw16", "raw10": "raw10", "raw8": "raw8"}
"""ROS image encodings and librealsense's text names (lower case) -> rs.format names."""


def rs_name(text: str) -> str:
    """The Python enum name (``laser_power``) of a librealsense display name (``Laser Power``, ``Laser_Power``)."""
    return "_".join(text.replace("_", " ").lower().split())


def float32(value: float) -> float:
    """The shortest decimal that reads back as the same float32 (``0.001`` for float32(0.001)).

    librealsense stores options, intrinsics and depth units as float32; this
    gives both readers one Python float for each.
    """
    return float(str(np.float32(value)))


@dataclass(frozen=True)
class RsStream:
    """One recorded stream.

    Attributes
    ----------
    sensor : int
        The sensor's index (``sensor_N``).
    name : str
        ``Depth_0``, ``Color_0``, ``Infrared_1``...
    kind : str
        ``depth``, ``color``, ``infrared``, ``accel``...
    encoding : str
        rs.format name (``z16``, ``rgb8``...), or the recorded text when unknown.
    fps : float or None
    width, height : int or None
    intrinsics : dict
        ``{fx, fy, ppx, ppy, model, coeffs}``, pixels (float32 values).
    topic : str
        The frames' topic.
    count : int
        Frames recorded.
    """

    sensor: int
    name: str
    kind: str
    encoding: str
    fps: float | None
    width: int | None
    height: int | None
    intrinsics: Mapping[str, Any]
    topic: str
    count: int

    def to_json(self) -> dict[str, Any]:
        """The ``capture.json`` ``streams`` entry."""
        return {"name": self.name, "kind": self.kind, "format": self.encoding, "width": self.width,
                "height": self.height, "fps": self.fps, "count": self.count, "sensor": self.sensor,
                "intrinsics": dict(self.intrinsics)}


@dataclass(frozen=True)
class RsRecording:
    """Everything a RealSense recording says besides its frames.

    Attributes
    ----------
    path : Path
    container : str
        ``bag`` or ``db3``.
    file_version : int or None
    device : dict
        ``{camera info name: value}`` (``name``, ``serial_number``, ``firmware_version``...).
    sensors : dict
        ``{index: name}``.
    options : dict
        ``{sensor name: {option: value}}``.
    option_text : dict
        ``{sensor name: {option: the recorded text}}`` (``.db3`` only).
    streams : tuple of RsStream
    extrinsics : dict
        ``{stream name: (R (3, 3), t (3,) m)}`` from the reference stream to the stream:
        ``p_stream = R @ p_reference + t``.
    extrinsics_source : str
    other_topics : tuple of str
    """

    path: Path
    container: str
    file_version: int | None
    device: Mapping[str, str]
    sensors: Mapping[int, str]
    options: Mapping[str, Mapping[str, float]]
    option_text: Mapping[str, Mapping[str, str]]
    streams: tuple[RsStream, ...]
    extrinsics: Mapping[str, tuple[np.ndarray, np.ndarray]] = field(repr=False)
    extrinsics_source: str = ""
    other_topics: tuple[str, ...] = ()

    @property
    def kind(self) -> str:
        """``realsense-bag`` or ``realsense-db3``."""
        return f"realsense-{self.container}"

    def stream(self, kind: str) -> RsStream | None:
        """The first stream of ``kind`` (``depth``, ``color``), or None."""
        return next((s for s in self.streams if s.kind == kind), None)

    def depth_to(self, depth: RsStream, other: RsStream) -> tuple[np.ndarray, np.ndarray] | None:
        """The extrinsic from ``depth`` to ``other``: ``p_other = R @ p_depth + t`` (t in m), or None."""
        a, b = self.extrinsics.get(depth.name), self.extrinsics.get(other.name)
        if a is None or b is None:
            return None
        (ra, ta), (rb, tb) = a, b
        r = rb @ ra.T
        return r, tb - r @ ta

    def depth_units(self) -> tuple[float | None, str | None]:
        """The depth sensor's depth units, metres, and the recorded text (``.db3``)."""
        for name, opts in self.options.items():
            if "depth_units" in opts:
                return opts["depth_units"], self.option_text.get(name, {}).get("depth_units")
        return None, None

    def device_record(self) -> dict[str, Any]:
        """The ``capture.json`` ``device`` record."""
        return {"name": self.device.get("name"), "serial": self.device.get("serial_number"),
                "firmware": self.device.get("firmware_version"), "sdk": None, "info": dict(self.device)}


def depth_units_record(value: float, text: str | None) -> dict[str, Any]:
    """How exactly the depth scale is known, for the capture record.

    A ``.db3`` writes depth units as text with 6 decimals, so 0.00012345 m
    reads 0.000123 m. The recorded value is kept as it is (it cannot be
    recovered): RealSense cameras set depth units in steps of 1 µm, which 6
    decimals hold exactly, so only a value that is not a whole number of µm
    (a software device's) is rounded; the record gives the bound.

    >>> depth_units_record(0.000123, "0.000123")["max_error_fraction"]
    0.004065
    """
    if text is None:
        return {"value": value, "stored_as": "float32"}
    decimals = len(text.split(".")[1]) if "." in text else 0
    half = 0.5 * 10.0 ** -decimals
    return {"value": value, "stored_as": f"text with {decimals} decimals: {text!r}",
            "max_error_m": half, "max_error_fraction": round(half / value, 6) if value else None,
            "note": f"a .db3 keeps depth units to {decimals} decimals; exact for a camera whose depth units "
                    f"are whole micrometres (every RealSense model), rounded otherwise"}


def sniff(path: Path) -> bool:
    """Whether ``path`` is a RealSense-written ``.bag`` or ``.db3`` (by its header and topic names)."""
    try:
        if not path.is_file():
            return False
        with path.open("rb") as fh:
            head = fh.read(_SNIFF_BYTES)
    except OSError:
        return False
    if head.startswith(BAG_MAGIC):
        return b"/device_0/" in head or b"/file_version" in head
    if head.startswith(SQLITE_MAGIC):
        try:
            with sqlite3.connect(f"file:{openable(path)}?immutable=1", uri=True) as con:
                names = [r[0] for r in con.execute("SELECT name FROM topics")]
            return "/file_version" in names and any(n.startswith("/device_0/") for n in names)
        except sqlite3.Error:
            return b"/device_0/" in head
    return False


def corrupt(path: Path, exc: BaseException) -> DepthfixError:
    """The refusal of a recording that rosbags cannot read (``exc``: what rosbags raised)."""
    return DepthfixError(f"recording {path} is truncated or corrupt ({type(exc).__name__}: {exc})",
                         hint="copy or record it again; a .bag is complete only once the recorder has closed it")


def open_reader(path: Path) -> Any:
    """An open rosbags ``AnyReader`` of the recording, with the type store of its container.

    Raises
    ------
    DepthfixError
        A truncated or corrupt file (:func:`corrupt`).
    """
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    store = Stores.ROS1_NOETIC if path.suffix == ".bag" or _is_bag(path) else Stores.ROS2_HUMBLE
    reader = AnyReader([openable(path)], default_typestore=get_typestore(store))  # SQLite: no non-UTF-8 path
    try:
        reader.open()
    except Exception as exc:  # rosbags raises many types for a damaged file
        raise corrupt(path, exc) from None
    return reader


def _is_bag(path: Path) -> bool:
    with path.open("rb") as fh:
        return fh.read(len(BAG_MAGIC)) == BAG_MAGIC


def kv_text(text: str) -> dict[str, str]:
    """The ``key=value;key=value`` text of a ``.db3`` message as a dict (values stripped).

    >>> kv_text("fps=30; encoding=z16;junk")
    {'fps': '30', 'encoding': 'z16'}
    """
    out = {}
    for part in text.split(";"):
        if "=" in part:
            k, v = part.split("=", 1)
            out[k.strip()] = v.strip()
    return out


def text_number(text: str) -> float | str:
    """``text`` as a float, or the text itself where it is none (``"Auto"``)."""
    try:
        return float(text)
    except ValueError:
        return text


def _split(topic: str) -> list[str]:
    return topic.strip("/").split("/")


def _quat_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat([x, y, z, w]).as_matrix()


def read_recording(path: str | Path) -> RsRecording:
    """Read a RealSense recording's device, sensors, options, streams and extrinsics.

    Raises
    ------
    DepthfixError
        A truncated or corrupt file, or one that is no RealSense recording.
    """
    path = Path(path)
    reader = open_reader(path)
    try:
        return _read(path, reader)
    except DepthfixError:
        raise
    except Exception as exc:
        raise corrupt(path, exc) from None
    finally:
        reader.close()


def _read(path: Path, reader: Any) -> RsRecording:
    container = "bag" if _is_bag(path) else "db3"
    counts: dict[str, int] = {}
    for c in reader.connections:
        counts[c.topic] = counts.get(c.topic, 0) + c.msgcount
    if "/file_version" not in counts or not any(t.startswith("/device_0/") for t in counts):
        raise DepthfixError(f"{path} is a ROS bag but not one written by librealsense",
                            hint="depthfix import reads it as a generic ROS bag when the ros format is installed")
    wanted = [c for c in reader.connections if "/image/" not in c.topic and c.topic != "/tf"]
    device: dict[str, str] = {}
    sensors: dict[int, str] = {}
    opt_values: dict[int, dict[str, float]] = {}
    opt_text: dict[int, dict[str, str]] = {}
    info: dict[tuple[int, str], dict[str, Any]] = {}
    tf_text: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    tf_static: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    file_version = None
    for conn, _, raw in reader.messages(connections=wanted):
        msg = reader.deserialize(raw, conn.msgtype)
        parts = _split(conn.topic)
        if conn.topic == "/file_version":
            file_version = int(msg.data)
        elif conn.topic == "/tf_static":
            for tr in msg.transforms:
                r = _quat_matrix(tr.transform.rotation.x, tr.transform.rotation.y, tr.transform.rotation.z,
                                 tr.transform.rotation.w)
                t = np.array([tr.transform.translation.x, tr.transform.translation.y, tr.transform.translation.z])
                # stream -> reference; invert to reference -> stream
                tf_static[tr.child_frame_id] = (r.T, -r.T @ t)
        elif parts == ["device_0", "info"]:
            device.update({rs_name(k): v for k, v in (kv_text(msg.data).items() if hasattr(msg, "data")
                                                       else [(msg.key, msg.value)])})
        elif len(parts) == 3 and parts[2] == "info" and parts[1].startswith("sensor_"):
            text = msg.data if hasattr(msg, "data") else f"{msg.key}={msg.value}"
            sensors[int(parts[1][7:])] = kv_text(text).get("Name", text)
        elif len(parts) == 5 and parts[2] == "option" and parts[4] == "value":
            s, name = int(parts[1][7:]), rs_name(parts[3])
            if isinstance(msg.data, str):
                opt_text.setdefault(s, {})[name] = msg.data
                v = text_number(msg.data)
                opt_values.setdefault(s, {})[name] = v if isinstance(v, str) else float(v)
            else:
                opt_values.setdefault(s, {})[name] = float32(msg.data)
        elif len(parts) >= 4 and parts[1].startswith("sensor_") and parts[3] in ("info", "camera_info"):
            key = (int(parts[1][7:]), parts[2])
            d = info.setdefault(key, {})
            if parts[3] == "camera_info" or parts[-1] == "camera_info":
                d.update(_camera_info(msg))
            elif hasattr(msg, "fps"):  # realsense_msgs/StreamInfo (.bag)
                d.update(fps=float(msg.fps), encoding=msg.encoding)
            else:
                kv = kv_text(msg.data)
                d.update(fps=float(kv["fps"]) if "fps" in kv else None, encoding=kv.get("encoding", ""))
        elif len(parts) == 5 and parts[3] == "tf":
            tf_text[parts[2]] = _tf(msg)
    streams = _streams(counts, info)
    extr, source = _extrinsics(streams, container, tf_static, tf_text)
    names = {i: n for i, n in sensors.items()}
    known = {c.topic for c in wanted} | {st.topic for st in streams}
    return RsRecording(path=path, container=container, file_version=file_version, device=device, sensors=names,
                       options={names.get(s, f"sensor {s}"): v for s, v in sorted(opt_values.items())},
                       option_text={names.get(s, f"sensor {s}"): v for s, v in sorted(opt_text.items())},
                       streams=tuple(streams), extrinsics=extr, extrinsics_source=source,
                       other_topics=tuple(sorted(t for t in counts if t not in known and "/image/" in t)))


def _streams(counts: Mapping[str, int], info: Mapping[tuple[int, str], Mapping[str, Any]]) -> list[RsStream]:
    """The recorded image streams: each ``(sensor, stream)`` info that has an image topic."""
    streams = []
    for (s, name), d in sorted(info.items()):
        topic = _image_topic(counts, s, name)
        if topic is None:
            continue
        kind = rs_name(name.rsplit("_", 1)[0])
        enc = str(d.get("encoding", ""))
        streams.append(RsStream(sensor=s, name=name, kind=kind, encoding=ENCODINGS.get(enc.lower(), enc),
                                fps=d.get("fps"), width=d.get("width"), height=d.get("height"),
                                intrinsics={k: d[k] for k in ("fx", "fy", "ppx", "ppy", "model", "coeffs") if k in d},
                                topic=topic, count=counts.get(topic, 0)))
    return streams


def _extrinsics(streams: list[RsStream], container: str, tf_static: Mapping[str, tuple[np.ndarray, np.ndarray]],
                tf_text: Mapping[str, tuple[np.ndarray, np.ndarray]]
                ) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], str]:
    """Each stream's ``(R, t)`` to the reference and where they came from (``/tf_static``, ``tf topics``)."""
    extr: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    source = ""
    for st in streams:
        base = st.name.rsplit("_", 1)[0]
        if container == "db3" and base in tf_static:
            extr[st.name], source = tf_static[base], "/tf_static"
        elif st.name in tf_text:
            extr[st.name], source = tf_text[st.name], source or "tf topics"
    return extr, source


def _image_topic(counts: Mapping[str, int], sensor: int, name: str) -> str | None:
    base = f"/device_0/sensor_{sensor}/{name}/image/data"
    for t in (base, base + "/compressedDepth", base + "/compressed"):
        if t in counts:
            return t
    return None


def _camera_info(msg: Any) -> dict[str, Any]:
    if hasattr(msg, "data"):  # .db3: "width=..;height=..;fx=..;ppx=..;fy=..;ppy=..;model=..;coeffs=a,b,c,d,e"
        kv = kv_text(msg.data)
        return {"width": int(kv["width"]), "height": int(kv["height"]), "fx": float32(float(kv["fx"])),
                "fy": float32(float(kv["fy"])), "ppx": float32(float(kv["ppx"])), "ppy": float32(float(kv["ppy"])),
                "model": rs_name(kv.get("model", "none")),
                "coeffs": [float32(float(c)) for c in kv.get("coeffs", "0,0,0,0,0").split(",")]}
    k = np.asarray(getattr(msg, "K", getattr(msg, "k", None)), dtype=float)
    d = np.asarray(getattr(msg, "D", getattr(msg, "d", [])), dtype=float)
    return {"width": int(msg.width), "height": int(msg.height), "fx": float32(k[0]), "fy": float32(k[4]),
            "ppx": float32(k[2]), "ppy": float32(k[5]), "model": rs_name(msg.distortion_model or "none"),
            "coeffs": [float32(c) for c in d]}


def _tf(msg: Any) -> tuple[np.ndarray, np.ndarray]:
    if hasattr(msg, "data"):  # .db3 text: rotation column-major, 6 decimals
        kv = kv_text(msg.data)
        r = np.array([float(x) for x in kv["rotation"].split(",")]).reshape(3, 3).T
        return r, np.array([float(x) for x in kv["translation"].split(",")])
    q = msg.rotation
    return _quat_matrix(q.x, q.y, q.z, q.w), np.array([msg.translation.x, msg.translation.y, msg.translation.z])


def stereo_fields(options: Mapping[str, Mapping[str, float]], depth_focal_px: float) -> dict[str, float]:
    """The intrinsics.json stereo fields of a RealSense depth sensor, for the DQT's subpixel RMS.

    Parameters
    ----------
    options : mapping
        ``{sensor name: {option: value}}`` as recorded (pyrealsense2 or the file).
    depth_focal_px : float, px
        The depth stream's fx (the DQT's focal length: depth aligned to colour carries the colour fx).

    Returns
    -------
    dict
        ``{"baseline_mm", "stereo_focal_px"}`` from the read-only ``stereo_baseline`` option (mm, D400
        cameras), or empty when no sensor records a positive, finite one.

    >>> stereo_fields({"Stereo Module": {"stereo_baseline": 55.0, "laser_power": 150.0}}, 640.0)
    {'baseline_mm': 55.0, 'stereo_focal_px': 640.0}
    >>> stereo_fields({"RGB Camera": {"exposure": 156.0}}, 640.0)
    {}
    """
    for opts in options.values():
        b = opts.get("stereo_baseline")
        if isinstance(b, int | float) and math.isfinite(b) and b > 0:
            return {"baseline_mm": float(b), "stereo_focal_px": float(depth_focal_px)}
    return {}
