"""One spelling per unit: the metric registry's, in every report, table, plot axis and CLI text (issue 20)."""

from __future__ import annotations

import re
from pathlib import Path

from depthfix.campaign.figures import axis_label
from depthfix.evaluator import catalog

ROOT = Path(__file__).resolve().parents[1]
# the density's other spellings seen before issue 20 (its name, density_px_per_mm2, is a name, not a unit)
OTHER_DENSITY = re.compile(r"px/mm2|px/mm²|points / mm²|points per mm²|(?<!density_)px_per_mm2")


def test_the_density_is_spelled_as_the_registry_spells_it():
    assert catalog.metric("density_px_per_mm2").unit == "1/mm²"
    assert axis_label("density_px_per_mm2") == "density_px_per_mm2, 1/mm²"
    found = []
    for path in [*ROOT.glob("*.md"), *ROOT.glob("docs/*.md"), *ROOT.glob("*/*.py")]:
        if path.parent.name == "tests":
            continue
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if OTHER_DENSITY.search(line):
                found.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()}")
    assert not found, "\n".join(found)
