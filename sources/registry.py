"""The registry of source formats: one entry per format, found by sniffing the file.

Adding a format is one module with three functions and one entry here:

``sniff(path) -> bool``
    Whether the recording at ``path`` is this format (cheap: a header or the
    topic names, never the frames).
``open_recording(path, *, topics=None) -> Source``
    The recording as a :class:`~depthfix.sources.base.Source`.
``list_recording(path) -> Listing``
    The streams or topics found and which would be chosen.

Formats are tried in order; the first whose ``sniff`` says yes reads the
file. A format that needs an optional extra names it when the extra is
missing (``pip install 'depthfix[realsense]'``).

>>> [f.name for f in FORMATS][:1]
['sequence']
>>> find_format(Path("no/such/file.xyz"))
Traceback (most recent call last):
...
depthfix.errors.DepthfixError: recording no/such/file.xyz not found
"""

from __future__ import annotations

import importlib
import os
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

from depthfix.errors import DepthfixError
from depthfix.sources.base import Listing, Source

__all__ = ["FORMATS", "SourceFormat", "check_sqlite", "find_format", "list_recording", "open_recording"]


@dataclass(frozen=True)
class SourceFormat:
    """A recording format depthfix reads.

    Attributes
    ----------
    name : str
        Short name (``realsense``, ``ros``, ``kinect``).
    description : str
        One line, for ``depthfix import --help``.
    module : str
        The module with ``sniff``, ``open_recording`` and ``list_recording``.
    extra : str or None
        The pip extra the module needs (``realsense``, ``kinect``).
    requires : tuple of str
        Modules that extra provides; when one is missing, the format is
        reported as needing the extra.
    """

    name: str
    description: str
    module: str
    extra: str | None = None
    requires: tuple[str, ...] = ()

    def available(self) -> bool:
        """Whether the modules this format needs can be imported."""
        import importlib.util

        return all(importlib.util.find_spec(m) is not None for m in self.requires)

    def load(self) -> ModuleType:
        """The reader module; a missing extra is a :class:`DepthfixError` naming it."""
        if not self.available():
            raise DepthfixError(f"reading {self.description} needs the {self.extra!r} extra",
                                hint=f"pip install 'depthfix[{self.extra}]'")
        return importlib.import_module(self.module)


FORMATS: tuple[SourceFormat, ...] = (
    SourceFormat("sequence", "a depthfix sequence or capture folder", "depthfix.sources.folder"),
    SourceFormat("realsense", "a RealSense .bag or .db3 recording, through pyrealsense2",
                 "depthfix.sources.realsense", extra="realsense", requires=("pyrealsense2",)),
    SourceFormat("realsense-rosbags", "a RealSense .bag or .db3 recording, through rosbags (no pyrealsense2)",
                 "depthfix.sources.rsbag"),
    SourceFormat("ros", "a ROS 1 .bag or ROS 2 bag (folder, .db3 or .mcap) from any camera driver",
                 "depthfix.sources.ros"),
    SourceFormat("kinect", "an Azure Kinect .mkv (k4arecorder)", "depthfix.sources.kinect", extra="kinect",
                 requires=("av",)),
)


def check_sqlite(path: Path) -> None:
    """Refuse a damaged SQLite recording (a ``.db3``, or one inside a ROS 2 bag folder) before it is read.

    RealSense's and rosbag2's readers skip what they cannot parse, so a
    damaged file would read as one with no frames. SQLite's own
    ``PRAGMA quick_check`` (every page's structure, read-only, ``immutable``
    so no journal is written beside the input) says what it is.

    Raises
    ------
    DepthfixError
        The file is not a database or fails the check.
    """
    import sqlite3
    from urllib.parse import quote

    files = sorted(path.glob("*.db3")) if path.is_dir() else [path] if path.suffix == ".db3" else []
    for f in files:
        if not f.is_file():
            continue
        uri = "file:" + quote(os.fsencode(f.resolve())) + "?mode=ro&immutable=1"
        try:
            with open(f, "rb") as fh:
                if fh.read(16) != b"SQLite format 3\0":
                    raise sqlite3.DatabaseError("file is not a database (no SQLite header)")
            con = sqlite3.connect(uri, uri=True)
            try:
                rows = con.execute("PRAGMA quick_check(5)").fetchall()
            finally:
                con.close()
            bad = [ln.strip() for r in rows if r and r[0] != "ok" for ln in str(r[0]).splitlines()
                   if ln.strip() and not ln.startswith("***")]
        except (sqlite3.Error, OSError) as exc:
            bad = [str(exc)]
        if bad:
            found = f"{bad[0][:200]}" + (f" (and {len(bad) - 1} more problems)" if len(bad) > 1 else "")
            raise DepthfixError(f"recording {f} is truncated or corrupt: SQLite's integrity check reports {found}",
                                hint="copy it again from the machine that recorded it, or record again (ros2 bag "
                                     "reindex rebuilds a bag's metadata.yaml, not a damaged .db3)")


def find_format(path: Path) -> SourceFormat:
    """The first format whose ``sniff`` accepts ``path``.

    Raises
    ------
    DepthfixError
        A missing path, or one no format reads (naming the formats known).
    """
    if not path.exists():
        raise DepthfixError(f"recording {path} not found")
    check_sqlite(path)
    needing: list[SourceFormat] = []
    for fmt in FORMATS:
        if not fmt.available():
            needing.append(fmt)
            continue
        if importlib.import_module(fmt.module).sniff(path):
            return fmt
    hint = "depthfix reads " + "; ".join(f.description for f in FORMATS)
    if needing:
        hint += "; install " + ", ".join(f"'depthfix[{f.extra}]' for {f.description}" for f in needing)
    raise DepthfixError(f"{path} is no recording depthfix can read", hint=hint)


def open_recording(path: str | Path, *, topics: tuple[str, str] | None = None,
                   alignment: str | None = None) -> Source:
    """Open a recording of any registered format.

    Parameters
    ----------
    path : path
        A file, or a folder (a ROS 2 bag, a depthfix sequence).
    topics : (color, depth), optional
        Override the automatic choice of streams or topics.
    alignment : str, optional
        How depth is aligned to colour when the recording holds it unaligned: ``nearest``, ``rs_align``
        (librealsense's rule) or, through pyrealsense2, ``rs.align``. None: the format's default
        (``rs.align`` for RealSense files read with pyrealsense2, ``rs_align`` without it, ``nearest``
        for ROS bags and Kinect recordings).
    """
    path = Path(path)
    extra = {} if alignment is None else {"alignment": alignment}
    return find_format(path).load().open_recording(path, topics=topics, **extra)


def list_recording(path: str | Path) -> Listing:
    """The streams or topics of a recording and what :func:`open_recording` would choose."""
    path = Path(path)
    return find_format(path).load().list_recording(path)
