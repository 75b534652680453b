"""``depthfix devices``: the cameras plugged in, as ``rs-enumerate-devices`` lists them (RealSense, pyrealsense2).

:func:`list_devices` asks a ``pyrealsense2`` context for its devices and
:func:`describe_device` reads each one's name, serial, firmware, USB type,
product line, sensors and visual presets through the device interface
(``get_info``, ``supports``, ``query_sensors``), the seam the tests feed with
a ``pyrealsense2.software_device`` (a real device object that no context
enumerates in 2.59).

>>> import pyrealsense2 as rs
>>> camera = rs.software_device()
>>> camera.register_info(rs.camera_info.name, "Intel RealSense D415")
>>> camera.register_info(rs.camera_info.serial_number, "819312071234")
>>> stereo = camera.add_sensor("Stereo Module")
>>> stereo.add_option(rs.option.visual_preset, rs.option_range(0, 5, 1, 1), True)
>>> info = describe_device(camera)
>>> info.name, info.serial, info.firmware, info.presets[:3]
('Intel RealSense D415', '819312071234', None, ('custom', 'default', 'hand'))
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from depthfix.errors import DepthfixError

__all__ = ["DeviceInfo", "describe_device", "format_devices", "list_devices"]


@dataclass(frozen=True)
class DeviceInfo:
    """One plugged-in camera.

    Attributes
    ----------
    name : str
        ``Intel RealSense D415``.
    serial : str or None
    firmware : str or None
        The firmware version the camera runs.
    usb_type : str or None
        ``3.2``, ``2.1``: the USB link it is on (a D400 needs 3.x for full resolution).
    product_line : str or None
        ``D400``, ``L500``...
    sensors : tuple of str
        The sensors' names (``Stereo Module``, ``RGB Camera``).
    presets : tuple of str
        The visual presets the depth sensor supports, in ``--preset`` spelling.
    """

    name: str
    serial: str | None
    firmware: str | None
    usb_type: str | None
    product_line: str | None
    sensors: tuple[str, ...]
    presets: tuple[str, ...]

    def to_json(self) -> dict[str, Any]:
        """The device as ``depthfix devices --json`` prints it."""
        return {"name": self.name, "serial": self.serial, "firmware": self.firmware, "usb_type": self.usb_type,
                "product_line": self.product_line, "sensors": list(self.sensors), "presets": list(self.presets)}


def _rs() -> Any:
    try:
        import pyrealsense2 as rs
    except ImportError:
        raise DepthfixError("listing RealSense cameras needs pyrealsense2",
                            hint="pip install 'depthfix[realsense]' (Linux x86_64 and Windows x64)") from None
    return rs


def describe_device(device: Any) -> DeviceInfo:
    """Read one device's description (see the module docstring).

    Parameters
    ----------
    device : pyrealsense2.device
        Or any object with its ``get_info``, ``supports`` and ``query_sensors``.
    """
    from depthfix.sources.rslive import visual_presets

    rs = _rs()

    def info(obj: Any, key: Any) -> str | None:
        return obj.get_info(key) if obj.supports(key) else None

    sensors = list(device.query_sensors())
    with_presets = sorted((s for s in sensors if s.supports(rs.option.visual_preset)),
                          key=lambda s: not s.is_depth_sensor())
    presets = tuple(sorted(visual_presets(rs, with_presets[0]))) if with_presets else ()
    ci = rs.camera_info
    return DeviceInfo(name=info(device, ci.name) or "unnamed device", serial=info(device, ci.serial_number),
                      firmware=info(device, ci.firmware_version), usb_type=info(device, ci.usb_type_descriptor),
                      product_line=info(device, ci.product_line),
                      sensors=tuple(info(s, ci.name) or "?" for s in sensors), presets=presets)


def list_devices(context: Any = None) -> list[DeviceInfo]:
    """The RealSense cameras a ``pyrealsense2`` context sees (default: a new one), by serial."""
    rs = _rs()
    devices = (context or rs.context()).query_devices()
    return sorted((describe_device(d) for d in devices), key=lambda d: (d.serial or "", d.name))


def format_devices(devices: Iterable[DeviceInfo], sdk: str) -> list[str]:
    """The lines ``depthfix devices`` prints (``sdk``: the pyrealsense2 version)."""
    devices = list(devices)
    if not devices:
        return [f"no RealSense camera is plugged in (pyrealsense2 {sdk} sees none); is it on a USB 3 port?"]
    n = len(devices)
    lines = [f"{n} RealSense camera{'s' if n > 1 else ''} plugged in (pyrealsense2 {sdk}):"]
    for d in devices:
        lines.append(f"  {d.name}  serial {d.serial or '?'}  firmware {d.firmware or '?'}  USB {d.usb_type or '?'}"
                     + (f"  ({d.product_line})" if d.product_line else ""))
        lines.append(f"    sensors: {', '.join(d.sensors) or 'none'}")
        lines.append(f"    presets: {', '.join(d.presets) or 'none'}"
                     + (f"  (depthfix capture --camera realsense:{d.serial} --preset NAME)" if d.serial and d.presets
                        else ""))
    return lines
