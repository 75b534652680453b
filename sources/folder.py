"""A depthfix capture folder (sequence or single frame) played as a source.

So a sequence saved earlier (by ``depthfix import``, ``capture`` or
``live --record``) can be replayed through ``depthfix live`` exactly like a
recording, and the import code path can be tested without any vendor format.

>>> sniff(Path("/no/such/folder"))
False
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from depthfix.camera import load_intrinsics
from depthfix.capture import COLOR_FILE, DEPTH_FILE, FRAMES_DIR, capture_files, capture_kind
from depthfix.errors import DepthfixError
from depthfix.images import read_image_file
from depthfix.pose import read_truth
from depthfix.sequence import CaptureInfo, Frame, open_sequence
from depthfix.sources.base import Listing, Source, Stream

__all__ = ["FolderSource", "list_recording", "open_recording", "sniff"]


def sniff(path: Path) -> bool:
    """Whether ``path`` is a depthfix sequence or single-frame capture folder."""
    return path.is_dir() and capture_kind(path) in ("sequence", "frame")


class FolderSource(Source):
    """The frames of a capture folder, raw depth units unchanged."""

    kind = "depthfix-folder"

    def __init__(self, path: Path) -> None:
        found = capture_files(path)
        self.path = path
        if found.kind == "sequence":
            seq = open_sequence(found)
            info = seq.info
            self._dirs = [path / FRAMES_DIR / n for n in found.frames]
            self._times = [seq.timestamp_s(k) for k in range(len(seq))]
            intr = seq.intrinsics
        elif found.kind == "frame":
            intr = load_intrinsics(found.files["intrinsics.json"])
            info = CaptureInfo(source={"kind": "depthfix-frame", "file": str(path)})
            self._dirs, self._times = [path], [None]
        else:
            raise DepthfixError(f"{path} is a {found.kind} capture, which holds no depth image to replay")
        super().__init__(intr, CaptureInfo(source={"kind": self.kind, "file": str(path),
                                                   "original": dict(info.source)},
                                           device=info.device, streams=info.streams, options=info.options,
                                           filters=info.filters, alignment=info.alignment))

    @property
    def image_counts(self) -> tuple[int, int]:
        """``(colour, depth)``: the folder's frames (the ``streams`` records count the original recording's)."""
        return len(self._dirs), len(self._dirs)

    def _frames(self) -> Iterator[Frame]:
        for i, (folder, t) in enumerate(zip(self._dirs, self._times, strict=True)):
            color = read_image_file(folder / COLOR_FILE, depth=8)
            depth = read_image_file(folder / DEPTH_FILE, depth=16)
            truth = read_truth(folder / "truth.json") if (folder / "truth.json").is_file() else None
            if depth.shape != (self.intrinsics.height, self.intrinsics.width) or color.shape[:2] != depth.shape:
                self.drop(i, t, f"frame {folder.name} is not {self.intrinsics.width}x{self.intrinsics.height}")
                continue
            yield Frame(np.ascontiguousarray(color), depth, timestamp_s=t, index=i, truth=truth)


def open_recording(path: Path, *, topics: tuple[str, str] | None = None,
                   alignment: str | None = None) -> FolderSource:
    """Open a capture folder (``topics`` and ``alignment`` do not apply and are refused)."""
    if topics is not None:
        raise DepthfixError("--topics applies to ROS bags, not to a depthfix capture folder")
    if alignment is not None:
        raise DepthfixError("a depthfix capture folder holds depth already aligned to colour",
                            hint="leave out --align")
    return FolderSource(path)


def list_recording(path: Path) -> Listing:
    """The folder's frames as one colour and one depth stream."""
    src = FolderSource(path)
    n = len(src._dirs)
    k = src.intrinsics
    streams = (Stream("color", "color", "png", k.width, k.height, src.fps, n),
               Stream("depth", "depth", "png 16-bit", k.width, k.height, src.fps, n))
    return Listing(src.kind, streams, {"color": "color", "depth": "depth"})
