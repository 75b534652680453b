"""The paper's Tables I and II beside the demo's: each simulated median with the published figure.

The paper (Table I: three cameras at 610 mm, 3 samples, median; Table II: the
D415 on horizontal and vertical cylinders) gives RMSE in m and a density labelled
in square metres whose values, times 1000, are densities in 1/mm² (0.00144: 1.44, of
the order of a D415's (f / z)² = 2.3 at 610 mm); both are converted here to the
demo's ``rmse_mm`` and ``density_px_per_mm2``. Its "Cylinders" row is the
vertical-cylinders fixture.
"""

from __future__ import annotations

import statistics
from collections.abc import Iterable, Sequence

from depthfix.campaign.results import Record

__all__ = ["PAPER_TABLE1", "PAPER_TABLE2", "beside_paper", "medians", "with_paper"]

PAPER_TABLE1: dict[tuple[str, str], dict[str, float]] = {
    ("vertical-cylinders", "rmse_mm"): {"D415": 1.77, "D435": 2.00, "ZEDM": 3.19},
    ("vertical-cylinders", "density_px_per_mm2"): {"D415": 1.44, "D435": 1.37, "ZEDM": 1.97},
    ("spheres", "rmse_mm"): {"D415": 2.69, "D435": 4.15, "ZEDM": 5.32},
    ("spheres", "density_px_per_mm2"): {"D415": 1.50, "D435": 0.98, "ZEDM": 1.82},
    ("angled-plates", "rmse_mm"): {"D415": 2.23, "D435": 2.86, "ZEDM": 3.24},
    ("angled-plates", "density_px_per_mm2"): {"D415": 1.45, "D435": 1.40, "ZEDM": 2.23},
}
"""The paper's Table I, ``{(fixture, metric): {camera: value}}`` (mm; 1/mm²)."""

PAPER_TABLE2: dict[tuple[str, str], float] = {
    ("horizontal-cylinders", "rmse_mm"): 3.43, ("horizontal-cylinders", "density_px_per_mm2"): 0.67,
    ("vertical-cylinders", "rmse_mm"): 1.77, ("vertical-cylinders", "density_px_per_mm2"): 1.44,
}
"""The paper's Table II (the D415), ``{(fixture, metric): value}``."""


def medians(records: Iterable[Record]) -> dict[tuple[str, str, str], float]:
    """``{(camera, fixture, metric): median over the samples}`` of the successful records' totals."""
    values: dict[tuple[str, str, str], list[float]] = {}
    for r in records:
        if not r.ok:
            continue
        totals = r.data.get("metrics", {}).get("totals", {})
        for metric in ("rmse_mm", "density_px_per_mm2"):
            v = totals.get(metric)
            if isinstance(v, int | float):
                values.setdefault((str(r.groups.get("camera", "")), r.fixture, metric), []).append(float(v))
    return {k: statistics.median(v) for k, v in values.items()}


def beside_paper(records: Iterable[Record], cameras: Sequence[str], table: int = 1) -> str:
    """A Markdown table of the demo's medians with the paper's figure beside each, ``depthfix (paper)``.

    Parameters
    ----------
    records : iterable of Record
    cameras : sequence of str
        Columns (Table I); Table II is the D415's alone.
    table : {1, 2}
        Which of the paper's tables.

    Returns
    -------
    str
        Empty when no cell has both figures.
    """
    med = medians(records)
    rows: list[str] = []
    if table == 1:
        cols = [c for c in cameras if any(c in v for v in PAPER_TABLE1.values())]
        rows = ["| fixture | metric | " + " | ".join(cols) + " |", "|---|---|" + "---|" * len(cols)]
        for (fixture, metric), paper in PAPER_TABLE1.items():
            cells = [_cell(med.get((c, fixture, metric)), paper.get(c)) for c in cols]
            rows.append(f"| {fixture} | {metric} | " + " | ".join(cells) + " |")
    else:
        rows = ["| fixture | rmse_mm | density_px_per_mm2 |", "|---|---|---|"]
        for fixture in ("horizontal-cylinders", "vertical-cylinders"):
            cells = [_cell(med.get(("D415", fixture, m)), PAPER_TABLE2[(fixture, m)])
                     for m in ("rmse_mm", "density_px_per_mm2")]
            rows.append(f"| {fixture} | " + " | ".join(cells) + " |")
    return "\n".join(rows) + "\n" if med else ""


def _cell(value: float | None, paper: float | None) -> str:
    shown = "-" if value is None else f"{value:.3g}"
    return shown if paper is None else f"{shown} ({paper:g})"



def with_paper(table1: str, table2: str, records: Sequence[Record], table2_records: Sequence[Record],
               cameras: Sequence[str]) -> tuple[str, str]:
    """The demo's Markdown tables, each followed by its :func:`beside_paper` table (Table II only when shown)."""
    paper1 = beside_paper(records, cameras, 1)
    paper2 = beside_paper([r for r in table2_records if r.groups.get("camera") == "D415"], cameras, 2)
    if paper1:
        table1 += "\nBeside the paper's Table I, depthfix (paper), median of the samples:\n\n" + paper1
    if table2 and paper2:
        table2 += "\nBeside the paper's Table II (D415), depthfix (paper), median of the samples:\n\n" + paper2
    return table1, table2
