"""Every ``>>>`` example in the packages runs and passes; none is skipped.

Examples run through the installed module names (``depthfix.evaluator.markers``),
the one identity each module has. They may use ``bundle_path`` (a built
vertical-cylinders bundle) and ``capture_path`` (a noise-free simulated D415
capture of it at 610 mm), made once per session.
"""

from __future__ import annotations

import doctest
import importlib
import os
from pathlib import Path

import pytest
from sourcetree import modules

ROOT = Path(__file__).resolve().parents[1]
MODULES = sorted(name for name, p in modules().items()
                 if not name.startswith("depthfix.fixtures") and ">>>" in p.read_text(encoding="utf-8"))


def test_no_example_is_skipped():
    skipped = [p for p in modules().values() if "doctest: +SKIP" in p.read_text(encoding="utf-8")]
    assert skipped == []


@pytest.mark.parametrize("name", MODULES)
def test_examples_run(name, vertical_cylinders_bundle, capture_dir, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # examples that write, write here
    module = importlib.import_module(name)
    globs = {**vars(module), "bundle_path": vertical_cylinders_bundle, "os": os,
             "capture_path": capture_dir("vertical-cylinders", "none")}
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    examples = 0
    for test in finder.find(module, name, globs=globs):
        examples += len(test.examples)
        runner.run(test)
    result = runner.summarize(verbose=False)
    assert examples > 0
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {name}"
