"""Genuine ROS bags written at test time by rosbags, with real drivers' topic names.

``write_bag`` writes a ROS 2 sqlite3 or mcap bag (a folder with
``metadata.yaml``) or a ROS 1 ``.bag`` holding colour and depth images, their
CameraInfo and ``/tf_static``, laid out as realsense-ros, orbbec_camera or
zed-ros2-wrapper publish them, raw or compressed (JPEG/PNG colour,
``compressedDepth`` depth encoded exactly as compressed_depth_image_transport
does: a 12-byte config header, then PNG).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from depthfix.camera import Intrinsics
from depthfix.pose import Pose


@dataclass(frozen=True)
class Layout:
    color: str
    depth_aligned: str
    depth_raw: str
    color_frame: str
    depth_frame: str
    base_frame: str
    color_encoding: str = "rgb8"


LAYOUTS = {
    "realsense": Layout("/camera/camera/color/image_raw", "/camera/camera/aligned_depth_to_color/image_raw",
                        "/camera/camera/depth/image_rect_raw", "camera_color_optical_frame",
                        "camera_depth_optical_frame", "camera_link"),
    "orbbec": Layout("/camera/color/image_raw", "/camera/depth/image_raw", "/camera/depth/image_raw",
                     "camera_color_optical_frame", "camera_depth_optical_frame", "camera_link"),
    "zed": Layout("/zed/zed_node/rgb/image_rect_color", "/zed/zed_node/depth/depth_registered",
                  "/zed/zed_node/depth/depth_registered", "zed_left_camera_optical_frame",
                  "zed_left_camera_optical_frame", "zed_camera_link", "bgra8"),
}

_DIST = {"none": "plumb_bob", "brown_conrady": "plumb_bob", "rational_polynomial": "rational_polynomial",
         "kannala_brandt4": "equidistant"}


def info_topic(image_topic: str) -> str:
    return image_topic.rsplit("/", 1)[0] + "/camera_info"


def quaternion(R: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return float(x), float(y), float(z), float(w)


def compressed_depth_png(depth: np.ndarray, encoding: str, depth_max: float = 10.0,
                         depth_quantization: float = 100.0) -> bytes:
    """compressed_depth_image_transport's encodeCompressedDepthImage (codec.cpp), format png."""
    if encoding == "16UC1":
        img = depth.copy()
        img[img > np.uint16(depth_max * 1000.0)] = 0
        header = struct.pack("<iff", 0, 0.0, 0.0)
    else:  # 32FC1: inverse depth quantisation, computed in float32 as the C++ does
        z0, zmax = np.float32(depth_quantization), np.float32(depth_max)
        qa = np.float32(z0 * (z0 + np.float32(1.0)))
        qb = np.float32(np.float32(1.0) - qa / zmax)
        with np.errstate(divide="ignore", invalid="ignore"):
            v = qa / depth.astype(np.float32) + qb
        img = np.where(depth < zmax, v, 0).astype(np.float64)
        img = np.trunc(np.clip(np.nan_to_num(img, nan=0.0), 0, 65535)).astype(np.uint16)  # C++ float->ushort
        header = struct.pack("<iff", 0, float(qa), float(qb))
    ok, png = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    assert ok
    return header + png.tobytes()


class _Msgs:
    def __init__(self, ros1: bool) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.ros1 = ros1
        self.store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        if "tf2_msgs/msg/TFMessage" not in self.store.types:  # the ROS 1 store lacks it; its .msg is one line
            from rosbags.typesys import get_types_from_msg

            self.store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                                   "tf2_msgs/msg/TFMessage"))
        self.T = self.store.types
        self.seq = 0

    def header(self, stamp_ns: int, frame: str):
        Time = self.T["builtin_interfaces/msg/Time"]
        t = Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
        H = self.T["std_msgs/msg/Header"]
        self.seq += 1
        return H(seq=self.seq, stamp=t, frame_id=frame) if self.ros1 else H(stamp=t, frame_id=frame)

    def image(self, stamp_ns: int, frame: str, arr: np.ndarray, encoding: str):
        arr = np.ascontiguousarray(arr)
        h, w = arr.shape[:2]
        return self.T["sensor_msgs/msg/Image"](header=self.header(stamp_ns, frame), height=h, width=w,
                                                encoding=encoding, is_bigendian=0, step=arr.strides[0],
                                                data=arr.view(np.uint8).ravel())

    def compressed(self, stamp_ns: int, frame: str, data: bytes, fmt: str):
        return self.T["sensor_msgs/msg/CompressedImage"](header=self.header(stamp_ns, frame), format=fmt,
                                                          data=np.frombuffer(data, np.uint8))

    def camera_info(self, stamp_ns: int, frame: str, k: Intrinsics):
        K = np.array([k.fx, 0, k.ppx, 0, k.fy, k.ppy, 0, 0, 1], float)
        P = np.array([k.fx, 0, k.ppx, 0, 0, k.fy, k.ppy, 0, 0, 0, 1, 0], float)
        D = np.asarray(k.coeffs if k.model != "none" else (0.0,) * 5, float)
        ROI = self.T["sensor_msgs/msg/RegionOfInterest"]
        fields = {"header": self.header(stamp_ns, frame), "height": k.height, "width": k.width,
                  "distortion_model": _DIST[k.model], "binning_x": 0, "binning_y": 0,
                  "roi": ROI(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)}
        names = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")
        fields.update(dict(zip(names, (D, K, np.eye(3).ravel(), P), strict=True)))
        return self.T["sensor_msgs/msg/CameraInfo"](**fields)

    def tf(self, stamp_ns: int, edges: list[tuple[str, str, Pose]]):
        V = self.T["geometry_msgs/msg/Vector3"]
        Q = self.T["geometry_msgs/msg/Quaternion"]
        Tr = self.T["geometry_msgs/msg/Transform"]
        TS = self.T["geometry_msgs/msg/TransformStamped"]
        out = []
        for parent, child, pose in edges:
            t = pose.t_camera_from_fixture_mm / 1000.0
            x, y, z, w = quaternion(pose.R_camera_from_fixture)
            out.append(TS(header=self.header(stamp_ns, parent), child_frame_id=child,
                          transform=Tr(translation=V(x=float(t[0]), y=float(t[1]), z=float(t[2])),
                                       rotation=Q(x=x, y=y, z=z, w=w))))
        return self.T["tf2_msgs/msg/TFMessage"](transforms=out)

    def serialize(self, msg) -> bytes:
        fn = self.store.serialize_ros1 if self.ros1 else self.store.serialize_cdr
        return bytes(fn(msg, msg.__msgtype__))


def _optical_edges(layout: Layout, color_from_depth: Pose) -> list[tuple[str, str, Pose]]:
    """base -> colour optical, base -> depth optical (with an intermediate link frame, as drivers publish)."""
    optical = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # REP 103 link frame from optical frame
    link_c = Pose(np.eye(3), np.array([0.0, -15.0, 0.0]))
    color_opt = Pose(optical, np.zeros(3))
    # base_from_depth_optical = base_from_color_optical @ color_from_depth
    base_from_color = Pose(link_c.R_camera_from_fixture @ optical, link_c.t_camera_from_fixture_mm)
    bd = Pose(base_from_color.R_camera_from_fixture @ color_from_depth.R_camera_from_fixture,
              base_from_color.R_camera_from_fixture @ color_from_depth.t_camera_from_fixture_mm
              + base_from_color.t_camera_from_fixture_mm)
    depth_link = Pose(bd.R_camera_from_fixture @ optical.T, bd.t_camera_from_fixture_mm)
    return [(layout.base_frame, layout.color_frame.replace("_optical", ""), link_c),
            (layout.color_frame.replace("_optical", ""), layout.color_frame, color_opt),
            (layout.base_frame, layout.depth_frame.replace("_optical", ""), depth_link),
            (layout.depth_frame.replace("_optical", ""), layout.depth_frame, Pose(optical, np.zeros(3)))]


def write_bag(path: Path, colors: list[np.ndarray], depths: list[np.ndarray], color_k: Intrinsics, *,
              depth_k: Intrinsics | None = None, color_from_depth: Pose | None = None, storage: str = "sqlite3",
              layout: str = "realsense", compressed: bool = False, depth_encoding: str = "16UC1",
              color_encoding: str | None = None, fps: float = 30.0, t0_ns: int = 1_700_000_000_000_000_000,
              depth_offsets_ns: list[int] | None = None, tf: bool = True, infos: bool = True,
              parameters: dict | None = None, skip: tuple[str, ...] = (), mutate=None,
              tf_edges: list | None = None) -> Path:
    """Write a bag; ``depth_k`` given means the depth is unaligned (in the depth camera's frame).

    ``depths``: uint16 (16UC1, mm) or float32 (32FC1, m). ``storage``: sqlite3, mcap or ros1.
    ``mutate(topic, i, msg)``, if given, may change each message (the ``i``-th on its topic) before it is
    written and returns it. ``tf_edges`` replaces the ``/tf_static`` transforms (and writes them even for
    aligned depth). Returns the path to read (the bag folder for ROS 2, the ``.bag`` for ROS 1).
    """
    lay = LAYOUTS[layout]
    ros1 = storage == "ros1"
    m = _Msgs(ros1)
    aligned = depth_k is None
    depth_topic = lay.depth_aligned if aligned else lay.depth_raw
    depth_frame = lay.color_frame if aligned else lay.depth_frame
    cenc = color_encoding or lay.color_encoding
    ctopic = lay.color + ("/compressed" if compressed else "")
    dtopic = depth_topic + ("/compressedDepth" if compressed else "")
    Img, Comp = "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"
    if ros1:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP if storage == "mcap" else
                        StoragePlugin.SQLITE3)
    counts: dict[str, int] = {}

    def write(connection, stamp, msg):
        if mutate is not None:
            i = counts[connection.topic] = counts.get(connection.topic, -1) + 1
            msg = mutate(connection.topic, i, msg)
        writer.write(connection, stamp, m.serialize(msg))

    with writer:
        def conn(topic, typ):
            return writer.add_connection(topic, typ, typestore=m.store)

        cc = conn(ctopic, Comp if compressed else Img) if "color" not in skip else None
        dc = conn(dtopic, Comp if compressed else Img) if "depth" not in skip else None
        ci = conn(info_topic(lay.color), "sensor_msgs/msg/CameraInfo") if infos else None
        di = conn(info_topic(depth_topic), "sensor_msgs/msg/CameraInfo") if infos else None
        if tf and (not aligned or tf_edges is not None):
            tc = conn("/tf_static", "tf2_msgs/msg/TFMessage")
            write(tc, t0_ns, m.tf(t0_ns, tf_edges if tf_edges is not None else _optical_edges(lay, color_from_depth)))
        if parameters and not ros1:
            pc = conn("/parameter_events", "rcl_interfaces/msg/ParameterEvent")
            write(pc, t0_ns, _param_event(m, t0_ns, parameters))
        period = round(1e9 / fps)
        for i, (color, depth) in enumerate(zip(colors, depths, strict=True)):
            t = t0_ns + i * period
            td = t + (depth_offsets_ns[i] if depth_offsets_ns else 0)
            if cc is not None:
                if compressed:
                    bgr = color[..., ::-1] if color.ndim == 3 else color
                    _ok, jpg = cv2.imencode(".png" if cenc == "png" else ".jpg", np.ascontiguousarray(bgr))
                    msg = m.compressed(t, lay.color_frame, jpg.tobytes(), "rgb8; jpeg compressed bgr8")
                else:
                    img = color
                    if cenc == "bgr8":
                        img = color[..., ::-1]
                    elif cenc == "bgra8":
                        img = np.dstack((color[..., ::-1], np.full(color.shape[:2], 255, np.uint8)))
                    elif cenc == "rgba8":
                        img = np.dstack((color, np.full(color.shape[:2], 255, np.uint8)))
                    msg = m.image(t, lay.color_frame, img, cenc)
                write(cc, t + 1000, msg)
            if dc is not None:
                enc = depth_encoding
                if compressed:
                    msg = m.compressed(td, depth_frame, compressed_depth_png(depth, enc), f"{enc}; compressedDepth png")
                else:
                    msg = m.image(td, depth_frame, depth, enc)
                write(dc, td + 2000, msg)
            if infos:
                write(ci, t + 3000, m.camera_info(t, lay.color_frame, color_k))
                write(di, td + 4000, m.camera_info(td, depth_frame, depth_k or color_k))
    return path


def _param_event(m: _Msgs, t: int, params: dict):
    T = m.T
    out = []
    for name, value in params.items():
        kw = {"type": 0, "bool_value": False, "integer_value": 0, "double_value": 0.0, "string_value": "",
              "byte_array_value": np.zeros(0, np.uint8), "bool_array_value": np.zeros(0, np.bool_),
              "integer_array_value": np.zeros(0, np.int64), "double_array_value": np.zeros(0, np.float64),
              "string_array_value": []}
        if isinstance(value, bool):
            kw.update(type=1, bool_value=value)
        elif isinstance(value, int):
            kw.update(type=2, integer_value=value)
        elif isinstance(value, float):
            kw.update(type=3, double_value=value)
        else:
            kw.update(type=4, string_value=str(value))
        out.append(T["rcl_interfaces/msg/Parameter"](name=name, value=T["rcl_interfaces/msg/ParameterValue"](**kw)))
    Time = T["builtin_interfaces/msg/Time"]
    return T["rcl_interfaces/msg/ParameterEvent"](stamp=Time(sec=t // 10**9, nanosec=t % 10**9),
                                                  node="/camera/camera", new_parameters=out,
                                                  changed_parameters=[], deleted_parameters=[])


def plane_depth(k: Intrinsics, normal: np.ndarray, d_mm: float) -> np.ndarray:
    """(h, w) z in mm of the plane ``normal . p = d_mm`` seen by camera ``k`` (no distortion)."""
    u, v = np.meshgrid(np.arange(k.width, dtype=float), np.arange(k.height, dtype=float))
    x, y = (u - k.ppx) / k.fx, (v - k.ppy) / k.fy
    return d_mm / (normal[0] * x + normal[1] * y + normal[2])


def tilt(deg_x: float, deg_y: float) -> np.ndarray:
    """A plane normal facing the camera, turned about x and y."""
    ax, ay = math.radians(deg_x), math.radians(deg_y)
    n = np.array([math.sin(ay), -math.sin(ax) * math.cos(ay), math.cos(ax) * math.cos(ay)])
    return n / np.linalg.norm(n)
