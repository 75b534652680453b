"""The pattern check's alternatives: the built-in patterns tessellated from their features, against the generator's."""

from __future__ import annotations

import json

import numpy as np
import pytest

from depthfix.evaluator.cloud import PixelCloud
from depthfix.evaluator.patternmeshes import FLAT_PLATE, alternative_meshes, builtin_patterns
from depthfix.evaluator.smoothing import reference_depth
from depthfix.generator import builtin_names

# The alternatives' tessellation (96 segments a circle, 48 a sphere's meridian: a sag of 0.01 mm at 19 mm, more
# along a grazing ray near a sphere's outline) against the generator's (0.004 mm deflection). Over a tilted
# view of each built-in the 99th percentile measured 0.057 mm (spheres), under 0.01 mm elsewhere; the pattern check's
# noise floor is 0.25 mm. Pixels whose rays straddle an edge differ by a whole step.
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
    alt = alternative_meshes(load_bundle(vertical_cylinders_bundle))[name]  # in the cylinders' backplate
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
    meshes = alternative_meshes(b)
    assert sorted(meshes) == sorted({*builtin_names(), FLAT_PLATE} - {"vertical-cylinders"})
    # the flat plate closes the window flush with the front face: rays across the window meet it there
    from depthfix.raycast import cast_rays

    xy = np.array([[x, y] for x in (-40.0, 0.0, 40.0) for y in (-40.0, 0.0, 40.0)])
    hits = cast_rays(meshes[FLAT_PLATE], np.c_[xy, np.full(len(xy), 600.0)], np.tile([0.0, 0.0, -1.0], (len(xy), 1)))
    np.testing.assert_allclose(600.0 - hits.t, b.front_z_mm, atol=1e-6)
    # where the cylinders' own mesh has its gaps, rays go through to the room
    own = cast_rays(b.mesh, np.c_[xy, np.full(len(xy), 600.0)], np.tile([0.0, 0.0, -1.0], (len(xy), 1)))
    assert not own.hit.all()
