"""What a demo re-run may reuse: bundles, captures and the report, checked before any worker starts."""

import shutil
from pathlib import Path
from types import SimpleNamespace

import pytest

from depthfix.campaign import uptodate
from depthfix.campaign.uptodate import REPORT_INPUTS_FILE, bundle_fresh, remember_report, report_fresh, report_key


def _results(root: Path) -> Path:
    for rel, text in {"D415/spheres/000/result.json": '{"a": 1}', "D415/spheres/001/error.json": '{"e": 2}'}.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text, encoding="utf-8")
    return root


def test_the_report_key_follows_every_input(tmp_path):
    root = _results(tmp_path / "results")
    key = report_key([root], "intro")
    assert report_key([root], "intro") == key
    assert report_key([root], "other intro") != key
    (root / "D415/spheres/000/result.json").write_text('{"a": 2}', encoding="utf-8")
    edited = report_key([root], "intro")
    assert edited != key
    (root / "D415/spheres/002").mkdir()
    (root / "D415/spheres/002/result.json").write_text('{"a": 3}', encoding="utf-8")
    added = report_key([root], "intro")
    assert added != edited
    hidden = root / "D415/spheres/.003.123.tmp"  # a result still being written is not an input yet
    hidden.mkdir()
    (hidden / "result.json").write_text("{}", encoding="utf-8")
    assert report_key([root], "intro") == added
    assert report_key([root, tmp_path / "missing"], "intro") == added
    (root / "campaign.json").write_text('{"counts": {"skipped": 3}}', encoding="utf-8")  # the batch's own record
    assert report_key([root], "intro") == added


def test_the_report_key_follows_depthfix_source(tmp_path, monkeypatch):
    root = _results(tmp_path / "results")
    key = report_key([root], "intro")
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "mod.py").write_text("x = 1\n", encoding="utf-8")

    spec = SimpleNamespace(submodule_search_locations=[str(pkg)])
    monkeypatch.setattr(uptodate.importlib.util, "find_spec", lambda name: spec)
    other = report_key([root], "intro")
    assert other != key
    (pkg / "mod.py").write_text("x = 2\n", encoding="utf-8")
    assert report_key([root], "intro") != other


@pytest.mark.parametrize("spoil", ["report edited", "inputs file missing", "inputs file broken", "key differs"])
def test_a_report_is_reused_only_as_written_from_the_same_inputs(tmp_path, spoil):
    report = tmp_path / "report.html"
    report.write_text("<html>one</html>", encoding="utf-8")
    remember_report(report, "k" * 64)
    assert report_fresh(report, "k" * 64)
    key = "k" * 64
    if spoil == "report edited":
        report.write_text("<html>two</html>", encoding="utf-8")
    elif spoil == "inputs file missing":
        (tmp_path / REPORT_INPUTS_FILE).unlink()
    elif spoil == "inputs file broken":
        (tmp_path / REPORT_INPUTS_FILE).write_text("{not json", encoding="utf-8")
    else:
        key = "j" * 64
    assert not report_fresh(report, key)


@pytest.mark.parametrize("spoil", ["none", "missing", "edited", "other version"])
def test_bundle_freshness_is_checked_without_the_generator(vertical_cylinders_bundle, tmp_path, monkeypatch, spoil):
    dst = tmp_path / "vc"
    shutil.copytree(vertical_cylinders_bundle, dst)
    if spoil == "missing":
        (dst / "fixture.json").unlink()
    elif spoil == "edited":
        ref = dst / "reference.ply"
        ref.write_bytes(ref.read_bytes() + b"\0")
    elif spoil == "other version":
        monkeypatch.setattr(uptodate, "__version__", "0.0.0-other")
    assert bundle_fresh(dst) is (spoil == "none")
