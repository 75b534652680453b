"""The depthfix command: help, list, and errors without tracebacks."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from depthfix.cli import main

CLI = Path(sys.executable).with_name("depthfix")
COMMANDS = {"list", "generate", "new", "check", "plan", "simulate", "evaluate", "detect", "evaluate-batch", "compare",
            "report", "demo", "import", "capture", "live", "plane", "view", "devices"}
BUILTINS = ["angled-plates", "horizontal-cylinders", "siemens-star", "spheres", "vertical-cylinders"]
CORNER_MM = 1e-4  # fixture.json stores corners to float precision


def test_help_lists_exactly_the_subcommands(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    listed = set(re.findall(r"^    ([a-z][a-z-]+)", out, flags=re.MULTILINE))
    assert listed == COMMANDS
    for cmd in sorted(COMMANDS):  # each one's own help works and names its usage
        with pytest.raises(SystemExit) as exc:
            main([cmd, "--help"])
        assert exc.value.code == 0
        assert capsys.readouterr().out.startswith(f"usage: depthfix {cmd}")


def test_list_names_every_builtin_with_a_description(capsys):
    assert main(["list"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    names = [line.split()[0] for line in lines]
    assert names == BUILTINS
    assert all(len(line.split(None, 1)[1]) > 20 for line in lines)


def test_user_mistake_is_one_clear_line_not_a_traceback(tmp_path, capsys):
    proc = subprocess.run([str(CLI), "generate", "cones", "--out", str(tmp_path)], capture_output=True,
                          encoding="utf-8")
    runs = [(proc.returncode, proc.stdout, proc.stderr, "cones")]
    code = main(["generate", "vertical_cylinders", "--out", str(tmp_path)])  # in process: the same contract
    runs.append((code, *capsys.readouterr(), "vertical_cylinders"))
    for code, out, err, name in runs:
        assert code == 2 and out == ""
        lines = err.splitlines()
        assert lines[0] == f"error: unknown fixture {name!r}"
        assert lines[1].startswith("  hint: known fixtures: " + ", ".join(BUILTINS))
        assert "Traceback" not in err and len(lines) == 2
    assert list(tmp_path.iterdir()) == []


def test_generate_writes_the_bundle_with_the_set_parameter(tmp_path, capsys):
    assert main(["generate", "vertical-cylinders", "--out", str(tmp_path), "--set", "marker_size=18"]) == 0
    from depthfix.bundle import load_bundle

    b = load_bundle(tmp_path / "vertical-cylinders")  # verifies every file's hash
    meta = json.loads((tmp_path / "vertical-cylinders" / "fixture.json").read_text())
    assert meta["parameters"]["marker_size_mm"] == 18.0
    for m in b.markers:  # each marker an 18 mm square around its centre, on the front face
        c = m.corners_mm
        np.testing.assert_allclose(np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1), 18.0, atol=CORNER_MM)
        np.testing.assert_allclose(c.mean(axis=0), m.center_mm, atol=CORNER_MM)
        np.testing.assert_allclose(c[:, 2], b.front_z_mm, atol=CORNER_MM)
    assert sorted(meta["files"]) == sorted(p.name for p in (tmp_path / "vertical-cylinders").iterdir()
                                           if p.name not in ("fixture.json", ".depthfix.json"))


def test_help_loads_no_heavy_library():
    # The CLI collects every package's subcommands; the package exports are lazy, so listing them
    # must not pull in cadquery, OpenCV, libigl, trimesh or matplotlib.
    heavy = ("cadquery", "OCP", "cv2", "igl", "trimesh", "matplotlib")
    code = ("import sys; from depthfix.cli import build_parser; build_parser(); "
            f"print(','.join(m for m in {heavy!r} if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, encoding="utf-8", check=True)
    assert proc.stdout.strip() == ""


EVALUATE_FLAGS = [
    (["--tolerance", "0"], "error: --tolerance 0 must be positive"),
    (["--tolerance", "nan"], "error: --tolerance nan must be a finite number"),
    (["--crop-tolerance", "1e308"], "error: --crop-tolerance 1e+308 must be between 0 and 25"),
    (["--crop-tolerance", "-1"], "error: --crop-tolerance -1 must be between 0 and 25"),
    (["--seed", "-5"], "error: --seed -5 must be at least 0"),
    (["--seed", "-1"], "error: --seed -1 must be at least 0"),
    (["--corners", "subpixel"], "error: --corners 'subpixel' must be one of default, joint, paper"),
    (["--corners", "PAPER"], "error: --corners 'PAPER' must be one of default, joint, paper"),
    (["--register", "icp"], "error: --register 'icp' must be one of umeyama, pnp"),
    (["--register", "PnP"], "error: --register 'PnP' must be one of umeyama, pnp"),
]


@pytest.mark.parametrize(("flags", "first_line"), EVALUATE_FLAGS)
def test_evaluate_rewords_the_library_parameter_with_its_flag(flags, first_line, capture_dir,
                                                               vertical_cylinders_bundle, capsys):
    code = main(["evaluate", str(capture_dir("vertical-cylinders")), "--fixture", str(vertical_cylinders_bundle),
                 *flags])
    err = capsys.readouterr().err
    assert code == 2 and err.splitlines()[0] == first_line, err
    assert "_mm" not in err.splitlines()[0] and "Traceback" not in err


@pytest.mark.parametrize("flags", [["--tolerance", "0"], ["--register", "icp"], ["--seed", "-2"]])
def test_evaluate_batch_rewords_the_same_flags(flags, tmp_path, capsys):
    (tmp_path / "root").mkdir()
    code = main(["evaluate-batch", str(tmp_path / "root"), "--fixtures", str(tmp_path), "--out",
                 str(tmp_path / "results"), *flags])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith(f"error: {flags[0]} "), err


@pytest.mark.parametrize("name", ["color.png", "depth.png", "intrinsics.json"])
def test_evaluate_a_file_of_a_capture_names_its_folder(name, capture_dir, vertical_cylinders_bundle, capsys):
    cap = capture_dir("vertical-cylinders")
    code = main(["evaluate", str(cap / name), "--fixture", str(vertical_cylinders_bundle)])
    lines = capsys.readouterr().err.splitlines()
    assert code == 2
    assert lines[0] == f"error: {cap / name} is a file of the capture {cap}"
    assert lines[1] == f"  hint: pass the capture folder {cap}, not one of its files"


def test_the_readmes_command_table_lists_every_command():
    import argparse
    import re
    from pathlib import Path

    from depthfix.cli import build_parser

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    table = readme.split("## The command line", 1)[1].split("\n## ", 1)[0]
    documented = set(re.findall(r"^\| `depthfix ([a-z-]+)", table, re.M))
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    assert documented == set(sub.choices) and len(documented) >= 15


_HARD_EXIT_SCRIPT = """\
import atexit, os, sys, threading, time
from pathlib import Path
class Canary:  # freed only when the interpreter tears its modules down (what it needs bound as defaults)
    def __del__(self, _write=os.write, _fd=os.open({teardown!r}, os.O_WRONLY | os.O_CREAT)):
        _write(_fd, b"torn down")
canary = Canary()
atexit.register(lambda: sys.stderr.write("exit functions ran\\n"))
def straggle():  # still running when the command returns: it waits for the result, then a while more
    while not Path({result!r}).exists():
        time.sleep(0.01)
    time.sleep(0.5)
    Path({marker!r}).write_text("done")
if {straggler}:
    threading.Thread(target=straggle).start()
sys.argv = ["depthfix", *{argv!r}]
from depthfix.cli import main
sys.exit(main())
"""


@pytest.mark.parametrize("straggler", [False, True])
def test_an_evaluate_process_ends_without_tearing_the_interpreter_down(capture_dir, bundle_dir, tmp_path, straggler):
    """``evaluate`` declares hard_exit: its exit functions run, its output is whole, its objects are never freed;
    with another (non-daemon) thread still running the process exits as usual, waiting for it."""
    cap, out, marker = capture_dir("vertical-cylinders", "gaussian:0.5"), tmp_path / "out", tmp_path / "straggler"
    teardown = tmp_path / "teardown"
    argv = ["evaluate", str(cap), "--fixture", str(bundle_dir("vertical-cylinders")), "--out", str(out)]
    script = _HARD_EXIT_SCRIPT.format(straggler=straggler, marker=str(marker), teardown=str(teardown), argv=argv,
                                      result=str(out / "result.json"))
    proc = subprocess.run([sys.executable, "-c", script],
                          capture_output=True, encoding="utf-8", cwd="/")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.rstrip().endswith(f"wrote {out}/result.json, {out}/errors.ply")  # flushed whole
    assert json.loads((out / "result.json").read_text(encoding="utf-8"))["metrics"]["totals"]["rmse_mm"] > 0
    assert "exit functions ran" in proc.stderr
    assert (teardown.read_text() == "torn down") == straggler  # the usual exit only when a thread still runs
    assert marker.exists() == straggler


def test_main_called_with_argv_returns_its_code_and_never_exits_the_caller(capture_dir, bundle_dir, tmp_path):
    cap = capture_dir("vertical-cylinders", "gaussian:0.5")
    code = main(["evaluate", str(cap), "--fixture", str(bundle_dir("vertical-cylinders")), "--quiet"])
    assert code == 0  # reached: the in-process call returned
