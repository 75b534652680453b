"""The check of a sequence's ``capture.json`` record, and of it against the frames on disk.

For :mod:`depthfix.sequence`, which reads and writes the record (its keys
are listed there): :func:`validate_record` says what is malformed, one
message per key path, before any of it is used; :func:`disk_disagreement`
notes where the frames it lists and the frame folders differ.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from depthfix.captureformat import FRAMES_DIR
from depthfix.limits import DEFAULT_LIMITS, Limits

__all__ = ["disk_disagreement", "finite_number", "validate_record"]

_RECORD_KINDS: dict[str, tuple[type, ...]] = {
    "source": (dict,), "device": (dict,), "streams": (list,), "options": (dict,), "filters": (list,),
    "alignment": (dict,), "frames": (list,), "dropped": (list,), "selection": (dict,)}


def finite_number(v: Any) -> bool:
    """Whether ``v`` is a finite int or float (a bool is not a number here).

    >>> finite_number(0.5), finite_number(float("nan")), finite_number(True)
    (True, False, False)
    """
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _frame_problems(frames: list[Any], limits: Limits) -> list[str]:
    """What is malformed in ``capture.json``'s frame list (up to ten messages, then ``...``)."""
    if len(frames) > limits.max_frames:
        return [f"frames lists {len(frames):,} frames; a sequence holds at most {limits.max_frames:,}"]
    out: list[str] = []
    names: list[str] = []
    for i, f in enumerate(frames):
        if not isinstance(f, dict):
            out.append(f"frames[{i}] must be an object {{name, index, timestamp_s}}, not {type(f).__name__}")
            continue
        name = f.get("name")
        if not (isinstance(name, str) and name.isdigit() and name.isascii()):
            out.append(f"frames[{i}].name must be a frame folder name of digits (000000), not {name!r}")
        else:
            names.append(name)
        t = f.get("timestamp_s")
        if t is not None and not finite_number(t):
            out.append(f"frames[{i}].timestamp_s must be a finite number of seconds or null, not {t!r}")
        index = f.get("index")
        if index is not None and not (isinstance(index, int) and not isinstance(index, bool) and index >= 0):
            out.append(f"frames[{i}].index must be a whole number of 0 or more or null, not {index!r}")
        if len(out) >= 10:
            return [*out, "..."]
    repeated = sorted({n for n in names if names.count(n) > 1}) if len(set(names)) != len(names) else []
    if repeated:
        out.append(f"frames names {', '.join(repeated[:5])} more than once")
    return out


def validate_record(record: Mapping[str, Any], limits: Limits = DEFAULT_LIMITS) -> list[str]:
    """What is malformed in a ``capture.json`` object, one message per key path; empty if fine.

    Parameters
    ----------
    record : mapping
        The parsed ``capture.json``.
    limits : Limits
        ``max_frames``: a longer frame list is refused before it is walked.

    Returns
    -------
    list of str

    Examples
    --------
    >>> validate_record({"schema": "depthfix.capture/1", "source": {}, "device": {}, "streams": [], "options": {},
    ...                  "filters": [], "alignment": {}, "depth_scale": -1, "frames": "lots", "dropped": [],
    ...                  "selection": {}})
    ['depth_scale must be a positive finite number of metres per unit, not -1', 'frames must be a list, not str']
    """
    missing = [k for k in ("schema", *_RECORD_KINDS, "depth_scale") if k not in record]
    if missing:
        return [f"lacks {', '.join(missing)}"]
    out = []
    ds = record["depth_scale"]
    if not (finite_number(ds) and 0 < ds < 1):
        out.append(f"depth_scale must be a positive finite number of metres per unit, not {ds!r}")
    for key, kinds in _RECORD_KINDS.items():
        if not isinstance(record[key], kinds):
            out.append(f"{key} must be {'an object' if kinds == (dict,) else 'a list'}, not "
                       f"{type(record[key]).__name__}")
    if isinstance(record["frames"], list):
        out += _frame_problems(record["frames"], limits)
    return out


def disk_disagreement(record: Mapping[str, Any], names: tuple[str, ...]) -> list[str]:
    """Notes where the frames ``capture.json`` lists and the folders on disk differ."""
    listed = [f["name"] for f in record["frames"]]
    on_disk = set(names)
    missing = [n for n in listed if n not in on_disk]
    unlisted = sorted(on_disk - set(listed))
    notes = []
    if missing:
        notes.append(f"capture.json lists {len(listed)} frames but {len(missing)} of them are not on disk "
                     f"({', '.join(f'{FRAMES_DIR}/{n}' for n in missing[:5])}{', ...' if len(missing) > 5 else ''}): "
                     f"the {len(names)} frames found are evaluated")
    if unlisted:
        notes.append(f"{len(unlisted)} frame folders are not listed in capture.json "
                     f"({', '.join(f'{FRAMES_DIR}/{n}' for n in unlisted[:5])}{', ...' if len(unlisted) > 5 else ''}):"
                     " they have no recorded timestamp")
    return notes
