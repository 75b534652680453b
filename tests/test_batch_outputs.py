"""evaluate-batch leaves nothing when it cannot start, never writes into ROOT, and says which recordings in ROOT it
did not read (issue 18, item 10)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from depthfix.campaign.batch import BatchOptions, evaluate_batch
from depthfix.campaign.discovery import find_captures
from depthfix.cli import main
from depthfix.errors import DepthfixError

DATA = Path(__file__).resolve().parent / "data"


def _tree(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


@pytest.fixture
def folders(tmp_path):
    """An empty ROOT and fixtures folder: the checks below come before any capture is looked for."""
    (tmp_path / "root" / "D415").mkdir(parents=True)
    (tmp_path / "bundles").mkdir()
    return tmp_path / "root", tmp_path / "bundles"


@pytest.mark.parametrize("out", ["r", "deeper/still/r"])
def test_an_unreachable_scheduler_leaves_no_results_folder(folders, tmp_path, monkeypatch, out):
    """Before: the folder and campaign.json (state running) were written, then the connection failed."""
    import depthfix.campaign.cluster as cluster

    monkeypatch.setattr(cluster, "DASK_CONNECT_TIMEOUT_S", 1.0)
    before = _tree(tmp_path)
    with pytest.raises(DepthfixError, match="cannot reach the Dask scheduler"):
        evaluate_batch(*folders, tmp_path / out, BatchOptions(executor="dask", scheduler="tcp://127.0.0.1:9",
                                                              progress=False))
    assert _tree(tmp_path) == before


@pytest.mark.parametrize("out", ["root/results", "root/D415/results", "bundles/results"])
def test_out_inside_root_or_the_fixtures_is_refused(folders, tmp_path, capsys, out):
    before = _tree(tmp_path)
    assert main(["evaluate-batch", str(folders[0]), "--fixtures", str(folders[1]), "--out", str(tmp_path / out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: the output {tmp_path / out} lies inside the input folder") and err.count("\n") == 2
    assert _tree(tmp_path) == before


def _ros2_bag(path: Path) -> Path:
    from ros_recordings import write_bag

    from depthfix.camera import Intrinsics

    k = Intrinsics(width=64, height=48, fx=60.0, fy=60.0, ppx=32.0, ppy=24.0, depth_scale=0.001)
    color = np.full((48, 64, 3), 128, np.uint8)
    depth = np.full((48, 64), 600, np.uint16)
    return write_bag(path, [color], [depth], k, storage="sqlite3")


@pytest.mark.parametrize("kind", ["realsense-bag", "ros2-folder"])
def test_recordings_in_root_are_listed_as_ignored_with_the_import_that_reads_them(small_campaign, tmp_path, kind):
    root = tmp_path / "campaign"
    shutil.copytree(small_campaign[0], root)
    where = root / "D415" / "vertical-cylinders"
    if kind == "realsense-bag":
        recording = where / "take1.bag"
        shutil.copy(DATA / "rs-2.57.7-plane.bag", recording)
    else:
        recording = _ros2_bag(where / "take1")
        assert (recording / "metadata.yaml").is_file()  # a folder holding a .db3: listed once, as the folder
    found, ignored = find_captures(root)
    assert len(found) == 4  # the captures are still found
    listed = dict((str(p), why) for p, why in ignored)
    assert list(listed) == ["D415/vertical-cylinders/take1" + (".bag" if kind == "realsense-bag" else "")]
    why = listed[str(recording.relative_to(root))]
    assert why.startswith("a recording, which evaluate-batch does not read") and "depthfix import" in why
    # the hint does what it says: the imported sequence is a capture of the campaign
    if kind == "realsense-bag":
        assert main(["import", str(recording), "--out", str(where / "010"), "--frames", "1"]) == 0
        found, _ = find_captures(root)
        assert where / "010" in [p for p, _ in found]
