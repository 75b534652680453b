"""Live RealSense capture: find the camera, apply the settings, stream through :class:`RealSenseSource`.

The frames go through exactly the code that plays recordings
(:class:`~depthfix.sources.realsense.RealSenseSource`); this module adds only
what a camera needs: finding it (:func:`find_camera`), choosing stream
profiles (:func:`choose_profiles`), applying a visual preset, a preset JSON
and single options (:func:`apply_settings`, each checked against the
option's range first), recording alongside (``rs.recorder``, finalised and
moved into place only after the last reference is released) and skipping
the auto-exposure warm-up. :func:`capture` is what ``depthfix capture`` runs.

>>> parse_option("laser_power=150")
('laser_power', 150.0)
>>> CameraSettings(resolution=(1280, 720), fps=30).fps
30.0
"""

from __future__ import annotations

import gc
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from depthfix.atomic import check_output, check_target
from depthfix.bounds import check_int, check_number
from depthfix.errors import DepthfixError, ParameterError
from depthfix.sources.pathlinks import openable, plain_name
from depthfix.sources.realsense import RealSenseSource, sdk_version
from depthfix.sources.rsbag import COLOR_FORMATS
from depthfix.sources.rsdevice import enum_name, stream_name

__all__ = ["NO_CAMERA", "CameraSettings", "apply_settings", "capture", "choose_profiles", "find_camera",
           "open_device", "parse_option", "visual_presets"]

NO_CAMERA = "no RealSense camera found; is it on a USB 3 port? to measure a recording, use depthfix import FILE"


def parse_option(text: str) -> tuple[str, float]:
    """``NAME=VALUE`` (``laser_power=150``, ``color.exposure=100``) as ``(name, value)``."""
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise DepthfixError(f"--option {text!r} must be NAME=VALUE", hint="for example --option laser_power=150")
    try:
        number = float(value)
    except ValueError:
        raise DepthfixError(f"--option {text!r}: {value!r} is not a number",
                            hint="options take numbers; 1 and 0 switch a feature on and off") from None
    return name.strip().lower(), check_number(name.strip(), number)


@dataclass(frozen=True)
class CameraSettings:
    """What ``depthfix capture`` asks of the camera.

    Attributes
    ----------
    resolution : (width, height) or None
        Of the colour stream, px; None: the camera's default.
    fps : float or None
    preset : str or None
        A visual preset by name (``high_accuracy``, ``default``...).
    preset_json : Path or None
        A preset file saved by the RealSense Viewer (advanced mode).
    options : dict
        ``{name: value}``; ``color.NAME`` / ``depth.NAME`` picks the sensor.
    warmup_s : float, s
        Frames of the first seconds are skipped while auto-exposure settles.
    """

    resolution: tuple[int, int] | None = None
    fps: float | None = None
    preset: str | None = None
    preset_json: Path | None = None
    options: Mapping[str, float] = field(default_factory=dict)
    warmup_s: float = 2.0

    def __post_init__(self) -> None:
        if self.resolution is not None:
            check_int("width", self.resolution[0], low=1, high=100_000)
            check_int("height", self.resolution[1], low=1, high=100_000)
        if self.fps is not None:
            object.__setattr__(self, "fps", check_number("fps", self.fps, low=0, low_open=True, high=1000))
        object.__setattr__(self, "warmup_s", check_number("warmup_s", self.warmup_s, low=0, high=600))
        if self.preset and self.preset_json:
            raise DepthfixError("give --preset or --preset-json, not both")

    def to_json(self) -> dict[str, Any]:
        """The ``capture.json`` ``source.settings`` record."""
        return {"resolution": list(self.resolution) if self.resolution else None, "fps": self.fps,
                "preset": self.preset, "preset_json": str(self.preset_json) if self.preset_json else None,
                "options": dict(self.options), "warmup_s": self.warmup_s}


def find_camera(serial: str | None = None, context: Any = None) -> Any:
    """The connected RealSense camera (the one with ``serial``, when given).

    Raises
    ------
    DepthfixError
        No camera, no camera with that serial, or several cameras and no serial.
    """
    import pyrealsense2 as rs

    devices = list((context or rs.context()).query_devices())
    if not devices:
        raise DepthfixError(NO_CAMERA)
    found = {d.get_info(rs.camera_info.serial_number): d.get_info(rs.camera_info.name) for d in devices}
    listed = ", ".join(f"{s} ({n})" for s, n in found.items())
    if serial is None:
        if len(devices) > 1:
            raise DepthfixError(f"{len(devices)} RealSense cameras found: {listed}",
                                hint="choose one with --camera realsense:SERIAL")
        return devices[0]
    for d in devices:
        if d.get_info(rs.camera_info.serial_number) == serial:
            return d
    raise DepthfixError(f"no RealSense camera with serial {serial}; found {listed}",
                        hint="use one of those serials in --camera realsense:SERIAL")


def _sensor_for(rs: Any, device: Any, name: str) -> tuple[Any, Any]:
    where, _, option = name.rpartition(".")
    opt = rs.option.__members__.get(option)
    sensors = list(device.query_sensors())
    if where:
        want = {"color": "is_color_sensor", "colour": "is_color_sensor", "depth": "is_depth_sensor"}.get(where)
        if want is None:
            raise DepthfixError(f"--option {name}: {where!r} is no sensor", hint="prefix color. or depth., or none")
        sensors = [s for s in sensors if getattr(s, want)()]
    else:
        sensors.sort(key=lambda s: not s.is_depth_sensor())
    for s in sensors:
        if opt is not None and s.supports(opt):
            return s, opt
    supported = sorted({enum_name(o) for s in device.query_sensors() for o in s.get_supported_options()})
    raise DepthfixError(f"--option {name}: the camera has no such option",
                        hint="it has " + ", ".join(supported))


def visual_presets(rs: Any, sensor: Any) -> dict[str, float]:
    """``{name: value}`` of a sensor's visual presets (``high_accuracy``...), as the camera describes them.

    A sensor that does not describe its presets gets the D400 numbering (``rs.rs400_visual_preset``).
    """
    rng = sensor.get_option_range(rs.option.visual_preset)
    names: dict[str, float] = {}
    v = rng.min
    while v <= rng.max:
        try:
            text = sensor.get_option_value_description(rs.option.visual_preset, v)
        except RuntimeError:
            text = None
        if text:
            names[text.strip().lower().replace(" ", "_")] = v
        v += rng.step or 1.0
    if not names:  # a sensor that does not describe its presets: the D400 numbering
        names = {k: float(int(m)) for k, m in rs.rs400_visual_preset.__members__.items()
                 if rng.min <= int(m) <= rng.max}
    return names


def _preset_value(rs: Any, sensor: Any, name: str) -> float:
    want = name.strip().lower().replace(" ", "_")
    names = visual_presets(rs, sensor)
    if want not in names:
        raise DepthfixError(f"--preset {name}: the camera has no such visual preset",
                            hint="it has " + ", ".join(sorted(names)))
    return names[want]


def _check(sensor: Any, opt: Any, name: str, value: float) -> None:
    if sensor.is_option_read_only(opt):
        raise DepthfixError(f"--option {name} is read-only on this camera")
    rng = sensor.get_option_range(opt)
    try:
        check_number(name, value, low=rng.min, high=rng.max)
    except ParameterError:
        raise DepthfixError(f"--option {name}={value:g} is outside the camera's range {rng.min:g} to {rng.max:g}"
                            f" (step {rng.step:g})") from None


def _set(sensor: Any, opt: Any, name: str, value: float) -> None:
    _check(sensor, opt, name, value)
    rng = sensor.get_option_range(opt)
    try:
        sensor.set_option(opt, value)
    except RuntimeError as exc:
        raise DepthfixError(f"--option {name}={value:g}: the camera refused it ({exc})",
                            hint=f"values go from {rng.min:g} to {rng.max:g} in steps of {rng.step:g}") from None


def apply_settings(device: Any, settings: CameraSettings) -> dict[str, Any]:
    """Apply the preset (or preset JSON), then each option; return what was applied.

    Everything is checked before the camera is changed: an unknown option, a
    read-only one or a value outside its range is refused with the range.
    """
    import pyrealsense2 as rs

    plan = [(*_sensor_for(rs, device, name), name, value) for name, value in settings.options.items()]
    for sensor, opt, name, value in plan:
        _check(sensor, opt, name, value)
    preset = None
    if settings.preset is not None:
        depth = next((s for s in device.query_sensors() if s.is_depth_sensor()), None)
        if depth is None or not depth.supports(rs.option.visual_preset):
            raise DepthfixError(f"--preset {settings.preset}: the camera has no visual presets")
        preset = (depth, _preset_value(rs, depth, settings.preset))
    applied: dict[str, Any] = {}
    if settings.preset_json is not None:
        try:
            text = Path(settings.preset_json).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise DepthfixError(f"cannot read --preset-json {settings.preset_json}: {exc}") from None
        try:
            adv = rs.rs400_advanced_mode(device)
            if not adv.is_enabled():
                raise DepthfixError("the camera's advanced mode is off, so a preset JSON cannot be loaded",
                                    hint="turn on advanced mode in the RealSense Viewer once, or use --preset NAME")
            adv.load_json(text)
        except RuntimeError as exc:
            raise DepthfixError(f"this camera cannot load a preset JSON ({exc})",
                                hint="--preset-json needs a D400 camera in advanced mode; use --preset NAME") from None
        applied["preset_json"] = str(settings.preset_json)
    if preset is not None:
        _set(preset[0], rs.option.visual_preset, "visual_preset", preset[1])
        applied["visual_preset"] = preset[1]
    for sensor, opt, name, value in plan:
        _set(sensor, opt, name, value)
        applied[name] = value
    return applied


def choose_profiles(device: Any, settings: CameraSettings) -> tuple[Any, Any]:
    """The depth (z16) and colour stream profiles matching the requested resolution and rate.

    Without a resolution or rate the camera's defaults are taken; depth
    takes the colour's size and rate when it offers them.
    """
    import pyrealsense2 as rs

    profiles = [p.as_video_stream_profile() for s in device.query_sensors() for p in s.get_stream_profiles()
                if p.is_video_stream_profile()]
    colors = [p for p in profiles if p.stream_type() == rs.stream.color and p.format().name in COLOR_FORMATS]
    depths = [p for p in profiles if p.stream_type() == rs.stream.depth and p.format() == rs.format.z16]
    if not colors or not depths:
        raise DepthfixError("the camera offers no " + ("colour" if not colors else "z16 depth") + " stream",
                            hint="depthfix needs a RealSense depth camera with an RGB sensor")

    def fits(p: Any) -> bool:
        return ((settings.resolution is None or (p.width(), p.height()) == tuple(settings.resolution))
                and (settings.fps is None or p.fps() == settings.fps))

    ok = [p for p in colors if fits(p)]
    if not ok:
        offered = sorted({f"{p.width()}x{p.height()}@{p.fps()}" for p in colors})
        raise DepthfixError("the camera's colour stream offers no "
                            f"{'x'.join(map(str, settings.resolution)) if settings.resolution else ''}"
                            f"{'@' + format(settings.fps, 'g') if settings.fps else ''} profile",
                            hint="it offers " + ", ".join(offered))
    ok.sort(key=lambda p: (not p.is_default(), p.format() != rs.format.rgb8))
    color = ok[0]
    same = [p for p in depths if (p.width(), p.height(), p.fps()) == (color.width(), color.height(), color.fps())]
    rate = [p for p in depths if p.fps() == color.fps()]
    pick = same or sorted(rate, key=lambda p: not p.is_default())
    if not pick:
        raise DepthfixError(f"the camera's depth stream offers no {color.fps()} fps profile to match colour",
                            hint="choose another --fps")
    return pick[0], color


def open_device(device: Any, settings: CameraSettings, *, record: Path | None = None,
                label: str = "realsense") -> RealSenseSource:
    """Configure ``device`` and stream it as a :class:`RealSenseSource` (optionally recording to ``record``).

    ``record`` must end in ``.db3`` with pyrealsense2 2.58 or later (``.bag`` before).
    """
    import pyrealsense2 as rs

    applied = apply_settings(device, settings)
    depth_p, color_p = choose_profiles(device, settings)
    stream = device
    if record is not None:
        record = Path(record)  # pyrealsense2 takes UTF-8 paths only: the folder through a link when it is not
        stream = rs.recorder(str(openable(record.parent) / record.name), device)
        ids = {depth_p.unique_id(): None, color_p.unique_id(): None}
        for s in stream.query_sensors():
            for p in s.get_stream_profiles():
                if p.unique_id() in ids:
                    ids[p.unique_id()] = p
        depth_p, color_p = ids[depth_p.unique_id()], ids[color_p.unique_id()]
    source = {"kind": "realsense-live", "camera": label, "settings": settings.to_json(), "applied": applied,
              "record": str(record) if record else None, "streams_chosen": [stream_name(depth_p),
                                                                           stream_name(color_p)]}
    return RealSenseSource(stream, kind="realsense-live", source=source, profiles=(depth_p, color_p),
                           described=device, warmup_s=settings.warmup_s)


def _record_suffix() -> str:
    major, minor = (int(x) for x in sdk_version().split(".")[:2])
    return ".db3" if (major, minor) >= (2, 58) else ".bag"


def capture(out: str | Path, settings: CameraSettings, *, frames: int, serial: str | None = None,
            record: str | Path | None = None, force: bool = False, progress: bool = False,
            device: Any = None) -> Any:
    """Take a sequence capture from a live camera: what ``depthfix capture`` runs.

    Parameters
    ----------
    out : path
        The sequence folder to create.
    settings : CameraSettings
    frames : int
        Frames to keep after the warm-up.
    serial : str, optional
    record : path, optional
        Also record the raw streams to this ``.db3`` (``.bag`` before SDK 2.58).
    force : bool
    progress : bool
    device : pyrealsense2.device, optional
        Stream this device instead of finding one (a ``software_device`` in tests).

    Returns
    -------
    ImportSummary
    """
    from depthfix.sources.importer import Selection, save_source

    check_int("frames", frames, low=1)
    check_target(out, force)
    rec_path = Path(record) if record is not None else None
    tmp = None
    if rec_path is not None:
        suffix = _record_suffix()
        if rec_path.suffix != suffix:
            raise DepthfixError(f"--record {rec_path}: pyrealsense2 {sdk_version()} records {suffix} files",
                                hint=f"name it {rec_path.with_suffix(suffix).name}")
        check_output(rec_path)  # the one output check: a folder that takes files, named if not
        if rec_path.exists() and not force:
            raise DepthfixError(f"--record {rec_path} exists", hint="choose another name, or --force to replace it")
        tmp = rec_path.with_name(f".{plain_name(rec_path.stem)}.partial-{os.getpid()}{suffix}")  # pyrealsense2 takes it
    dev = device if device is not None else find_camera(serial)
    label = f"realsense:{serial}" if serial else "realsense"
    try:
        src = open_device(dev, settings, record=tmp, label=label)
        src.info.source["record"] = str(rec_path) if rec_path else None  # type: ignore[index]
        with src:
            summary = save_source(src, out, Selection(frames=frames), force=force, progress=progress)
        del src
        gc.collect()  # the recorder writes its file out when its last reference goes
        if tmp is not None:
            os.replace(tmp, rec_path)
    except BaseException:
        if tmp is not None:
            tmp.unlink(missing_ok=True)
        raise
    return summary
