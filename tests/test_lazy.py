"""Lazy package exports declared once (the .pyi stub) and one import name per package."""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"depthfix": "depthfix", "generator": "depthfix.generator", "simulator": "depthfix.simulator",
            "evaluator": "depthfix.evaluator", "campaign": "depthfix.campaign", "fixtures": "depthfix.fixtures",
            "sources": "depthfix.sources", "live": "depthfix.live"}


def _stub_exports(folder: str) -> dict[str, str]:
    """``{name: submodule}`` read from the stub with ast, independently of lazy_loader."""
    tree = ast.parse((ROOT / folder / "__init__.pyi").read_text(encoding="utf-8"))
    out = {}
    for node in tree.body:
        if isinstance(node, ast.ImportFrom):
            assert node.level == 1, "stubs re-export from the package's own modules"
            for alias in node.names:
                assert alias.asname in (None, alias.name), "an alias would declare a second name"
                out[alias.name] = node.module
    return out


@pytest.mark.parametrize("folder", sorted(PACKAGES))
def test_the_stub_all_and_dir_agree_and_every_name_resolves(folder):
    pkg = importlib.import_module(PACKAGES[folder])
    stub = _stub_exports(folder)
    extra = {"__version__"} if folder == "depthfix" else set()
    assert set(pkg.__all__) == set(stub) | extra
    assert set(stub) <= set(dir(pkg))
    for name, module in stub.items():
        value = getattr(pkg, name)
        assert value is getattr(importlib.import_module(f"{PACKAGES[folder]}.{module}"), name)


def test_naming_a_package_does_not_import_its_heavy_modules():
    code = ("import sys, depthfix.evaluator, depthfix.generator, depthfix.campaign, depthfix.simulator; "
            "import depthfix.cli; depthfix.cli.build_parser(); "
            "print(sorted(m for m in ('cv2', 'cadquery', 'igl', 'trimesh', 'OCP') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, encoding="utf-8", check=True, cwd="/")
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize("folder", ["evaluator", "generator", "simulator", "campaign", "fixtures", "sources",
                                    "live"])
def test_a_bare_import_from_the_repository_root_is_refused_with_the_right_name(folder):
    proc = subprocess.run([sys.executable, "-c", f"import {folder}"], capture_output=True, encoding="utf-8", cwd=ROOT)
    assert proc.returncode == 1
    assert f"ImportError: import depthfix.{folder}, not {folder}" in proc.stderr


def test_from_the_repository_root_one_module_object_per_file():
    code = ("import depthfix.evaluator.registration as a, depthfix.pose as p, importlib; "
            "import depthfix.evaluator as e; print(a.Pose is p.Pose, e.register is a.register)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, encoding="utf-8", cwd=ROOT, check=True)
    assert proc.stdout.split() == ["True", "True"]


def test_a_command_module_that_fails_to_import_is_an_error_not_a_missing_command(monkeypatch):
    from depthfix import cli

    monkeypatch.setattr(cli, "_COMMAND_MODULES", (*cli._COMMAND_MODULES, "depthfix.no_such_commands"))
    with pytest.raises(ModuleNotFoundError, match=r"depthfix\.no_such_commands"):
        cli.build_parser()


@pytest.mark.parametrize("folder", sorted(PACKAGES))
def test_no_exported_name_is_also_a_module_of_its_package(folder):
    # `import depthfix.evaluator.crop` would replace the exported function crop with the module
    modules = {p.stem for p in (ROOT / folder).glob("*.py")} | {p.name for p in (ROOT / folder).iterdir()
                                                                 if (p / "__init__.py").is_file()}
    assert not set(_stub_exports(folder)) & modules


_MODULES_AT_EXIT = ("import atexit, json, os, sys\n"
                    "def _report():\n"
                    "    blas = []\n"
                    "    if 'numpy' in sys.modules:\n"
                    "        from threadpoolctl import threadpool_info\n"
                    "        blas = [i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas']\n"
                    "    print('MODULES ' + json.dumps(sorted(sys.modules)), file=sys.stderr)\n"
                    "    print('EXIT ' + json.dumps({{'blas_threads': blas, "
                    "'env': os.environ.get('OPENBLAS_NUM_THREADS')}}), file=sys.stderr)\n"
                    "atexit.register(_report)\n"
                    "sys.argv = ['depthfix', *{argv!r}]\n"
                    "from depthfix.cli import main\n"
                    "sys.exit(main())\n")  # the process's own command line, as the depthfix script runs it


def _run_a_command(argv: list[str], env: dict[str, str] | None = None) -> tuple[set[str], dict]:
    """Every module a ``depthfix`` command has imported when its process exits, and the state it exits in.

    The state: the threads of each BLAS loaded and
    ``OPENBLAS_NUM_THREADS``. The process runs without the caller's ``OPENBLAS_NUM_THREADS``
    unless ``env`` gives one.
    """
    import json
    import os

    base = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    proc = subprocess.run([sys.executable, "-c", _MODULES_AT_EXIT.format(argv=argv)], capture_output=True,
                          encoding="utf-8", cwd="/", env={**base, **(env or {})})
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    modules = [x for x in lines if x.startswith("MODULES ")][-1]
    state = [x for x in lines if x.startswith("EXIT ")][-1]
    return set(json.loads(modules[len("MODULES "):])), json.loads(state[len("EXIT "):])


def _modules_of_a_command(argv: list[str]) -> set[str]:
    """Every module a ``depthfix`` command has imported when its process exits."""
    return _run_a_command(argv)[0]


def _tops(modules: set[str]) -> set[str]:
    return {m.split(".")[0] for m in modules}


@pytest.mark.parametrize("argv", [["--help"], ["evaluate", "--help"]])
def test_help_imports_no_numpy(argv):
    assert not _tops(_modules_of_a_command(argv)) & {"numpy", "cv2", "scipy", "trimesh"}


@pytest.mark.parametrize("name", ["vertical-cylinders", "angled-plates"])
def test_an_evaluate_of_a_built_in_fixture_imports_neither_trimesh_nor_networkx_numba_pillow_nor_most_of_scipy(
        bundle_dir, capture_dir, tmp_path, name):
    cap = capture_dir(name, "gaussian:0.5")
    modules, state = _run_a_command(["evaluate", str(cap), "--fixture", str(bundle_dir(name)),
                                     "--out", str(tmp_path / "out")])
    assert (tmp_path / "out" / "result.json").is_file()
    assert "depthfix.evaluator.metrology.dqt" in modules  # it ran in full
    assert not _tops(modules) & {"trimesh", "networkx", "numba", "PIL", "shapely", "rtree", "manifold3d", "lxml"}
    assert "depthfix.pngwriter" not in modules  # a sequence writer's thread pool: reading needs none
    # OpenBLAS started with one thread (no pool: evaluate computes on one)
    assert state["env"] == "1" and state["blas_threads"] and set(state["blas_threads"]) == {1}
    # libigl's compiled core imports scipy.sparse itself; nothing else of SciPy loads
    scipy = {m.split(".")[1] for m in modules if m.startswith("scipy.") and not m.split(".")[1].startswith("_")}
    assert scipy <= {"sparse", "version"}


def test_loading_the_evaluator_leaves_libigl_and_scipy_until_a_distance_is_measured():
    """libigl (and the scipy.sparse its core imports, ~0.1 s) loads when a distance tree is built, not on import."""
    code = ("import sys, depthfix.evaluator.pipeline, depthfix.evaluator.references.loading\n"
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'igl', 'scipy', 'cv2'}))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, encoding="utf-8", cwd="/")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "['cv2']"  # OpenCV, which reading a capture needs, is the only heavy one


def test_the_help_texts_made_when_printed_list_every_registry_entry(capsys):
    from depthfix.cli import main
    from depthfix.simulator.cameras import PRESETS
    from depthfix.simulator.noise import NOISE_MODELS
    from depthfix.sources.registry import FORMATS

    for argv in (["simulate", "--help"], ["import", "--help"]):
        with pytest.raises(SystemExit):
            main(argv)
    text = " ".join(capsys.readouterr().out.split())
    assert all(f"{name}:" in text for name in NOISE_MODELS)
    assert ", ".join(PRESETS) in text
    assert all(" ".join(f.description.split()) in text for f in FORMATS)


def test_a_users_openblas_threads_win_and_other_commands_keep_the_default(tmp_path):
    # evaluate fails at once here (no capture): what matters is the environment the command ran with (main is
    # given its argv, so it returns: on the process's own command line an evaluate ends the process, depthfix.cli)
    missing = str(tmp_path / "nothing")
    code = ("import sys\nfrom depthfix.cli import main\nsys.argv = ['depthfix', 'evaluate', {missing!r}, "
            "'--fixture', {missing!r}]\nmain(sys.argv[1:])\nimport os\nprint(os.environ.get('OPENBLAS_NUM_THREADS'))\n")
    import os

    base = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    for env, expected in (({"OPENBLAS_NUM_THREADS": "2"}, "2"), ({}, "1")):
        out = subprocess.run([sys.executable, "-c", code.format(missing=missing)], capture_output=True,
                             encoding="utf-8", cwd="/", env={**base, **env}, check=True)
        assert out.stdout.split() == [expected]
    _, state = _run_a_command(["--help"])
    assert state["env"] is None  # only a command that declares it starts BLAS with one thread


