"""Which camera made a capture, and how it was set: ``result.json``'s ``device`` and ``settings``.

Both come from the capture's ``capture.json`` (:mod:`depthfix.sequence`:
a sequence, or one frame of it with ``--frame``) or, for a simulated single
frame, from its ``truth.json`` record turned into the same record by
:func:`depthfix.simulator.info.simulated_info` (the device names the
camera preset: ``simulated D415``). A capture that says nothing (a folder of
``color.png`` and ``depth.png`` from elsewhere, the published layout) gets
``None`` for both, never a guess.

``device``
    ``{name, serial, firmware, sdk}`` as ``capture.json`` has them (``None``
    where the source does not say).
``settings``
    ``resolution`` (``"WxH"`` of the depth stream, else the first stream),
    ``fps`` (of that stream), ``preset`` (the camera's depth preset: the
    RealSense ``visual_preset`` option, the Azure Kinect ``K4A_DEPTH_MODE``,
    the simulator's camera preset), ``options``, ``filters``, ``alignment``
    and ``streams`` (every stream).

>>> dev, st = provenance({"device": {"name": "Intel RealSense D415", "serial": "8213"},
...                       "streams": [{"name": "depth", "width": 1280, "height": 720, "fps": 30}],
...                       "options": {"Stereo Module": {"visual_preset": 3.0}}})
>>> dev["name"], st["resolution"], st["fps"], st["preset"]
('Intel RealSense D415', '1280x720', 30, '3')
>>> device_label(dev)
'Intel RealSense D415 8213'
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

__all__ = ["DEVICE_KEYS", "PRESET_OPTIONS", "device_label", "provenance"]

DEVICE_KEYS = ("name", "serial", "firmware", "sdk")
"""The keys of ``result.json``'s ``device``."""

PRESET_OPTIONS = ("visual_preset", "K4A_DEPTH_MODE")
"""Option names (last dotted part) that name a camera's depth preset."""


def _text(v: Any) -> str | None:
    if v is None or isinstance(v, Mapping | list | tuple):
        return None
    if isinstance(v, float) and v.is_integer():
        return str(int(v))
    return str(v)


def _preset(record: Mapping[str, Any]) -> str | None:
    source = record.get("source") if isinstance(record.get("source"), Mapping) else {}
    if source.get("kind") == "simulator" and isinstance(source.get("camera"), Mapping):
        return _text(source["camera"].get("name"))
    options = record.get("options") if isinstance(record.get("options"), Mapping) else {}
    groups = [options, *(v for v in options.values() if isinstance(v, Mapping))]
    for group in groups:
        for key, value in group.items():
            if str(key).rsplit(".", 1)[-1] in PRESET_OPTIONS and _text(value) is not None:
                return _text(value)
    return None


def _stream(streams: list[Mapping[str, Any]]) -> Mapping[str, Any]:
    for s in streams:
        if str(s.get("name", "")).lower().startswith("depth"):
            return s
    return streams[0] if streams else {}


def provenance(record: Mapping[str, Any] | None) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """``device`` and ``settings`` of a ``capture.json`` record (see the module docstring).

    Parameters
    ----------
    record : mapping or None
        ``capture.json``'s content, or :meth:`~depthfix.sequence.CaptureInfo.to_json`.

    Returns
    -------
    (dict or None, dict or None)
        ``None`` for both without a record.
    """
    if not isinstance(record, Mapping):
        return None, None
    dev = record.get("device") if isinstance(record.get("device"), Mapping) else {}
    device = {k: _text(dev.get(k)) for k in DEVICE_KEYS}
    streams = [dict(s) for s in record.get("streams") or () if isinstance(s, Mapping)]
    main = _stream(streams)
    w, h = main.get("width"), main.get("height")
    settings = {"resolution": f"{w}x{h}" if isinstance(w, int) and isinstance(h, int) else None,
                "fps": main.get("fps") if isinstance(main.get("fps"), int | float) else None,
                "preset": _preset(record),
                "options": dict(record.get("options") or {}) if isinstance(record.get("options"), Mapping) else {},
                "filters": [dict(f) for f in record.get("filters") or () if isinstance(f, Mapping)],
                "alignment": dict(record["alignment"]) if isinstance(record.get("alignment"), Mapping) else None,
                "streams": streams}
    return device, settings


def device_label(device: Mapping[str, Any] | None) -> str:
    """The device as one text, for grouping (``compare --by device``): name and serial, or ``""``.

    >>> device_label({"name": "simulated D415", "serial": None}), device_label(None)
    ('simulated D415', '')
    """
    if not isinstance(device, Mapping):
        return ""
    return " ".join(str(device[k]) for k in ("name", "serial") if device.get(k) not in (None, ""))
