"""Recordings under a folder whose name is not UTF-8 (or holds SQLite URI syntax) are read like any other.

Oracles: the frames planted in the recordings (ROS 2 bags written by rosbags, RealSense ``.db3`` written by
librealsense's own recorder), compared exactly; and the folder's listing, unchanged by the reading.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import rs_recordings as rsr
from ros_recordings import write_bag

from depthfix.camera import Intrinsics
from depthfix.cli import main
from depthfix.sequence import read_sequence
from depthfix.sources import open_recording, rsbag
from depthfix.sources.pathlinks import needs_link, openable

KC = Intrinsics(64, 48, 60.0, 61.0, 31.7, 23.2, depth_scale=0.001)
FOLDERS = {"latin-1": b"caf\xe9", "not UTF-8 and URI syntax": b"run 50%#\xff?"}


def _odd(tmp_path: Path, name: bytes) -> Path:
    folder = Path(os.fsdecode(os.fsencode(tmp_path) + b"/" + name))
    folder.mkdir()
    assert needs_link(folder)
    return folder


def _listing(folder: Path) -> list[tuple[str, int]]:
    return sorted((str(p.relative_to(folder)), p.stat().st_size) for p in folder.rglob("*"))


@pytest.mark.parametrize("name", list(FOLDERS))
def test_a_ros2_sqlite3_bag_under_such_a_folder(name, tmp_path, rng):
    folder = _odd(tmp_path, FOLDERS[name])
    colors = [rng.integers(0, 256, (48, 64, 3), dtype=np.uint8) for _ in range(3)]
    depths = [rng.integers(300, 3000, (48, 64), dtype=np.uint16) for _ in range(3)]
    # rosbags' writer opens the .db3 through an SQLite URI too (a "?" would cut it): write beside, then move it in
    bag = folder / "rec"
    shutil.move(write_bag(tmp_path / "rec", colors, depths, KC, storage="sqlite3"), bag)
    before = _listing(folder)
    with open_recording(bag) as src:
        frames = list(src.frames())
    assert len(frames) == 3
    for f, c, d in zip(frames, colors, depths, strict=True):
        np.testing.assert_array_equal(f.color, c)
        np.testing.assert_array_equal(f.depth, d)
    assert main(["import", str(bag), "--out", str(tmp_path / "seq")]) == 0
    assert len(read_sequence(tmp_path / "seq")) == 3
    assert _listing(folder) == before  # read, never written to


@pytest.mark.parametrize("name", list(FOLDERS))
def test_a_realsense_db3_under_such_a_folder(name, tmp_path):
    folder = _odd(tmp_path, FOLDERS[name])
    # librealsense's recorder itself takes UTF-8 paths only: record beside, then move the file in
    rec = folder / "raw.db3"
    shutil.move(rsr.write_raw(tmp_path / "raw.db3"), rec)
    before = _listing(folder)
    depths, colors = rsr.raw_frames(5)
    with open_recording(rec) as src:  # found by sniffing (SQLite), played by pyrealsense2
        assert src.kind == "realsense-db3"
        frames = list(src.frames())
    assert [f.index for f in frames] == [1, 2, 3, 4]  # frame 5 has timestamp 0 (rs_recordings.write_raw)
    for f in frames:
        np.testing.assert_array_equal(f.depth, depths[f.index - 1])
        np.testing.assert_array_equal(f.color, colors[f.index - 1])
    with rsbag.open_recording(rec) as src:  # the rosbags reader of RealSense files (through SQLite)
        assert [f.index for f in src.frames()] == [1, 2, 3, 4]
    assert _listing(folder) == before


def test_a_plain_path_is_not_linked_and_a_link_is_made_once(tmp_path):
    assert openable(tmp_path / "plain.db3") == tmp_path / "plain.db3"
    odd = _odd(tmp_path, b"caf\xe9")
    link = openable(odd)
    assert link == openable(odd) and not needs_link(link) and link.name == "caf_"
    assert os.path.samefile(link, odd)
