"""Loaded bundles kept by path and content, so that repeated loads pay once.

:func:`depthfix.bundle.load_bundle` verifies a bundle (its structure, its
integrity hash, every file's SHA-256), and the evaluator then builds the
bundle's distance structures and loads its reference mesh on first use, all
held by the :class:`~depthfix.bundle.Bundle` object. A notebook that calls
``load()`` or ``evaluate()`` on the same bundle again gets the same object
back, so it pays for all of that once.

A bundle is returned from the cache only when

- its folder resolves to the same path and it is loaded with the same
  :class:`~depthfix.limits.Limits`;
- ``fixture.json``'s bytes have the same SHA-256 (the file lists every other
  file's SHA-256, so this names the bundle's whole content);
- every file it lists has the same device, inode, size and modification time
  as when it was verified (a file edited or replaced since is hashed again, and
  refused if it no longer matches).

Up to :data:`CACHE_SIZE` bundles are kept, the least recently used dropped
first. The cached :class:`~depthfix.bundle.Bundle` is shared: treat its
``meta`` as read-only.

>>> from depthfix.limits import DEFAULT_LIMITS
>>> clear()
>>> lookup(Path("no/such/bundle"), DEFAULT_LIMITS, "0" * 64) is None
True
"""

from __future__ import annotations

import os
import threading
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from depthfix.limits import Limits

__all__ = ["CACHE_SIZE", "clear", "lookup", "remember"]

CACHE_SIZE = 8
"""How many verified bundles are kept."""

_Stat = tuple[str, int, int, int, int]


@dataclass(frozen=True)
class _Entry:
    digest: str
    stats: tuple[_Stat, ...]
    bundle: Any


_ENTRIES: OrderedDict[tuple[str, Limits], _Entry] = OrderedDict()
_LOCK = threading.Lock()


def _key(root: Path, limits: Limits) -> tuple[str, Limits]:
    return os.path.realpath(root), limits


def _stats(paths: Mapping[str, Path]) -> tuple[_Stat, ...] | None:
    """``(name, device, inode, size, mtime_ns)`` of each file, or None when one cannot be read."""
    out = []
    for name in sorted(paths):
        try:
            st = os.stat(paths[name])
        except OSError:
            return None
        out.append((name, st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns))
    return tuple(out)


def lookup(root: Path, limits: Limits, digest: str) -> Any | None:
    """The bundle verified earlier at ``root`` with ``fixture.json`` of SHA-256 ``digest``, if nothing changed.

    Parameters
    ----------
    root : Path
        The bundle folder.
    limits : Limits
        The limits it is loaded with.
    digest : str
        Hex SHA-256 of its ``fixture.json`` bytes now.

    Returns
    -------
    Bundle or None
        None when it was not loaded before, or a file changed since.
    """
    key = _key(root, limits)
    with _LOCK:
        entry = _ENTRIES.get(key)
    if entry is None or entry.digest != digest:
        return None
    if _stats({name: Path(root) / name for name, *_ in entry.stats}) != entry.stats:
        with _LOCK:
            _ENTRIES.pop(key, None)
        return None
    with _LOCK:
        if key in _ENTRIES:
            _ENTRIES.move_to_end(key)
    return entry.bundle


def remember(root: Path, limits: Limits, digest: str, paths: Mapping[str, Path], bundle: Any) -> None:
    """Keep a bundle just verified, with the state of the files it was verified from.

    Parameters
    ----------
    root : Path
        The bundle folder.
    limits : Limits
    digest : str
        Hex SHA-256 of ``fixture.json``'s bytes as verified.
    paths : mapping of str to Path
        ``fixture.json`` and every file the bundle lists, by name.
    bundle : Bundle
    """
    stats = _stats(paths)
    if stats is None:
        return
    with _LOCK:
        _ENTRIES[_key(root, limits)] = _Entry(digest, stats, bundle)
        _ENTRIES.move_to_end(_key(root, limits))
        while len(_ENTRIES) > CACHE_SIZE:
            _ENTRIES.popitem(last=False)


def clear() -> None:
    """Forget every cached bundle."""
    with _LOCK:
        _ENTRIES.clear()
