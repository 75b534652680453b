"""``depthfix devices``: the none path for real (no camera here), the listing through a pyrealsense2 software device."""

import json

import pytest

from depthfix.cli import main

rs = pytest.importorskip("pyrealsense2")


def _software_d415(serial="819312071234"):
    """A pyrealsense2 software device described as a D415 on USB 3.2, with the D400's six presets (0..5)."""
    camera = rs.software_device()
    for key, value in ((rs.camera_info.name, "Intel RealSense D415"), (rs.camera_info.serial_number, serial),
                       (rs.camera_info.firmware_version, "5.16.0.1"), (rs.camera_info.usb_type_descriptor, "3.2"),
                       (rs.camera_info.product_line, "D400")):
        camera.register_info(key, value)
    stereo = camera.add_sensor("Stereo Module")
    stereo.add_option(rs.option.visual_preset, rs.option_range(0, 5, 1, 1), True)
    camera.add_sensor("RGB Camera")
    return camera


def test_with_no_camera_it_says_so_and_exits_0(capsys):
    """This machine has no camera: the real pyrealsense2 context lists none."""
    assert len(rs.context().query_devices()) == 0  # the premise, checked with pyrealsense2 itself
    assert main(["devices"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("no RealSense camera is plugged in (pyrealsense2 ") and "sees none" in out
    assert main(["devices", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == []


def test_a_camera_is_listed_with_its_serial_firmware_usb_and_presets(capsys, monkeypatch):
    """The device seam read through pyrealsense2's own objects: what the device reports, the presets named by
    pyrealsense2's rs400_visual_preset (the camera does not describe them)."""
    from depthfix.sources import devices

    class Context:  # a pyrealsense2 2.59 context does not enumerate software devices: hand them over as one would
        def __init__(self, *cams):
            self.cams = cams

        def query_devices(self):
            return list(self.cams)

    cams = (_software_d415("819312071234"), _software_d415("725112060411"))
    expected = sorted(k for k, m in rs.rs400_visual_preset.__members__.items() if 0 <= int(m) <= 5)
    listed = devices.list_devices(Context(*cams))
    assert [d.serial for d in listed] == ["725112060411", "819312071234"]
    d = listed[0]
    assert (d.name, d.firmware, d.usb_type, d.product_line) == ("Intel RealSense D415", "5.16.0.1", "3.2", "D400")
    assert d.sensors == ("Stereo Module", "RGB Camera") and list(d.presets) == expected
    assert "high_accuracy" in d.presets and "hand" in d.presets  # what depthfix capture --preset takes
    monkeypatch.setattr(rs, "context", lambda: Context(*cams))
    assert main(["devices"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("2 RealSense cameras plugged in (pyrealsense2 ")
    assert lines[1] == "  Intel RealSense D415  serial 725112060411  firmware 5.16.0.1  USB 3.2  (D400)"
    assert lines[2] == "    sensors: Stereo Module, RGB Camera"
    assert lines[3].startswith(f"    presets: {', '.join(expected)}  (depthfix capture --camera realsense:725112060411")
    assert main(["devices", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert [x["serial"] for x in data] == ["725112060411", "819312071234"] and data[0]["presets"] == expected
