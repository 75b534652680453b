"""The ``capture.json`` record a simulated capture carries: which (simulated) camera made it.

Light on purpose: the evaluator calls :func:`simulated_info` for every
simulated frame it evaluates, and must not import the renderer to do so.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from depthfix.sequence import CaptureInfo

__all__ = ["simulated_info"]


def simulated_info(record: Mapping[str, Any], n: int = 1) -> CaptureInfo:
    """The ``capture.json`` record of a simulated capture, from what its ``truth.json`` records.

    The device names the camera preset (``simulated D415``); its SDK is the
    simulator's version. A simulated sequence's ``capture.json`` holds this
    record; the evaluator makes the same one from a single simulated frame's
    ``truth.json``, so both name their camera alike.

    Parameters
    ----------
    record : mapping
        :meth:`Setup.record` (``camera``, ``noise``, ``placement``, ``bundle``,
        ``seed``, ``simulator``, and ``blur`` when there is one: it becomes
        the record's filter), as ``truth.json`` holds it.
    n : int
        Frames (the seeds ``seed`` to ``seed + n - 1``).

    Returns
    -------
    CaptureInfo

    Examples
    --------
    >>> info = simulated_info({"camera": {"name": "D415", "width": 1280, "height": 720, "fps": 30.0},
    ...                        "seed": 0, "simulator": {"name": "depthfix.simulator", "version": "1"}})
    >>> info.device["name"], info.device["sdk"], info.streams[1]["width"]
    ('simulated D415', 'depthfix.simulator 1', 1280)
    """
    cam = record.get("camera") if isinstance(record.get("camera"), Mapping) else {}
    sim = record.get("simulator") if isinstance(record.get("simulator"), Mapping) else {}
    seed = record.get("seed")
    name = cam.get("name")
    blur = record.get("blur")  # a lateral blur after the noise is the camera's filter
    source = {"kind": "simulator", "camera": dict(cam), "noise": record.get("noise"),
              "placement": record.get("placement"), "bundle": record.get("bundle"), "seed": seed,
              "seeds": [int(seed) + i for i in range(n)] if isinstance(seed, int) else None,
              "simulator": dict(sim)}
    sdk = " ".join(str(sim[k]) for k in ("name", "version") if sim.get(k) is not None) or None
    streams = tuple({"name": s, "width": cam.get("width"), "height": cam.get("height"), "fps": cam.get("fps"),
                     "format": f} for s, f in (("color", "rgb8"), ("depth", "z16")))
    return CaptureInfo(source=source, device={"name": f"simulated {name}" if name else "simulated camera",
                                              "serial": None, "firmware": None, "sdk": sdk},
                       streams=streams, options={}, filters=(dict(blur),) if isinstance(blur, Mapping) else (),
                       alignment={"method": "rendered in the colour frame"})
