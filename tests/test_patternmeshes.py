"""The pattern check's alternatives: the built-in patterns tessellated from their features, against the generator's."""

from __future__ import annotations

import json

import numpy as np
import pytest

from depthfix.evaluator.cloud import PixelCloud
from depthfix.evaluator.patternmeshes import FLAT_PLATE, alternative_layers, builtin_patterns
from depthfix.evaluator.smoothing import reference_depth
from depthfix.generator import builtin_names
from depthfix.raycast import Spheres, cast_rays, cast_spheres

# The alternatives' tessellation (circles within a sag of 0.01 mm; spheres exact, in closed form) against the
# generator's (0.004 mm deflection, more along a grazing ray near a sphere's outline). Over a tilted view of each
# built-in the 99th percentile measured 0.028 mm (horizontal cylinders), 0.015 (spheres), 0.000 (plates, star); the
# pattern check's noise floor is 0.25 mm. Pixels whose rays straddle an edge differ by a whole step.
DEPTH_P99_MM = 0.1
HIT_AGREEMENT = 0.998  # share of the pixels whose rays hit (or miss) both meshes alike


def test_the_builtin_patterns_are_what_the_generator_builds(bundle_dir):
    """Oracle: each built bundle's fixture.json (the generator). Every built-in has its entry."""
    assert sorted(builtin_patterns()) == builtin_names()
    for name in builtin_names():
        meta = json.loads((bundle_dir(name) / "fixture.json").read_text(encoding="utf-8"))
        built = [{"kind": f["kind"], "label": f["label"], "params": f["params"]} for f in meta["features"]]
        assert list(builtin_patterns()[name]) == built, name


@pytest.fixture(scope="module")
def tilted_view(vertical_cylinders_bundle):
    """A tilted camera's pose and pixel grid over the window (the capture's depth is not used)."""
    from depthfix.bundle import load_bundle
    from depthfix.simulator.pipeline import render_capture

    cap = render_capture(load_bundle(vertical_cylinders_bundle), tilt_y_deg=10.0, tilt_x_deg=4.0)
    vv, uu = np.mgrid[270:450:2, 550:730:2]
    return cap.truth.pose, PixelCloud.from_depth(cap.depth_mm, cap.intrinsics), np.column_stack((uu.ravel(),
                                                                                                   vv.ravel()))


@pytest.mark.parametrize("name", ["horizontal-cylinders", "angled-plates", "spheres", "siemens-star"])
def test_an_alternative_ray_casts_as_the_built_bundle(name, bundle_dir, vertical_cylinders_bundle, tilted_view):
    """Oracle: the generator's CAD reference mesh of the built-in, cast from the same camera."""
    from depthfix.bundle import load_bundle

    pose, cloud, pix = tilted_view
    alt = alternative_layers(load_bundle(vertical_cylinders_bundle))[name]  # in the cylinders' backplate
    built = load_bundle(bundle_dir(name))
    _, hit, surface, _ = reference_depth(built.mesh, pose, cloud, pix, 0)
    _, hit2, surface2, _ = reference_depth(alt, pose, cloud, pix, 0)
    both = hit & hit2
    print(f"{name}: rays agreeing {np.mean(hit == hit2):.4f}, depth p99 "
          f"{np.percentile(np.abs(surface - surface2)[both], 99):.4f} mm")
    assert np.mean(hit == hit2) >= HIT_AGREEMENT
    assert np.percentile(np.abs(surface - surface2)[both], 99) <= DEPTH_P99_MM


def test_the_claimed_pattern_is_no_alternative_and_a_flat_plate_is(vertical_cylinders_bundle):
    from depthfix.bundle import load_bundle

    b = load_bundle(vertical_cylinders_bundle)
    layers = alternative_layers(b)
    assert sorted(layers) == sorted({*builtin_names(), FLAT_PLATE} - {"vertical-cylinders"})
    # the flat plate closes the window flush with the front face: rays across the window meet it there
    xy = np.array([[x, y] for x in (-40.0, 0.0, 40.0) for y in (-40.0, 0.0, 40.0)])
    hits = cast_rays(layers[FLAT_PLATE][1], np.c_[xy, np.full(len(xy), 600.0)],
                     np.tile([0.0, 0.0, -1.0], (len(xy), 1)))
    np.testing.assert_allclose(600.0 - hits.t, b.front_z_mm, atol=1e-6)
    # where the cylinders' own mesh has its gaps, rays go through to the room
    own = cast_rays(b.mesh, np.c_[xy, np.full(len(xy), 600.0)], np.tile([0.0, 0.0, -1.0], (len(xy), 1)))
    assert not own.hit.all()


def test_spheres_cast_in_closed_form_where_a_fine_mesh_of_them_is_hit(rng):
    """Oracle: trimesh's icosphere (subdivided 6 times: a sag under 0.002 mm at r = 19 mm) through Embree, and
    the closed form of a ray through a sphere's centre (it meets the sphere one radius before the centre)."""
    import trimesh

    centers, radii = np.array([[-20.0, 19.0, 28.35], [12.0, -22.0, 14.35]]), np.array([19.0, 5.0])
    spheres = Spheres(centers, radii)
    mesh = trimesh.util.concatenate([trimesh.creation.icosphere(6, r).apply_translation(c)
                                     for c, r in zip(centers, radii, strict=True)])
    origin = np.array([30.0, -40.0, 620.0])
    targets = np.column_stack((rng.uniform(-45, 45, 4000), rng.uniform(-45, 45, 4000), np.zeros(4000)))
    d = targets - origin
    t = cast_spheres(spheres, origin, d)
    hits = cast_rays(mesh, origin, d)
    agree = np.isfinite(t) == hits.hit
    assert agree.mean() >= 0.998 and np.isfinite(t).sum() > 500  # rays straddling an outline may differ
    both = np.isfinite(t) & hits.hit
    sag = np.abs(t[both] - hits.t[both]) * np.linalg.norm(d[both], axis=1)  # mm along the ray
    assert np.percentile(sag, 99) < 0.05 and np.median(sag) < 0.002
    toward = centers - origin
    np.testing.assert_allclose(cast_spheres(spheres, origin, toward),
                               1.0 - radii / np.linalg.norm(toward, axis=1), rtol=1e-12)
    assert cast_spheres(spheres, origin, -toward).tolist() == [np.inf, np.inf]  # pointing away
