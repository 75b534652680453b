r"""JSON in and out: plain values, canonical text, objects read with clear errors.

Every JSON file depthfix writes goes through :func:`dumps` (indented, keys
sorted, so the same content gives the same bytes), with values made plain by
:func:`plain` (numpy scalars and arrays to Python, non-finite floats to
``null``). Every JSON object depthfix reads goes through :func:`read_object`,
which turns a missing, unreadable, malformed, too deeply nested or wrongly
typed file into one :class:`~depthfix.errors.DepthfixError`.

>>> import numpy as np
>>> plain({"a": np.float32(0.5), "b": [np.int64(2), float("nan")]})
{'a': 0.5, 'b': [2, None]}
>>> dumps({"b": 1, "a": 2.0})
'{\n  "a": 2.0,\n  "b": 1\n}\n'
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from depthfix.errors import DepthfixError

__all__ = ["dumps", "loads_object", "plain", "read_object", "write_json"]

_MAX_JSON_BYTES = 200_000_000


def plain(obj: Any, digits: int | None = None) -> Any:
    """``obj`` with only JSON types: dicts with str keys, lists, str, int, float, bool, None.

    Parameters
    ----------
    obj : object
        Nested mappings, sequences, numpy arrays and scalars.
    digits : int, optional
        Round floats to this many decimals (and -0.0 to 0.0).
    """
    if isinstance(obj, Mapping):
        return {str(k): plain(v, digits) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [plain(v, digits) for v in obj]
    if isinstance(obj, np.ndarray):
        return plain(obj.tolist(), digits)
    if isinstance(obj, bool | np.bool_):
        return bool(obj)
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        f = float(obj)
        if not math.isfinite(f):
            return None
        if digits is not None:
            f = round(f, digits)
        return 0.0 if f == 0 else f
    if obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot write a {type(obj).__name__} as JSON")


def dumps(obj: Any) -> str:
    """Canonical JSON text: two-space indent, sorted keys, a final newline."""
    return json.dumps(plain(obj), indent=2, sort_keys=True, allow_nan=False) + "\n"


def write_json(path: str | Path, obj: Any) -> None:
    """Write :func:`dumps` text to ``path`` (inside a temporary output folder or via atomic writes)."""
    Path(path).write_text(dumps(obj), encoding="utf-8")


def read_object(path: str | Path, what: str = "JSON file", required: Iterable[str] = (),
                hint: str | None = None) -> dict[str, Any]:
    """Read a JSON object, refusing anything else with one clear error.

    Parameters
    ----------
    path : path
    what : str
        What the file is, for messages (``"intrinsics"``).
    required : iterable of str
        Keys that must be present.
    hint : str, optional
        How to fix a missing key.

    Raises
    ------
    DepthfixError
        A missing or unreadable file, invalid JSON (including numbers too long
        to convert and nesting too deep to parse), a value that is not an
        object, or missing keys.
    """
    path = Path(path)
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise DepthfixError(f"{what} {path} not found") from None
    except OSError as exc:
        raise DepthfixError(f"cannot read {what} {path}: {exc.strerror or exc}") from None
    if size > _MAX_JSON_BYTES:
        raise DepthfixError(f"{what} {path} is {size:,} bytes; at most {_MAX_JSON_BYTES:,}")
    try:
        text = path.read_bytes()
    except OSError as exc:
        raise DepthfixError(f"cannot read {what} {path}: {exc.strerror or exc}") from None
    data = loads_object(text, f"{what} {path}")
    missing = [k for k in required if k not in data]
    if missing:
        raise DepthfixError(f"{what} {path} lacks {', '.join(missing)}", hint=hint)
    return data


def loads_object(text: str | bytes, what: str = "JSON text") -> dict[str, Any]:
    """Parse a JSON object already read (an attachment, a file's bytes), refusing anything else.

    Parameters
    ----------
    text : str or bytes
        UTF-8 JSON.
    what : str
        What it is, for messages (``"calibration.json attachment"``).

    Raises
    ------
    DepthfixError
        Text that is not UTF-8, invalid JSON (including numbers too long to
        convert and nesting too deep to parse), or a value that is not an object.
    """
    try:
        data = json.loads(text.decode("utf-8") if isinstance(text, bytes) else text)
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError, ValueError) as exc:
        reason = "nested too deeply" if isinstance(exc, RecursionError) else str(exc)
        raise DepthfixError(f"cannot read {what}: {reason}", hint="it must be a JSON object") from None
    if not isinstance(data, dict):
        raise DepthfixError(f"{what} must be a JSON object, not a {type(data).__name__}")
    return data
