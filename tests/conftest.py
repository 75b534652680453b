"""Shared test fixtures: built bundles (once per session), seeded RNG, paths."""

from __future__ import annotations

import gc
import os
import sys
from pathlib import Path

import numpy as np
import pytest

try:
    import fcntl
except ImportError:  # no flock (Windows): each worker makes its own, in a folder of its own
    fcntl = None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Run the heaviest test files first, so that the last file a worker starts is a short one.

    A worker runs a whole test file (``--dist loadfile``) and takes the next when it is free, in this
    order (``--no-loadscope-reorder``: xdist's own order, by test count, put files of one or two slow
    tests last and left the other worker idle for their length). A file's weight is how many of its
    tests are marked ``slow``, then how many tests it has; the order within a file is kept.
    """
    files: dict[str, list[pytest.Item]] = {}
    for item in items:
        files.setdefault(item.nodeid.split("::", 1)[0], []).append(item)

    def weight(name: str) -> tuple[int, int, str]:
        tests = files[name]
        return -sum(t.get_closest_marker("slow") is not None for t in tests), -len(tests), name

    items[:] = [t for name in sorted(files, key=weight) for t in files[name]]


BUILTINS = ("vertical-cylinders", "horizontal-cylinders", "angled-plates", "spheres")


def _bytecode_cached() -> None:
    """Where ``PYTHONDONTWRITEBYTECODE`` is set, the run lets Python cache bytecode after all.

    Without a cache every Python process the suite starts (the xdist workers, about 300 CLI and worker
    processes) compiles depthfix's modules from source: about 0.2 s of CPU each (0.80 s against 0.61 s for
    the imports of an evaluation, measured). The cache is Python's own ``__pycache__`` folders, which git
    ignores; the installed packages keep the bytecode their installation wrote. (``PYTHONPYCACHEPREFIX``
    would keep the tree clean, but Python then looks for no bytecode elsewhere and compiles every installed
    package again: 15.1 s against 7.1 s of CPU for the first import of what the suite uses, measured.)
    Set here, at the conftest's import, so that the xdist workers and every process they start inherit it.
    """
    if os.environ.pop("PYTHONDONTWRITEBYTECODE", None) is not None:
        sys.dont_write_bytecode = False


_bytecode_cached()


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded generator; every test that draws random numbers uses it."""
    return np.random.default_rng(20261212)


def _shared(tmp_path_factory: pytest.TempPathFactory, name: str) -> Path:
    """A folder of this test run shared by its xdist workers (each worker's base folder is a child of the run's)."""
    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") and fcntl is not None else base
    path = root / f"shared-{name}"
    path.mkdir(exist_ok=True)
    return path


def _once(path: Path, make) -> Path:
    """``make()`` unless ``path`` exists, the other workers locked out meanwhile: what one worker made, all read.

    Bundles and captures are made the same, byte for byte, by any worker; tests that change one copy it first.
    """
    with open(path.parent / f".{path.name}.lock", "w", encoding="utf-8") as lock:
        if fcntl is not None:
            fcntl.flock(lock, fcntl.LOCK_EX)
        if not path.exists():
            make()
    return path


@pytest.fixture(scope="session")
def bundles_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder where the built-in bundles are written on first use, shared by the run's workers."""
    return _shared(tmp_path_factory, "bundles")


def _bundle(root: Path, name: str) -> Path:
    from depthfix.generator import build_bundle

    return _once(root / name, lambda: build_bundle(name, root))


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
    """A folder where simulated captures are written on first use, shared by the run's workers."""
    return _shared(tmp_path_factory, "captures")


@pytest.fixture(scope="session")
def capture_dir(captures_root: Path, bundle_dir):
    """``capture_dir(bundle name, noise, seed=1) -> Path``: a simulated capture folder.

    1280 x 720 D415 at the simulator's default placement (610 mm, wall and
    table), depth_scale 0.0001; rendered once per session.
    """
    def get(name: str, noise: str = "none", seed: int = 1) -> Path:
        from depthfix.simulator.pipeline import simulate

        path = captures_root / f"{name}-{noise.replace(':', '_')}-{seed}"
        return _once(path, lambda: simulate(bundle_dir(name), path, noise=noise, seed=seed))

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


OFF_NOMINAL_SPHERES = {"diameters_mm": [38.2, 28.2, 20.2, 14.2, 10.2, 6.2],  # each 0.2 mm larger
                       "centers_x_mm": [-20.5, 20.5, -28.0, -6.0, 12.0, 28.0]}  # the top row 0.5 mm farther out
"""The spheres definition built off its nominal (issue 10's acceptance): every sphere 0.2 mm larger, the
two spheres of the top row 0.5 mm farther out each."""
OFF_NOMINAL_PLATES = {"angles_deg": [46.0, -60.0, 22.5, 0.0]}
"""The angled plates built with plate+45 at 46 degrees."""


@pytest.fixture(scope="session")
def off_nominal_bundles(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """``{"spheres": path, "plates": path}``: bundles built off-nominal (above), once per session.

    Captures rendered from them and evaluated against the nominal bundles have planted errors.
    """
    from depthfix.generator import build_bundle

    root = tmp_path_factory.mktemp("off-nominal")
    return {"spheres": build_bundle("spheres", root, OFF_NOMINAL_SPHERES),
            "plates": build_bundle("angled-plates", root, OFF_NOMINAL_PLATES)}


HALF_D415 = {"name": "half-D415", "kind": "active-stereo", "width": 640, "height": 360, "fx": 465.0, "fy": 465.0,
             "min_depth_mm": 200.0, "max_depth_mm": 10000.0,
             "stereo": {"baseline_mm": 55.0, "ir_focal_px": 502.5, "subpixel_sigma_px": 0.08,
                        "disparity_step_px": 0.03125, "left_imager_mm": [15.0, 0.0, 0.0],
                        "projector_mm": [42.5, 0.0, 0.0]}}
"""A D415 at half resolution (the same angles per pixel doubled): at 350 mm its markers are 26 px wide."""


@pytest.fixture(scope="session")
def gaussian_sequence(tmp_path_factory: pytest.TempPathFactory, vertical_cylinders_bundle) -> tuple[Path, Path]:
    """``(sequence, result folder)``: ``depthfix simulate --sequence 10 --noise gaussian:1`` and ``depthfix evaluate``.

    The vertical cylinders from :data:`HALF_D415` at 350 mm (small frames: resolution does not matter for
    temporal noise), seeds 3 to 12; evaluated whole with ``--out``. Once per session.
    """
    import json

    from depthfix.cli import main

    root = tmp_path_factory.mktemp("gaussian-sequence")
    camera = root / "half-d415.json"
    camera.write_text(json.dumps(HALF_D415), encoding="utf-8")
    seq, out = root / "seq", root / "result"
    assert main(["simulate", str(vertical_cylinders_bundle), "--out", str(seq), "--camera", str(camera),
                 "--distance", "350", "--sequence", "10", "--noise", "gaussian:1", "--seed", "3"]) == 0
    assert main(["evaluate", str(seq), "--fixture", str(vertical_cylinders_bundle), "--out", str(out)]) == 0
    return seq, out


def _json_leaves(tree, key=""):
    if isinstance(tree, dict):
        for k, v in tree.items():
            yield from _json_leaves(v, f"{key}/{k}")
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            yield from _json_leaves(v, f"{key}/{i}")
    else:
        yield key, tree


@pytest.fixture(scope="session")
def json_leaves():
    """``json_leaves(tree) -> {"/a/0/b": leaf}``: every leaf of a JSON tree by its path, to compare two results."""
    return lambda tree: dict(_json_leaves(tree))


# The depth registration is closed form (Umeyama: one SVD of a 3 x 3), so its pose follows the 3D corners: the
# callers' corners agree to 1e-9 px (0.7e-9 mm at 610 mm and 930 px focal length) or their planes to 1e-12, and the
# pose, written unrounded, agrees as well (measured 2e-14 mm); not to the last bits of one machine's SVD.
REGISTRATION_POSE = 1e-9  # mm (translation) and rotation entries
RESULT_ROUND_OFF = 2e-9  # result.json rounds to 9 decimals: a 1e-15 change of the pose may flip the last one
# The colour-only pose is solved iteratively (IPPE, then Levenberg-Marquardt) on a near-frontal planar target, whose
# cost is flat along the tilt/translation trade-off: where the solver stops in that valley follows the corners' last
# bits. Measured on the stereo capture (AMD EPYC), corners moved at random by 1e-13 px to 1e-6 px all move the pose by
# up to 1e-5 mm and its rotation entries by 2e-7, the range fit's intercept (16 mm span at 600 mm, about 40 times)
# by 4e-5 mm; two code paths whose corners agree to round-off agree only that well. What the pose can be is set by the
# corners' own error: at these captures' 0.036 px reprojection RMS it is uncertain by about 0.05 mm in translation
# and 2.5e-3 in rotation (1.5 mm and 0.07 per px of corner error, measured), the brief's 0.3 deg per 0.1 px.
COLOUR_POSE_ROTATION = 1e-5  # rotation entries: 50 times the solver's floor, 1/250 of the pose's own uncertainty
COLOUR_POSE_MM = 1e-3  # mm (and % of range) figures under the colour pose: 25 times the floor, 1/50 of the uncertainty


def _assert_same_results(now: dict, before: dict) -> None:
    """Two result.json trees equal: their texts exactly, their numbers to result.json's rounding.

    A fit's solver may take one step more or fewer (``.../evaluations``) after a round-off; the pose, written
    unrounded, to what its corners do; the colour-only pose and what is measured under it to what it can be (above).
    """
    a, b = dict(_json_leaves(now["metrics"])), dict(_json_leaves(before["metrics"]))
    assert a.keys() == b.keys()
    numbers = [k for k, v in a.items() if isinstance(v, float | int) and not isinstance(v, bool)]
    assert {k: v for k, v in a.items() if k not in numbers} == {k: v for k, v in b.items() if k not in numbers}
    steps = [k for k in numbers if k.endswith("/evaluations")]
    np.testing.assert_allclose([a[k] for k in steps], [b[k] for k in steps], rtol=0, atol=1)
    colour = [k for k in numbers if k.startswith(("/absolute/", "/dqt/")) and k not in steps]
    values = [k for k in numbers if k not in steps and k not in colour]
    np.testing.assert_allclose([a[k] for k in values], [b[k] for k in values], rtol=0, atol=RESULT_ROUND_OFF)
    rotation = [k for k in colour if "/R_camera_from_fixture/" in k]
    np.testing.assert_allclose([a[k] for k in rotation], [b[k] for k in rotation], rtol=0, atol=COLOUR_POSE_ROTATION)
    colour = [k for k in colour if k not in rotation]
    np.testing.assert_allclose([a[k] for k in colour], [b[k] for k in colour], rtol=0, atol=COLOUR_POSE_MM)
    for key in now["registration"]["pose"]:
        np.testing.assert_allclose(now["registration"]["pose"][key], before["registration"]["pose"][key],
                                   rtol=0, atol=REGISTRATION_POSE)


@pytest.fixture(scope="session")
def same_results():
    """``same_results(now, before)``: assert two evaluations' result.json agree (see :func:`_assert_same_results`)."""
    return _assert_same_results


@pytest.fixture(autouse=True)
def _live_auto_is_one_process(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> None:
    """``depthfix live``'s ``--workers auto`` keeps to one process in the live tests, whatever the machine's load.

    (``auto`` reads the load average: on a free machine it would start workers, and the tests' timing and
    start-up would depend on what else runs.) ``tests/test_workerchoice.py`` tests the choice itself.
    """
    if request.module.__name__.startswith("test_live"):
        monkeypatch.setattr("depthfix.live.pool.AUTO_FREE_CORES", float("inf"))


@pytest.fixture(autouse=True, scope="session")
def _heap_unfrozen_at_the_end():
    """Whatever :func:`_frozen_heap` froze is given back to the collector once the session's tests are done.

    (Frozen objects are never collected, so without this, extension modules that count their live instances
    at exit, nanobind's among them, would report leaks that are not there.)
    """
    yield
    gc.unfreeze()
    gc.collect()


@pytest.fixture(autouse=True, scope="module")
def _frozen_heap(_heap_unfrozen_at_the_end) -> None:
    """Each test module starts with what earlier modules left alive moved out of the cyclic collector's sight.

    ``gc.freeze`` (after a collection): a full collection then walks only what this module made. A worker that
    has imported cadquery, OCP, trimesh and pyrealsense2 holds over half a million objects, and a full
    collection of them takes about 0.2 s; the library collects at each RealSense close and recording, and the
    interpreter on its own schedule. Results are not touched: only when the collector looks. (Measured over a
    whole run: the full collections of the run's three pytest processes took 36.2 s without this, 10.2 s with it.)
    """
    gc.collect()
    gc.freeze()
