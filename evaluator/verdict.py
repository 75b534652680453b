"""Pass or fail: a result's headline against the limits a production line sets.

One home for the verdict that ``depthfix evaluate --max-rmse MM
--min-density D`` prints (exit 1 on a fail) and that ``depthfix report``
shows. It judges the headline, ``metrics.totals``: for a sequence that is
each figure's median over its frames, what one frame gives
(:mod:`depthfix.evaluator.sequences`), never the temporal-median frame's
systematic error. A limit whose metric has no value fails: a gate does not
pass a camera it could not measure.

>>> a = Acceptance(max_rmse_mm=0.3)
>>> v = a.judge({"rmse_mm": 0.43, "density_px_per_mm2": 1.5})
>>> v.passed, v.describe()
(False, 'fail: rmse_mm 0.43 mm > 0.3 mm')
>>> Acceptance(max_rmse_mm=0.5, min_density_px_per_mm2=1.0).judge({"rmse_mm": 0.43,
...     "density_px_per_mm2": 1.5}).describe()
'pass: rmse_mm 0.43 mm <= 0.5 mm, density_px_per_mm2 1.5 1/mm² >= 1 1/mm²'
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from depthfix.bounds import check_number

__all__ = ["Acceptance", "Check", "Verdict"]

_MAX_LIMIT = 1e6


@dataclass(frozen=True)
class Check:
    """One limit against its value.

    Attributes
    ----------
    metric : str
        ``rmse_mm`` or ``density_px_per_mm2``.
    limit : float
        In the metric's unit.
    relation : {"<=", ">="}
        What the value must be to the limit.
    value : float or None
        The headline's value (``None``: missing, which fails).
    unit : str
    """

    metric: str
    limit: float
    relation: str
    value: float | None
    unit: str

    @property
    def passed(self) -> bool:
        """The value meets the limit (a missing value does not)."""
        if self.value is None:
            return False
        return self.value <= self.limit if self.relation == "<=" else self.value >= self.limit

    def describe(self) -> str:
        """``rmse_mm 0.43 mm > 0.3 mm``."""
        if self.value is None:
            return f"{self.metric} has no value (limit {self.relation} {self.limit:g} {self.unit})"
        rel = self.relation if self.passed else {"<=": ">", ">=": "<"}[self.relation]
        return f"{self.metric} {self.value:.4g} {self.unit} {rel} {self.limit:g} {self.unit}"

    def to_json(self) -> dict[str, Any]:
        """The check as ``result.json``'s ``verdict.checks[i]``."""
        return {"metric": self.metric, "limit": self.limit, "relation": self.relation, "value": self.value,
                "unit": self.unit, "passed": self.passed}


@dataclass(frozen=True)
class Verdict:
    """The checks of one result.

    Attributes
    ----------
    checks : tuple of Check
    """

    checks: tuple[Check, ...]

    @property
    def passed(self) -> bool:
        """Every check passed."""
        return all(c.passed for c in self.checks)

    def describe(self) -> str:
        """``pass: ...`` or ``fail: ...`` naming the failed checks first."""
        ordered = sorted(self.checks, key=lambda c: c.passed)
        return ("pass: " if self.passed else "fail: ") + ", ".join(c.describe() for c in ordered)

    def to_json(self) -> dict[str, Any]:
        """``result.json``'s ``verdict``."""
        return {"passed": self.passed, "judged": "metrics.totals (a sequence: the median over its frames)",
                "checks": [c.to_json() for c in self.checks]}


@dataclass(frozen=True)
class Acceptance:
    """The limits a result must meet.

    Attributes
    ----------
    max_rmse_mm : float or None, mm
        ``rmse_mm`` at most this; 0 to 1e6.
    min_density_px_per_mm2 : float or None, 1/mm²
        ``density_px_per_mm2`` at least this; 0 to 1e6.

    Raises
    ------
    ParameterError
        For a limit that is not a finite number in range.
    """

    max_rmse_mm: float | None = None
    min_density_px_per_mm2: float | None = None

    def __post_init__(self) -> None:
        for name in ("max_rmse_mm", "min_density_px_per_mm2"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, check_number(name, v, low=0.0, high=_MAX_LIMIT))

    @property
    def given(self) -> bool:
        """Some limit was set."""
        return self.max_rmse_mm is not None or self.min_density_px_per_mm2 is not None

    def judge(self, totals: Mapping[str, Any]) -> Verdict:
        """The verdict on a headline (``metrics.totals``)."""
        def value(key: str) -> float | None:
            v = totals.get(key)
            return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None

        checks = []
        if self.max_rmse_mm is not None:
            checks.append(Check("rmse_mm", self.max_rmse_mm, "<=", value("rmse_mm"), "mm"))
        if self.min_density_px_per_mm2 is not None:
            checks.append(Check("density_px_per_mm2", self.min_density_px_per_mm2, ">=",
                                value("density_px_per_mm2"), "1/mm²"))
        return Verdict(tuple(checks))
