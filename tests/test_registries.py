"""Conformance of every registry entry: each noise model, source format, camera kind and lens model.

Each test is parametrized over the registry itself, so a new entry is tested the moment it is added,
with the parameters its definition requires (:mod:`registry_examples`).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from registry_examples import example_value, noise_spec, required_fields, spec_text

from depthfix.lens import LENS_MODELS
from depthfix.simulator.cameras import CAMERA_KINDS, PRESETS
from depthfix.simulator.noise import NOISE_MODELS, parse_noise
from depthfix.sources.registry import FORMATS

# ---- noise models -------------------------------------------------------------------------------

DISTANCE_MM = 610.0
# The models' depth error at 610 mm is about a millimetre (stereo: z^2 sigma_d / (f B) ~ 0.3 mm for a
# D415; ToF: ~1 mm shot noise; SGBM: a few tenths of a pixel of disparity). The median over the
# fixture of |noisy - exact| must lie within this, a margin of several times the largest.
MEDIAN_ABS_MM = 5.0
MIN_VALID_FRACTION = 0.3  # of the exact cast's hits, the pixels a model keeps (grazing walls, occlusion drop)


def _preset_for(rig: str | None) -> str:
    """A preset of the rig a model needs (any camera for a model that needs none)."""
    return next(name for name, cam in PRESETS.items() if rig is None or cam.camera_kind.rig == rig)


@pytest.fixture(scope="module")
def renderings(vertical_cylinders_bundle):
    """``renderings(rig) -> Rendering``: the first preset of that rig at 610 mm, its exact cast."""
    from depthfix.raycast import cast_pixels
    from depthfix.simulator.noise import Rendering
    from depthfix.simulator.paint import Lighting
    from depthfix.simulator.pipeline import prepare
    from depthfix.simulator.pose import Placement

    made = {}

    def get(rig):
        if rig not in made:
            setup = prepare(vertical_cylinders_bundle, _preset_for(rig), Placement(distance_mm=DISTANCE_MM), "none")
            cast = cast_pixels(setup.scene.mesh, setup.camera.intrinsics(), setup.pose)
            made[rig] = Rendering(scene=setup.scene, stickers=setup.stickers, camera=setup.camera,
                                  lighting=Lighting(), cast=cast)
        return made[rig]

    return get


SLOW_MODELS = {"sgbm"}  # two OpenCV StereoSGBM matches of a 1280 x 720 pair: about 5 s each


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW_MODELS else n
                                  for n in sorted(NOISE_MODELS)])
def test_every_noise_model_keeps_the_frame_is_seeded_and_records_its_parameters(name, renderings):
    cls = NOISE_MODELS[name]
    model = parse_noise(noise_spec(name, cls))
    rendering = renderings(cls.rig)
    exact = rendering.cast.depth_mm
    depth = model.apply(rendering, np.random.default_rng(7))
    assert depth.shape == exact.shape and depth.dtype == np.float64
    np.testing.assert_array_equal(model.apply(rendering, np.random.default_rng(7)), depth)  # seeded
    valid = np.isfinite(depth) & np.isfinite(exact)
    assert valid.sum() >= MIN_VALID_FRACTION * np.isfinite(exact).sum()
    assert float(np.median(np.abs(depth[valid] - exact[valid]))) <= MEDIAN_ABS_MM
    record = model.to_json()  # truth.json's record: the name and every parameter, and it makes the model again
    assert record["name"] == name and set(record) == {"name"} | {f.name for f in dataclasses.fields(cls)}
    assert parse_noise(spec_text(name, {k: v for k, v in record.items() if k != "name"})) == model


def test_the_examples_cover_every_required_noise_parameter():
    # a required parameter makes the model refuse to be built without it
    for name, cls in NOISE_MODELS.items():
        for f in required_fields(cls):
            example_value(f)
            with pytest.raises(Exception, match=f.name):
                parse_noise(name)
