import igl
import numpy as np
import pytest
import trimesh

from depthfix import load_bundle
from depthfix.evaluator.cropping import CropBox, crop_box
from depthfix.evaluator.references.distance import reference_surfaces, signed_distances

DIST_MM = 1e-9
VERTEX_MM = 1e-5  # float32 vertices of reference.ply
BUILTINS = ["vertical-cylinders", "horizontal-cylinders", "angled-plates", "spheres"]
EXAMPLES = ["cable_bundle.py", "fruit.toml", "leaf.stl"]


def _brute_force(points, mesh):
    """Naive closest point over every triangle (trimesh's exact triangle routine)."""
    tri = mesh.triangles
    best = np.full(len(points), np.inf)
    face = np.zeros(len(points), int)
    for f in range(len(tri)):
        c = trimesh.triangles.closest_point(np.repeat(tri[f:f + 1], len(points), axis=0), points)
        d = np.linalg.norm(points - c, axis=1)
        better = d < best
        best[better], face[better] = d[better], f
    return best, face


def test_mesh_distances_match_brute_force_and_sign(rng):
    box_mesh = trimesh.creation.box((40, 40, 10))  # z from -5 to 5
    cyl = trimesh.creation.cylinder(radius=4, height=30, sections=24)
    cyl.apply_translation([0, 0, 21])  # z from 6 to 36: a separate solid above the box
    far = trimesh.creation.box((5, 5, 5))
    far.apply_translation([100, 0, 0])
    mesh = trimesh.util.concatenate([box_mesh, cyl, far])
    labels = np.concatenate([np.zeros(len(box_mesh.faces)), np.ones(len(cyl.faces)),
                             np.full(len(far.faces), 2)]).astype(int)
    box = CropBox(np.array([-25.0, -25.0, -8.0]), np.array([25.0, 25.0, 40.0]))
    pts = rng.uniform(box.min_mm, box.max_mm, (400, 3))
    got = signed_distances(pts, mesh, labels, box=box)
    naive, _ = _brute_force(pts, mesh)
    np.testing.assert_allclose(np.abs(got.signed_mm), naive, atol=DIST_MM)
    # the sign is right beside edges and corners too (pseudonormals), not only over faces
    inside = mesh.contains(pts)
    assert np.all(got.signed_mm[inside] <= 0) and np.all(got.signed_mm[~inside] >= 0)
    np.testing.assert_array_equal(got.label, labels[got.face])
    d = signed_distances(np.array([[12.0, -12.0, 7.0], [21.0, 21.0, 6.0]]), mesh, labels, box=box)
    np.testing.assert_allclose(d.signed_mm, [2.0, np.sqrt(3.0)], atol=DIST_MM)  # over a face; off a corner
    assert d.label.tolist() == [0, 0]


def _near_features(b, rng, per_feature=1500, offset_mm=1.5):
    """Points around every feature's faces and around every edge where the label changes."""
    mesh, labels = b.reference, b.face_labels
    pts = []
    for f in b.features:
        sub = mesh.submesh([np.flatnonzero(labels == f.face_label)], append=True)
        p, face = trimesh.sample.sample_surface(sub, per_feature, seed=int(rng.integers(1 << 31)))
        pts.append(p + sub.face_normals[face] * rng.uniform(-offset_mm, offset_mm, (len(p), 1)))
    welded = mesh.copy()
    welded.merge_vertices()  # reference.ply splits vertices at label seams; weld them to find the seams
    adj = welded.face_adjacency
    change = labels[adj[:, 0]] != labels[adj[:, 1]]
    edges = welded.face_adjacency_edges[change]
    feature = np.isin(labels[adj[change]], b.feature_face_labels).any(axis=1)
    edges = edges[feature]
    pick = edges[rng.integers(0, len(edges), 4000)]
    s = rng.random((len(pick), 1))
    on_edge = welded.vertices[pick[:, 0]] * s + welded.vertices[pick[:, 1]] * (1 - s)
    ball = rng.normal(size=on_edge.shape)
    ball *= (rng.random((len(ball), 1)) ** (1 / 3) / np.linalg.norm(ball, axis=1, keepdims=True))
    return np.concatenate(pts), on_edge + ball


def _restricted(b, points, label):
    sel = b.face_labels == label
    sq, _, _ = igl.point_mesh_squared_distance(points, np.asarray(b.reference.vertices, float),
                                               np.asarray(b.reference.faces[sel], np.int64))
    return np.sqrt(sq)


@pytest.mark.slow
@pytest.mark.parametrize("name", BUILTINS + EXAMPLES)
def test_analytic_and_mesh_paths_agree_within_the_sag(name, bundle_dir, example_bundle, rng):
    b = load_bundle(bundle_dir(name) if name in BUILTINS else example_bundle(name))
    sag = b.meta["reference_mesh"]["max_sag_mm"]
    box = crop_box(b, 3.0)
    surface, edges = _near_features(b, rng)
    pts = np.concatenate((surface, edges))
    keep = box.contains(pts)
    pts, is_edge = pts[keep], np.arange(len(keep))[keep] >= len(surface)
    a = signed_distances(pts, b, box=box)
    m = signed_distances(pts, b, box=box, method="mesh")
    analytic_labels = {s.face_label for s in reference_surfaces(b).analytic.solids}
    diff = np.abs(a.signed_mm - m.signed_mm)
    report = {}
    for label in np.unique(m.label):
        sel = m.label == label
        report[int(label)] = (int(sel.sum()), float(diff[sel].max()))
        assert diff[sel].max() <= sag + VERTEX_MM, (label, report[int(label)])
    # labels agree, except where two surfaces are equally near (within the sag)
    other = np.flatnonzero(a.label != m.label)
    for label in np.unique(a.label[other]):
        k = other[a.label[other] == label]
        np.testing.assert_allclose(_restricted(b, pts[k], label), np.abs(m.signed_mm[k]), atol=2 * sag + VERTEX_MM)
    assert len(other) <= 0.002 * len(pts)
    print(name, len(pts), "points,", int(is_edge.sum()), "near label changes; per label (points, max |diff| mm):",
          report, "sag", sag)
    if name == "leaf.stl":  # mesh features only: the mesh path throughout
        assert analytic_labels == set() and a.analytic is None
        np.testing.assert_array_equal(a.signed_mm, m.signed_mm)
        return
    assert analytic_labels == set(b.feature_face_labels.tolist())
    # the closed forms carry the points near the features' faces, and the mesh the rest
    feature_pts = np.isin(a.label, list(analytic_labels))
    assert a.analytic[feature_pts & ~is_edge].mean() > 0.95  # fruit: 0.97, with its many joints
    assert not a.analytic[~feature_pts].any()
    # near the joints some points took the whole mesh's answer (their closed-form point was buried)
    assert (~a.analytic & feature_pts & is_edge).any()


@pytest.mark.slow
def test_analytic_path_is_exact_to_the_true_surface(vertical_cylinders_bundle, spheres_bundle, rng):
    b = load_bundle(vertical_cylinders_bundle)
    box = crop_box(b, 3.0)
    for f in b.features:
        c, r = np.asarray(f.params["center_mm"]), f.params["radius_mm"]
        phi = rng.uniform(0, np.pi, 200)  # the camera's half, away from the plate
        off = rng.uniform(-0.5, 2.0, 200)
        y = rng.uniform(-30, 30, 200)
        p = c + np.column_stack(((r + off) * np.cos(phi), y, (r + off) * np.sin(phi)))
        d = signed_distances(p, b, box=box)
        np.testing.assert_allclose(d.signed_mm, off, atol=DIST_MM)
        assert np.all(d.label == f.face_label) and d.analytic.all()
        m = signed_distances(p, b, box=box, method="mesh")
        assert 0.3 * b.meta["reference_mesh"]["max_sag_mm"] < np.abs(m.signed_mm - off).max()  # the mesh sags
    # a sphere resting on its rod: points on the sphere far from the joint, and in the joint itself
    b = load_bundle(spheres_bundle)
    box = crop_box(b, 3.0)
    sphere = next(f for f in b.features if f.label == "sphere-d38")
    c, r = np.asarray(sphere.params["center_mm"]), sphere.params["radius_mm"]
    top = c + np.array([0, 0, r + 0.25])
    d = signed_distances(top[None], b, box=box)
    np.testing.assert_allclose(d.signed_mm, [0.25], atol=DIST_MM)
    assert d.label[0] == sphere.face_label
    rod = next(f for f in b.features if f.label == "rod-1")
    rod_top = np.asarray(rod.params["center_mm"]) + np.array([c[0], 0, rod.params["radius_mm"]])
    joint = rod_top + np.array([0, 0, 0.1])  # inside the sphere, where the rod was fused into it
    d = signed_distances(joint[None], b, box=box)
    assert d.signed_mm[0] < 0 and not d.analytic[0]


def test_mesh_path_can_be_forced_and_matches_a_bare_mesh(vertical_cylinders_bundle, rng):
    b = load_bundle(vertical_cylinders_bundle)
    box = crop_box(b, 3.0)
    pts = rng.uniform(box.min_mm, box.max_mm, (500, 3))
    forced = signed_distances(pts, b, box=box, method="mesh")
    bare = signed_distances(pts, b.reference, b.face_labels, box)
    np.testing.assert_array_equal(forced.signed_mm, bare.signed_mm)
    np.testing.assert_array_equal(forced.label, bare.label)
    with pytest.raises(ValueError, match="method"):
        signed_distances(pts, b, method="exact")
    with pytest.raises(ValueError, match="inside box"):
        signed_distances(pts + 1000, b, box=box)


def test_memoised_lower_bounds_are_lower_bounds(vertical_cylinders_bundle, rng):
    b = load_bundle(vertical_cylinders_bundle)
    box = crop_box(b, 3.0)
    rs = reference_surfaces(b)
    bounds, _ = rs.cells(box)
    p = rng.uniform(box.min_mm, box.max_mm, (5000, 3))
    keep = ~np.isin(b.face_labels, b.feature_face_labels)
    sq, _, _ = igl.point_mesh_squared_distance(p, np.asarray(b.reference.vertices, float),
                                               np.asarray(b.reference.faces[keep], np.int64))
    lower = bounds.lower(p)
    assert np.all(lower <= np.sqrt(sq) + DIST_MM)
    assert np.mean(np.sqrt(sq) - lower) < 2 * bounds.grid.half_diagonal_mm  # and not uselessly low
