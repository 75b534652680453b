"""The analytic features as fused: closed forms checked against the mesh, exposure, nearest candidates."""

import copy

import numpy as np

from depthfix import load_bundle
from depthfix.bundle import Bundle
from depthfix.evaluator.cropping import crop_box
from depthfix.evaluator.references.cells import CellGrid
from depthfix.evaluator.references.surfaces import NearestCandidates, WindowFrame, analytic_surfaces


def test_window_frame_holds_the_walls_not_the_opening():
    frame = WindowFrame(np.array([-40.0, -40.0]), np.array([40.0, 40.0]), 0.0, 9.0)
    p = np.array([[0, 0, 5], [40, 0, 5], [45, 0, 5], [39.99, 0, 5], [40, 0, 9.5], [-40, 39, 0]], float)
    np.testing.assert_array_equal(frame.holds(p), [False, True, True, False, False, True])


def test_builtin_params_reproduce_their_faces(vertical_cylinders_bundle, angled_plates_bundle, spheres_bundle):
    for path, kinds in ((vertical_cylinders_bundle, {"Revolved"}), (angled_plates_bundle, {"Box"}),
                        (spheres_bundle, {"Revolved", "Sphere"})):
        b = load_bundle(path)
        s = analytic_surfaces(b)
        assert s.mesh_labels == {}
        assert [x.label for x in s.solids] == [f.label for f in b.features]
        assert {type(x).__name__ for x in s.solids} == kinds
        np.testing.assert_allclose(s.frame.z_min_mm, 0.0)
        np.testing.assert_allclose(s.frame.z_max_mm, 9.35, atol=1e-5)  # 6.35 + the 3 mm pattern plate


def test_wrong_params_fall_back_to_the_mesh(vertical_cylinders_bundle):
    loaded = load_bundle(vertical_cylinders_bundle)  # shared by the bundle cache: edit a copy
    b = Bundle(root=loaded.root, meta=copy.deepcopy(loaded.meta))
    b.meta["features"][2]["params"]["radius_mm"] = 3.1  # the mesh says 3
    s = analytic_surfaces(b)
    assert list(s.mesh_labels) == [b.features[2].face_label]
    assert "do not reproduce" in s.mesh_labels[b.features[2].face_label]
    assert len(s.solids) == 5


def test_nearest_candidates_change_nothing_but_the_work(spheres_bundle, rng):
    b = load_bundle(spheres_bundle)
    s = analytic_surfaces(b)
    box = crop_box(b, 3.0)
    cand = NearestCandidates(s, CellGrid(box.min_mm, box.max_mm, 2.0))
    p = rng.uniform(box.min_mm - 1, box.max_mm + 1, (20000, 3))  # some outside the grid too
    plain = s.closest(p)
    fast = s.closest(p, cand)
    for a, f in zip(plain, fast, strict=True):
        np.testing.assert_array_equal(a, f)
    tried = cand.matrix(p).sum(axis=1)
    assert tried.mean() < 2.5 < len(s.solids)  # most points try one or two of the eight solids
