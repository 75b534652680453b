"""The benchmarks' before/after comparisons import depthfix from the tree they are given, whatever is installed."""

from __future__ import annotations

import importlib.util
import signal
import subprocess
import sys
from pathlib import Path

# benchmarks/ is not put on sys.path: its scripts' names (rerun.py, import.py) would shadow packages
_spec = importlib.util.spec_from_file_location("depthfix_benchmarks_machine",
                                               Path(__file__).resolve().parents[1] / "benchmarks" / "machine.py")
assert _spec is not None and _spec.loader is not None
_machine = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_machine)
tree_env = _machine.tree_env

_PYPROJECT = """[tool.setuptools]
package-dir = { "depthfix" = "depthfix", "depthfix.evaluator" = "evaluator", "depthfix.fixtures.examples" = "ex" }
"""


def test_a_child_given_a_tree_imports_every_level_of_depthfix_from_it(tmp_path: Path) -> None:
    (tmp_path / "pyproject.toml").write_text(_PYPROJECT, encoding="utf-8")
    for folder in ("depthfix", "evaluator", "evaluator/metrology"):
        (tmp_path / folder).mkdir(parents=True)
        (tmp_path / folder / "__init__.py").write_text("", encoding="utf-8")
    (tmp_path / "ex").mkdir()  # a namespace package: no __init__.py
    (tmp_path / "evaluator" / "markers.py").write_text("WHERE = 'the other tree'\n", encoding="utf-8")
    (tmp_path / "evaluator" / "metrology" / "deep.py").write_text("WHERE = 'deep'\n", encoding="utf-8")
    code = ("import depthfix, depthfix.evaluator.markers as m, depthfix.evaluator.metrology.deep as d, "
            "depthfix.fixtures.examples as e; print(depthfix.__file__, m.WHERE, d.WHERE, *e.__path__, sep='|')")
    out = subprocess.run([sys.executable, "-c", code], env=tree_env(tmp_path), capture_output=True, text=True,
                         check=True, cwd=tmp_path.parent).stdout.strip().split("|")
    assert out == [str(tmp_path / "depthfix" / "__init__.py"), "the other tree", "deep", str(tmp_path / "ex")]
    # without a tree the installed depthfix is imported: this repository's
    here = subprocess.run([sys.executable, "-c", "import depthfix.evaluator.markers as m; print(m.__file__)"],
                          capture_output=True, text=True, check=True, cwd=tmp_path.parent).stdout.strip()
    assert here == str(Path(__file__).resolve().parents[1] / "evaluator" / "markers.py")


_SCRATCH_CHILD = """import importlib.util, sys
spec = importlib.util.spec_from_file_location("m", {machine!r})
m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m)
folder = m.scratch("depthfix-test-scratch-", {keep!r})
(folder / "capture.bin").write_bytes(bytes(1000))
print(folder, flush=True)
if {end!r} == "ctrl-c":
    raise KeyboardInterrupt
"""


def test_a_benchmark_s_scratch_folder_is_removed_at_exit_even_after_ctrl_c_and_a_kept_one_stays(
        tmp_path: Path) -> None:
    machine = str(Path(__file__).resolve().parents[1] / "benchmarks" / "machine.py")
    env = {"TMPDIR": str(tmp_path)}
    for end in ("normal", "ctrl-c"):
        code = _SCRATCH_CHILD.format(machine=machine, keep=None, end=end)
        run = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
        folder = Path(run.stdout.strip())
        assert folder.parent == tmp_path and folder.name.startswith("depthfix-test-scratch-"), run.stderr
        assert run.returncode == (0 if end == "normal" else -signal.SIGINT), run.stderr  # Python dies of the SIGINT
        assert not folder.exists(), f"{end}: {folder} left behind"
    kept = tmp_path / "kept" / "campaign"
    run = subprocess.run([sys.executable, "-c", _SCRATCH_CHILD.format(machine=machine, keep=str(kept), end="ctrl-c")],
                         env=env, capture_output=True, text=True)
    assert run.stdout.strip() == str(kept) and (kept / "capture.bin").stat().st_size == 1000
