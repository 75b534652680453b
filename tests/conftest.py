"""Shared test fixtures: built bundles (once per session), seeded RNG, paths."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
ROOTAI_CAPTURES = SHARED / "data" / "rootai-captures"
BUILTINS = ("vertical-cylinders", "horizontal-cylinders", "angled-plates", "spheres")


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded generator; every test that draws random numbers uses it."""
    return np.random.default_rng(20261212)


@pytest.fixture(scope="session")
def bundles_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A session folder where the built-in bundles are written on first use."""
    return tmp_path_factory.mktemp("bundles")


def _bundle(root: Path, name: str) -> Path:
    from depthfix.generator import build_bundle

    path = root / name
    if not path.exists():
        build_bundle(name, root)
    return path


@pytest.fixture(scope="session")
def bundle_dir(bundles_root: Path):
    """``bundle_dir(name) -> Path``: a built-in bundle, built once per session."""
    return lambda name: _bundle(bundles_root, name)


@pytest.fixture(scope="session")
def vertical_cylinders_bundle(bundle_dir) -> Path:
    return bundle_dir("vertical-cylinders")


@pytest.fixture(scope="session")
def horizontal_cylinders_bundle(bundle_dir) -> Path:
    return bundle_dir("horizontal-cylinders")


@pytest.fixture(scope="session")
def angled_plates_bundle(bundle_dir) -> Path:
    return bundle_dir("angled-plates")


@pytest.fixture(scope="session")
def spheres_bundle(bundle_dir) -> Path:
    return bundle_dir("spheres")


@pytest.fixture(scope="session")
def built_fixture():
    """``built_fixture(name)``: the in-memory geometry of a built-in, cached per session."""
    from depthfix.generator import build_fixture

    cache: dict[str, object] = {}

    def get(name: str):
        if name not in cache:
            cache[name] = build_fixture(name)
        return cache[name]

    return get


@pytest.fixture(scope="session")
def captures_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A session folder where simulated captures are written on first use."""
    return tmp_path_factory.mktemp("captures")


@pytest.fixture(scope="session")
def capture_dir(captures_root: Path, bundle_dir):
    """``capture_dir(bundle name, noise, seed=1) -> Path``: a simulated capture folder.

    1280 x 720 D415 at the simulator's default placement (610 mm, wall and
    table), depth_scale 0.0001; rendered once per session.
    """
    def get(name: str, noise: str = "none", seed: int = 1) -> Path:
        from depthfix.simulator.pipeline import simulate

        path = captures_root / f"{name}-{noise.replace(':', '_')}-{seed}"
        if not path.exists():
            simulate(bundle_dir(name), path, noise=noise, seed=seed)
        return path

    return get


@pytest.fixture(scope="session")
def small_campaign(tmp_path_factory: pytest.TempPathFactory, bundle_dir) -> tuple[Path, Path]:
    """``(campaign root, fixtures folder)``: a small simulated campaign, rendered once per session.

    Layout ``<camera>/<fixture>/<sample>/``: D415 x (vertical-cylinders,
    angled-plates) x 2 samples, ``stereo`` noise at 610 mm, seeds 11 to 14.
    Tests that change captures copy it first.
    """
    from depthfix.simulator import simulate

    root = tmp_path_factory.mktemp("campaign")
    seed = 11
    for name in ("vertical-cylinders", "angled-plates"):
        for i in range(2):
            simulate(bundle_dir(name), root / "D415" / name / f"{i:03d}", camera="D415", noise="stereo", seed=seed)
            seed += 1
    return root, bundle_dir("vertical-cylinders").parent


EXAMPLES = Path(__file__).resolve().parents[1] / "fixtures" / "examples"


@pytest.fixture(scope="session")
def example_bundle(tmp_path_factory: pytest.TempPathFactory):
    """``example_bundle(file name) -> Path``: a bundle of ``fixtures/examples/<file>``, built once per session."""
    root = tmp_path_factory.mktemp("examples")
    cache: dict[str, Path] = {}

    def get(file: str) -> Path:
        if file not in cache:
            from depthfix.generator import build_bundle

            cache[file] = build_bundle(EXAMPLES / file, root)
        return cache[file]

    return get
