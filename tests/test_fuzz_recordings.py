"""Hostile recordings: every field of a bag mutated gets a result or one ``error:`` line, never a crash.

Genuine ROS 2 bags are written at test time by rosbags (:mod:`ros_recordings`), each with one field
changed in every message of one topic: CameraInfo K, D, distortion model and size; the images'
encoding, step, size and data length; the header stamps (all equal, backwards, huge, zero); the frame
ids; and ``/tf_static`` (non-finite, zero rotation, a loop, two parents, a huge translation), for
depth aligned by the driver and depth in its own frame. Each is imported in one child process (so a
segfault fails the test instead of killing pytest), under an alarm, as :mod:`test_fuzz` does for the
command line: it must exit 0 or 2 with a first line ``error: ...``, with no traceback, no hang and no
death by a signal, and the bag must be byte for byte what it was.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from ros_recordings import LAYOUTS, _optical_edges, write_bag
from test_fuzz import _hashes, _run

from depthfix.camera import Intrinsics
from depthfix.pose import Pose

KC = Intrinsics(32, 24, 30.0, 30.5, 15.5, 11.5, depth_scale=0.001)
KD = Intrinsics(28, 20, 25.0, 25.0, 13.5, 9.5, depth_scale=0.001)
CFD = Pose(np.eye(3), np.array([15.0, 0.2, -0.3]))
LAY = LAYOUTS["realsense"]
N = 3
COLOR, INFO = LAY.color, LAY.color.rsplit("/", 1)[0] + "/camera_info"
ALIGNED, RAW = LAY.depth_aligned, LAY.depth_raw
HUGE = 1e308


def _set(**fields) -> Callable:
    def apply(msg, i):
        for name, value in fields.items():
            setattr(msg, name, value(i) if callable(value) else value)
    return apply


def _stamp(sec: Callable[[int], int], nsec: Callable[[int], int] = lambda i: 0) -> Callable:
    def apply(msg, i):
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(sec(i)), int(nsec(i))
    return apply


def _k(*values) -> Callable:
    return _set(k=np.array(values, dtype=float))


K_GOOD = (30.0, 0.0, 15.5, 0.0, 30.5, 11.5, 0.0, 0.0, 1.0)
MUTATIONS: dict[str, tuple[str, Callable]] = {
    "K nan": (INFO, _k(math.nan, *K_GOOD[1:])),
    "K inf": (INFO, _k(*K_GOOD[:4], math.inf, *K_GOOD[5:])),
    "K zero": (INFO, _k(*[0.0] * 9)),
    "K negative fx": (INFO, _k(-30.0, *K_GOOD[1:])),
    "K huge": (INFO, _k(HUGE, 0.0, HUGE, 0.0, HUGE, HUGE, 0.0, 0.0, 1.0)),
    "K principal point outside": (INFO, _k(30.0, 0.0, 1e6, 0.0, 30.5, -1e6, 0.0, 0.0, 1.0)),
    "D nan": (INFO, _set(d=np.array([math.nan, 0.0, 0.0, 0.0, 0.0]))),
    "D huge": (INFO, _set(d=np.array([HUGE, -HUGE, 0.0, 0.0, 0.0]))),
    "D 14 long": (INFO, _set(d=np.full(14, 0.01))),
    "D 1000 long": (INFO, _set(d=np.full(1000, 0.01))),
    "D empty with a model": (INFO, _set(d=np.zeros(0), distortion_model="rational_polynomial")),
    "distortion model unknown": (INFO, _set(distortion_model="fisheye62", d=np.full(5, 0.01))),
    "size zero": (INFO, _set(width=0, height=0)),
    "size huge": (INFO, _set(width=2**31 - 1, height=2**31 - 1)),
    "size doubled": (INFO, _set(width=64, height=48)),
    "colour encoding empty": (COLOR, _set(encoding="")),
    "colour encoding bayer": (COLOR, _set(encoding="bayer_rggb8")),
    "colour encoding 32FC1": (COLOR, _set(encoding="32FC1")),
    "depth encoding rgb8": (ALIGNED, _set(encoding="rgb8")),
    "depth encoding 16SC1": (ALIGNED, _set(encoding="16SC1")),
    "depth encoding 64FC1": (ALIGNED, _set(encoding="64FC1")),
    "colour step zero": (COLOR, _set(step=0)),
    "colour step short": (COLOR, _set(step=31)),
    "colour step huge": (COLOR, _set(step=2**32 - 1)),
    "depth step odd": (ALIGNED, _set(step=63)),
    "colour width huge": (COLOR, _set(width=2**31)),
    "depth height zero": (ALIGNED, _set(height=0)),
    "colour data short": (COLOR, lambda msg, i: setattr(msg, "data", msg.data[: len(msg.data) // 2])),
    "depth data empty": (ALIGNED, _set(data=np.zeros(0, np.uint8))),
    "depth data long": (ALIGNED, lambda msg, i: setattr(msg, "data", np.concatenate([msg.data, msg.data]))),
    "depth data odd": (ALIGNED, lambda msg, i: setattr(msg, "data", msg.data[:-1])),
    "stamps equal": (COLOR, _stamp(lambda i: 1_700_000_000)),
    "stamps backwards": (COLOR, _stamp(lambda i: 1_700_000_000 - i)),
    "depth stamps backwards": (ALIGNED, _stamp(lambda i: 1_700_000_000 - 10 * i)),
    "stamps huge": (COLOR, _stamp(lambda i: 2**31 - 1, lambda i: 999_999_999)),
    "stamps zero": (ALIGNED, _stamp(lambda i: 0)),
    "stamps negative": (COLOR, _stamp(lambda i: -5 - i)),
    "colour frame id empty": (COLOR, lambda msg, i: setattr(msg.header, "frame_id", "")),
    "depth frame id other": (ALIGNED, lambda msg, i: setattr(msg.header, "frame_id", "elsewhere")),
    "frame id slash": (COLOR, lambda msg, i: setattr(msg.header, "frame_id", "/" * 300)),
}
"""name: (topic, change(msg, i)) on the aligned layout."""


def _tf(change: Callable[[list], list]) -> Callable[[], list]:
    return lambda: change(_optical_edges(LAY, CFD))


TF_MUTATIONS: dict[str, Callable[[], list]] = {
    "tf none": lambda: [],
    "tf translation huge": lambda: _optical_edges(LAY, Pose(np.eye(3), np.array([1e300, 0.0, 0.0]))),
    "tf loop": _tf(lambda e: [*e, (LAY.depth_frame, LAY.base_frame, Pose.identity())]),
    "tf two parents": _tf(lambda e: [*e, ("other_link", "camera_depth_frame", Pose.identity())]),
    "tf self": _tf(lambda e: [*e, (LAY.depth_frame, LAY.depth_frame, Pose.identity())]),
    "tf duplicated": _tf(lambda e: [*e, *e]),
}
"""name: the ``/tf_static`` edges of a bag whose depth is in its own frame."""

TF_FIELDS = {"tf rotation zero": ("rotation", (0.0, 0.0, 0.0, 0.0)),
             "tf rotation nan": ("rotation", (math.nan, 0.0, 0.0, 1.0)),
             "tf rotation huge": ("rotation", (HUGE, HUGE, 0.0, 1.0)),
             "tf translation nan": ("translation", (math.nan, 0.0, 0.0)),
             "tf translation huge": ("translation", (HUGE, 0.0, 0.0))}
"""name: (field, values) written into every /tf_static transform (x, y, z[, w])."""


def _frames(size: tuple[int, int]) -> tuple[list, list]:
    h, w = size
    colors = [np.full((h, w, 3), 60 + 40 * i, np.uint8) for i in range(N)]
    depths = [np.full((h, w), 600 + i, np.uint16) for i in range(N)]
    return colors, depths


def _write_all(root: Path) -> list[Path]:
    bags = []
    colors, depths = _frames((24, 32))
    for i, (topic, change) in enumerate(MUTATIONS.values()):
        def mutate(t, j, msg, topic=topic, change=change):
            if t == topic:
                change(msg, j)
            return msg
        bags.append(write_bag(root / f"a{i:02d}", colors, depths, KC, mutate=mutate))
    raw = [d[:20, :28] for d in depths]
    for i, edges in enumerate(TF_MUTATIONS.values()):
        bags.append(write_bag(root / f"t{i:02d}", colors, raw, KC, depth_k=KD, color_from_depth=CFD,
                              tf_edges=edges()))
    for i, (field, values) in enumerate(TF_FIELDS.values()):
        def change_tf(t, j, msg, field=field, values=values):
            if t == "/tf_static":
                for tr in msg.transforms:
                    for axis, v in zip("xyzw", values, strict=False):
                        setattr(getattr(tr.transform, field), axis, float(v))
            return msg
        bags.append(write_bag(root / f"f{i:02d}", colors, raw, KC, depth_k=KD, color_from_depth=CFD,
                              mutate=change_tf))
    assert len(bags) == len(MUTATIONS) + len(TF_MUTATIONS) + len(TF_FIELDS)
    return bags


def _lines(stderr: str) -> list[str]:
    """What stderr shows, the progress lines (`import: 3/10 frames ...`) left out."""
    pieces = [p for line in stderr.split("\n") for p in line.split("\r")]
    return [p.strip() for p in pieces if p.strip() and not p.startswith("import: ")]


def _check(results: list[dict], expected: int) -> None:
    """Exit 0, or 2 with one ``error:`` line (then only its problems and hint); never a traceback or a warning."""
    assert len(results) == expected
    bad = []
    for r in results:
        lines = _lines(r["stderr"])
        refused_well = (r["rc"] == 2 and lines and lines[0].startswith("error: ")
                        and all(ln.startswith(("- ", "hint: ")) for ln in lines[1:]))
        if not (r["rc"] == 0 or refused_well) or "Traceback" in r["stderr"] or "Warning" in r["stderr"]:
            bad.append(r)
    assert not bad, "\n".join(f"{r['argv']}: {r['rc']}: {r['stderr'][-600:]}" for r in bad)


@pytest.mark.slow
def test_every_recording_field_mutated(tmp_path):
    bags = _write_all(tmp_path / "bags")
    before = {str(b): _hashes(b) for b in bags}
    cases = [["import", str(b), "--out", str(tmp_path / "out" / b.name)] for b in bags]
    cases += [["import", str(b), "--list"] for b in bags]
    results = _run(cases, tmp_path)
    _check(results, len(cases))
    assert {str(b): _hashes(b) for b in bags} == before
    imported = {Path(r["argv"][1]).name: r["rc"] for r in results if "--out" in r["argv"]}
    # what can only be refused is refused; the control cases of the fuzz must still import
    for must_refuse in ("K nan", "K zero", "D nan", "size zero", "depth encoding 16SC1", "depth data empty"):
        assert imported[f"a{list(MUTATIONS).index(must_refuse):02d}"] == 2, must_refuse
    for name in ("tf loop", "tf two parents", "tf translation huge", "tf none", "tf self"):
        assert imported[f"t{list(TF_MUTATIONS).index(name):02d}"] == 2, name
    assert imported[f"t{list(TF_MUTATIONS).index('tf duplicated'):02d}"] == 0  # a latched tree published twice
    assert all(imported[f"f{i:02d}"] == 2 for i in range(len(TF_FIELDS)))
    assert all(len(_lines(r["stderr"])[0]) < 1000 for r in results if r["rc"] == 2)
