"""End-to-end helpers: simulated frames of a fixture, evaluated through the command line."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from depthfix.atomic import atomic_directory
from depthfix.capture import write_capture
from depthfix.pose import Pose

RMSE_REL = 0.03  # the figure: an imported frame's rmse_mm within 3 % of its source frame's


def render(bundle: Path, camera, *, noise: str, seed: int, depth_scale: float, shift_mm=(0.0, 0.0)):
    from depthfix.simulator import render_capture

    return render_capture(bundle, camera=camera, noise=noise, seed=seed, depth_scale=depth_scale, shift_mm=shift_mm)


def raw_depth(capture) -> np.ndarray:
    units = np.nan_to_num(capture.depth_mm, nan=0.0) / (capture.intrinsics.depth_scale * 1000.0)
    return np.where((units > 0) & (units <= 65535), np.rint(units), 0).astype(np.uint16)


def evaluate(capture_folder: Path, bundle: Path, frame: int | None = None) -> float:
    args = [sys.executable, "-m", "depthfix.cli", "evaluate", str(capture_folder), "--fixture", str(bundle), "--json"]
    if frame is not None:
        args += ["--frame", str(frame)]
    p = subprocess.run(args, capture_output=True, encoding="utf-8", timeout=300)
    assert p.returncode == 0, p.stderr
    return float(json.loads(p.stdout)["metrics"]["totals"]["rmse_mm"])


def evaluate_capture(capture, folder: Path, bundle: Path) -> float:
    with atomic_directory(folder, force=False) as tmp:
        write_capture(tmp, capture.color, capture.depth_mm, capture.intrinsics, capture.truth)
    return evaluate(folder, bundle)


def import_and_evaluate(recording: Path, out: Path, bundle: Path) -> float:
    p = subprocess.run([sys.executable, "-m", "depthfix.cli", "import", str(recording), "--out", str(out)],
                       capture_output=True, encoding="utf-8", timeout=300)
    assert p.returncode == 0, p.stderr
    return evaluate(out, bundle, frame=0)


def color_from_depth(color_capture, depth_capture) -> Pose:
    """The rigid map from the depth camera's frame to the colour camera's, from the two true poses."""
    c, d = color_capture.truth.pose, depth_capture.truth.pose
    R = c.R_camera_from_fixture @ d.R_camera_from_fixture.T
    return Pose(R, c.t_camera_from_fixture_mm - R @ d.t_camera_from_fixture_mm)


def camera_like(base: str, **changes):
    from depthfix.simulator import load_camera

    return dataclasses.replace(load_camera(base), **changes)


def distance_method_of(result, bundle) -> str:
    """Which distance method (analytic or mesh) a full evaluation used: the pipeline picks it, and a fast path
    must use the same one to agree with it."""
    from depthfix.evaluator.cropping import crop_box
    from depthfix.evaluator.references.distance import signed_distances

    box = crop_box(bundle, 3.0)
    for method in ("analytic", "mesh"):
        d = signed_distances(result.points_mm, bundle, box=box, method=method)
        if np.allclose(d.signed_mm, result.signed_mm, rtol=0, atol=1e-12):
            return method
    raise AssertionError("the full evaluation's distances are neither method's")
