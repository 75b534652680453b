"""The worked examples (script, TOML, mesh): valid bundles, features where declared, metrics per feature."""

from __future__ import annotations

from pathlib import Path

import igl
import numpy as np
import pytest
import trimesh

from depthfix.bundle import load_bundle
from depthfix.tolerances import DEFAULT_TOLERANCES

PLACE_MM = DEFAULT_TOLERANCES.chordal_deviation_mm  # declared place vs reference mesh: 0.01 mm
# Noise-free registration moves the points by about 0.0002 mm at 610 mm (the README's pose error); a margin of 5x.
POSE_FLOOR_MM = 0.001
FLOAT_MM = 1e-6  # float32 vertices of reference.ply
EXAMPLES = Path(__file__).resolve().parents[1] / "fixtures" / "examples"
FILES = ["cable_bundle.py", "fruit.toml", "leaf.stl"]


def _on_axis(p, c, a):
    rel = p - np.asarray(c)
    h = rel @ np.asarray(a)
    return h, np.linalg.norm(rel - np.outer(h, a), axis=1)


def _distance(kind, params, p, normals):
    """Distance of points to the declared primitive's surface, mm; computed here from the params alone."""
    q = params
    if kind == "sphere":
        return np.abs(np.linalg.norm(p - q["center_mm"], axis=1) - q["radius_mm"])
    if kind == "cylinder":
        h, rho = _on_axis(p, q["center_mm"], q["axis"])
        side = np.abs(rho - q["radius_mm"])
        cap = np.abs(np.abs(h) - q["length_mm"] / 2) + np.maximum(rho - q["radius_mm"], 0)
        return np.minimum(side, cap)
    if kind == "cone":
        h, rho = _on_axis(p, q["base_center_mm"], q["axis"])
        r1, r2, height = q["radius1_mm"], q["radius2_mm"], q["height_mm"]
        slope = (r2 - r1) / height
        side = np.abs(rho - (r1 + slope * h)) / np.sqrt(1 + slope**2)
        base = np.abs(h) + np.maximum(rho - r1, 0)
        top = np.abs(h - height) + np.maximum(rho - r2, 0)
        return np.minimum(side, np.minimum(base, top))
    if kind == "torus":
        h, rho = _on_axis(p, q["center_mm"], q["axis"])
        return np.abs(np.hypot(rho - q["major_radius_mm"], h) - q["minor_radius_mm"])
    if kind in ("box", "plate"):
        if kind == "plate":
            n = np.asarray(q["normal"])
            centre = np.asarray(q["center_mm"]) - q["thickness_mm"] / 2 * n
            u = np.cross([0.0, 1.0, 0.0], n)
            axes = np.array([u / np.linalg.norm(u), [0.0, 1.0, 0.0], n])
            size = np.array([*q["size_mm"], q["thickness_mm"]])
        else:
            centre, axes, size = np.asarray(q["center_mm"]), np.asarray(q["axes"]), np.asarray(q["size_mm"])
        local = np.abs((p - centre) @ axes.T) - size / 2
        return np.abs(local.max(axis=1))  # 0 on the box's surface
    raise AssertionError(kind)


@pytest.mark.slow
@pytest.mark.parametrize("file", FILES)
def test_example_builds_a_valid_bundle_with_features_where_declared(example_bundle, file):
    b = load_bundle(example_bundle(file))  # verifies every file's hash
    assert b.meta["generator"]["definition"] == file
    mesh, labels = b.reference, b.face_labels
    assert {f.face_label for f in b.features} <= set(np.unique(labels))
    worst = 0.0
    source = trimesh.load(EXAMPLES / file, force="mesh") if file.endswith(".stl") else None
    for f in b.features:
        tris = np.flatnonzero(labels == f.face_label)
        faces = mesh.faces[tris]
        probes = np.concatenate((mesh.vertices[np.unique(faces)], mesh.vertices[faces].mean(axis=1)))
        if f.kind == "mesh":
            d2, _, _ = igl.point_mesh_squared_distance(probes, source.vertices, source.faces.astype(np.int64))
            d = np.sqrt(d2)
            np.testing.assert_allclose(mesh.vertices[np.unique(faces)].min(axis=0), f.params["bbox_min_mm"],
                                       atol=PLACE_MM)
        else:
            d = _distance(f.kind, f.params, probes, None)
        worst = max(worst, float(d.max()))
        assert d.max() <= PLACE_MM, (f.label, float(d.max()))
    print(f"{file}: {len(b.features)} features, largest distance to the declared surface {worst:.4f} mm")
    stl = trimesh.load_mesh(b.path("pattern.stl"))
    assert stl.is_watertight and stl.body_count == 1


@pytest.mark.slow
@pytest.mark.parametrize("file", FILES)
def test_example_features_get_metrics_in_a_simulated_capture(example_bundle, file):
    from depthfix.evaluator import evaluate
    from depthfix.simulator import render_capture

    b = load_bundle(example_bundle(file))
    capture = render_capture(b, camera="D415", distance_mm=610.0, noise="none")
    result = evaluate(capture, b)
    per = {f["label"]: f for f in result.metrics["features"]}
    assert set(per) == {f.label for f in b.features}
    # The capture is noise-free and unquantised: each pixel's point lies on the reference mesh, within the mesh's
    # measured sag of the exact surface the evaluator measures to, so a point's error is at most how far the
    # registration moved it, |p_registered - p_true| (p_true: through the truth), plus that sag.
    sag = b.meta["reference_mesh"]["max_sag_mm"]
    true = capture.truth.pose.to_fixture(result.pose.to_camera(result.points_mm))
    moved = np.linalg.norm(result.points_mm - true, axis=1)
    assert float(np.sqrt(np.mean(moved**2))) <= POSE_FLOOR_MM  # measured 0.0001-0.0005 mm here
    labels = {f.face_label: f.label for f in b.features}
    for label, m in per.items():
        assert m["points"] > 0 and m["expected_pixels"] > 0, label
        mine = np.array([labels.get(int(k)) == label for k in result.labels])
        assert m["rmse_mm"] <= float(np.sqrt(np.mean(moved[mine] ** 2))) + sag + FLOAT_MM, (label, m["rmse_mm"])
        assert 0.5 < m["density_px_per_mm2"] < 3.0, label


@pytest.mark.slow
def test_a_mesh_pattern_bundle_is_reproducible(example_bundle, tmp_path):
    from depthfix.generator import build_bundle
    from depthfix.hashing import sha256_file

    first = example_bundle("leaf.stl")
    again = build_bundle(EXAMPLES / "leaf.stl", tmp_path)
    assert {p.name: sha256_file(p) for p in first.iterdir()} == {p.name: sha256_file(p) for p in again.iterdir()}
    assert "FACE" in (again / "fixture.step").read_text()[:2_000_000]  # the faceted pattern is in the STEP
