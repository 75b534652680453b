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
