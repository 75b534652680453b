r"""Paths that SQLite- and librealsense-based readers can open, whatever bytes the real path holds.

On POSIX a file name is bytes; Python keeps the bytes that are not UTF-8 as
surrogates (``os.fsdecode(b"caf\xe9") == "caf\udce9"``), and ``open`` gives
them back unchanged. Two readers cannot: rosbags opens a ROS 2 ``.db3``
through an SQLite URI (``f"file:{path}?immutable=1"``, encoded as UTF-8) and
pyrealsense2 encodes its ``str`` argument as UTF-8, so both refuse such a path
("surrogates not allowed"); the URI also misreads a ``?``, ``#`` or ``%`` in
a name. :func:`openable` gives such a path as a symbolic link with a plain
name in a private temporary folder, which the reader follows to the real
file or folder (a ROS 2 bag's ``metadata.yaml`` names its files relative to
the folder, so they resolve through the link too). The links live until the
process ends: the readers open their files lazily and reopen them to seek.
Every other path is returned as it is. The recorder of ``depthfix capture
--record`` writes through a link to its folder the same way.

>>> openable(Path("bags/run-1/metadata.yaml"))
PosixPath('bags/run-1/metadata.yaml')
>>> needs_link(Path(os.fsdecode(b"caf\xe9/rec.db3"))), needs_link(Path("50%/rec.db3")), needs_link(Path("café"))
(True, True, False)
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
import threading
from pathlib import Path

__all__ = ["needs_link", "openable", "plain_name"]

_URI_SPECIAL = "?#%"
_LOCK = threading.Lock()
_LINKS: dict[str, Path] = {}
_FOLDER: list[Path] = []


def needs_link(path: Path) -> bool:
    """Whether ``path`` holds bytes that are not UTF-8, or a character an SQLite URI reads as syntax."""
    text = os.fspath(path)
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return True
    return any(c in text for c in _URI_SPECIAL)


def plain_name(name: str) -> str:
    """``name`` with every character that is not plain ASCII or is URI syntax replaced by ``_``."""
    return "".join(c if c.isascii() and c.isprintable() and c not in _URI_SPECIAL + "/" else "_" for c in name)


def openable(path: Path) -> Path:
    """``path``, or a symbolic link to it with a plain name when :func:`needs_link` says so.

    Parameters
    ----------
    path : Path
        An existing file or folder.

    Returns
    -------
    Path
        ``path`` itself, or ``<private temporary folder>/<k>/<plain name>``
        linking to its absolute path; the same link for the same path. The
        name keeps the suffix (``.db3``, ``.bag``), which readers go by.
    """
    path = Path(path)
    if not needs_link(path):
        return path
    target = os.path.abspath(path)
    with _LOCK:
        link = _LINKS.get(target)
        if link is None:
            if not _FOLDER:
                _FOLDER.append(Path(tempfile.mkdtemp(prefix="depthfix-links-")))
                atexit.register(shutil.rmtree, _FOLDER[0], True)
            folder = _FOLDER[0] / str(len(_LINKS))
            folder.mkdir()
            link = folder / (plain_name(path.name) or "recording")
            os.symlink(os.fsencode(target), os.fsencode(link))
            _LINKS[target] = link
    return link
