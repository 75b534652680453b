"""Hostile numbers everywhere: every mutation gets a result or one ``error:`` line, never a crash.

Each numeric command-line option, and each field of intrinsics.json, is set in
turn to NaN, +-inf, 1e308, -1, 0, a string and a list. Every run must exit 0
(a valid value) or 2 with a first line ``error: ...``: no traceback, no hang,
no death by a signal, and the inputs unchanged. The runs happen in one child
process (so a segfault fails the test instead of killing pytest), each under an
alarm.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from depthfix.hashing import sha256_file

VALUES = ["nan", "inf", "-inf", "1e308", "-1", "0", "abc", "1,2"]
ALARM_S = 120  # longer than any valid run here takes; a hang trips it

_DRIVER = r'''
import contextlib, io, json, signal, sys, traceback
from depthfix.cli import main

class Hang(BaseException):
    pass

def _alarm(signum, frame):
    raise Hang()

signal.signal(signal.SIGALRM, _alarm)
for argv in json.loads(sys.stdin.read()):
    err = io.StringIO()
    signal.alarm(ALARM_S)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            rc = main(argv)
    except SystemExit as exc:
        rc = exc.code if isinstance(exc.code, int) else 2
    except Hang:
        rc = "hang"
    except BaseException:
        rc = "traceback"
        err.write(traceback.format_exc())
    finally:
        signal.alarm(0)
    print(json.dumps({"argv": argv, "rc": rc, "stderr": err.getvalue()}), flush=True)
'''.replace("ALARM_S", str(ALARM_S))


def _run(cases: list[list[str]], cwd: Path) -> list[dict]:
    proc = subprocess.run([sys.executable, "-c", _DRIVER], input=json.dumps(cases), capture_output=True,
                          encoding="utf-8", cwd=cwd, timeout=ALARM_S * len(cases) + 60)
    assert proc.returncode == 0, f"the driver died ({proc.returncode}): {proc.stderr[-2000:]}"
    return [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]


def _check(results: list[dict], expected: int) -> None:
    assert len(results) == expected
    bad = [r for r in results
           if r["rc"] not in (0, 2) or (r["rc"] == 2 and not r["stderr"].startswith("error: "))
           or "Traceback" in r["stderr"]]
    assert not bad, "\n".join(f"{r['argv']}: {r['rc']}: {r['stderr'][-600:]}" for r in bad)


def _hashes(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): sha256_file(p) for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.slow
def test_every_numeric_option_mutated(vertical_cylinders_bundle, capture_dir, tmp_path):
    bundle = str(vertical_cylinders_bundle)
    capture = capture_dir("vertical-cylinders", "none")
    before = {"bundle": _hashes(vertical_cylinders_bundle), "capture": _hashes(capture)}
    options = {
        ("simulate", bundle, "--out", "sim"): ["--distance", "--tilt-x", "--tilt-y", "--n", "--seed",
                                               "--depth-scale"],
        ("evaluate", str(capture), "--fixture", bundle): ["--tolerance", "--crop-tolerance", "--seed", "--depth-scale",
                                                          "--frame"],
        ("plan", bundle): ["--distance"],
        ("check", "vertical-cylinders"): ["--rotate"],
        ("demo", "--out", "demo"): ["--samples", "--distance"],
    }
    cases = [[*head, f"{flag}={value}"] for head, flags in options.items() for flag in flags for value in VALUES]
    cases += [["simulate", bundle, "--out", "sim", "--shift", f"{v},0"] for v in VALUES]
    cases += [["simulate", bundle, "--out", "sim", "--noise", f"gaussian:{v}"] for v in VALUES]
    cases += [["check", "vertical-cylinders", "--set", f"{name}={v}"] for name in
              ("plate_width_mm", "kerf_mm", "marker_size_mm", "radii_mm") for v in VALUES]
    # a valid run writes, so each gets a fresh --out: number the outputs
    for i, argv in enumerate(cases):
        if "--out" in argv:
            argv[argv.index("--out") + 1] += f"-{i}"
    results = _run(cases, tmp_path)
    _check(results, len(cases))
    assert {"bundle": _hashes(vertical_cylinders_bundle), "capture": _hashes(capture)} == before
    refused = sum(r["rc"] == 2 for r in results)
    assert refused >= 0.8 * len(cases)  # most of these values are nonsense for every option


@pytest.mark.slow
@pytest.mark.parametrize("field", ["width", "height", "fx", "fy", "ppx", "ppy", "depth_scale", "model", "coeffs"])
def test_every_intrinsics_field_mutated(field, vertical_cylinders_bundle, capture_dir, tmp_path):
    source = capture_dir("vertical-cylinders", "none")
    cases = []
    for i, value in enumerate(VALUES):
        cap = tmp_path / f"cap{i}"
        shutil.copytree(source, cap)
        data = json.loads((cap / "intrinsics.json").read_text(encoding="utf-8"))
        parsed = {"nan": float("nan"), "inf": float("inf"), "-inf": -float("inf"), "1e308": 1e308, "-1": -1,
                  "0": 0, "abc": "abc", "1,2": [1, 2]}[value]
        data[field] = parsed
        (cap / "intrinsics.json").write_text(json.dumps(data), encoding="utf-8")  # NaN and Infinity as JSON allows
        cases.append(["evaluate", str(cap), "--fixture", str(vertical_cylinders_bundle)])
    before = [_hashes(Path(c[1])) for c in cases]
    results = _run(cases, tmp_path)
    _check(results, len(cases))
    assert [_hashes(Path(c[1])) for c in cases] == before
