"""The least-squares solver of the sphere and cylinder fits (:mod:`depthfix.evaluator.metrology.fits`).

:func:`minimise` is Newton's method on analytic residuals, vectorised over the
points. Each step solves ``(J^T J + S) dx = -J^T f`` with the analytic
Jacobian J and the second-order term ``S = sum f_i Hess(f_i)``, about the
current state (a fit may re-parameterise there at every step, as the
cylinder's axis is; the model hands over the normal equations ``J^T J`` and
``J^T f`` with S, which it may sum in one matrix product, rather than J).
Where ``J^T J + S`` is not positive definite, or a step raises the cost, a
Levenberg-Marquardt step ``(J^T J + lambda diag(J^T J)) dx = -J^T f`` is taken
instead, lambda growing tenfold until the cost falls. The fit converged when a
step's length falls under ``1e-10 (1e-10 + |x|)`` (x: the centre and radius,
or the radius) within 200 evaluations. Newton converges quadratically where
Gauss-Newton crawls (a thin cylinder in noise of its own size): the step after
one of 1e-10 would be of order 1e-20, so the fit ends at the least-squares
minimum to round-off, and the threshold lies far from the round-off floor
(about 1e-13), so the evaluation count does not change with round-off either.
:func:`standard_error` gives a parameter's standard error at the minimum from
``J^T J`` there.

A straight line (linear residuals, ``S = 0``: one Newton step lands on the
minimum), against NumPy's ``polyfit`` and its covariance:

>>> x = np.array([0.0, 1, 2, 3])
>>> y = 2 * x + 1 + np.array([0.1, -0.1, -0.1, 0.1])
>>> a = np.column_stack((x, np.ones_like(x)))
>>> def line(s):
...     f = s[0] * x + s[1] - y
...     return f, a.T @ a, a.T @ f, np.zeros((2, 2))
>>> sol = minimise(line, np.zeros(2), lambda s, dx: s + dx, lambda s: float(np.linalg.norm(s)))
>>> sol.converged, sol.evaluations, np.allclose(sol.state, np.polyfit(x, y, 1), rtol=0, atol=1e-12)
(True, 3, True)
>>> slope_cov = np.polyfit(x, y, 1, cov=True)[1][0, 0]
>>> bool(np.isclose(standard_error(sol.jtj, sol.residuals, 0), np.sqrt(slope_cov), rtol=1e-9))
True
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Model", "Solution", "minimise", "standard_error"]

_XTOL = 1e-10  # with quadratic convergence the next step would be ~1e-20: the state is exact to round-off
_MAX_EVALUATIONS = 200
_COST_ROUNDOFF = 1e-14  # relative: a sum of squares of n residuals, each to 1e-16


def standard_error(jtj: np.ndarray, residuals: np.ndarray, index: int) -> float:
    """Standard error of parameter ``index`` at a least-squares minimum (NaN without redundancy).

    The square root of the diagonal of ``(J^T J)^-1 |f|^2 / (n - k)``.

    Parameters
    ----------
    jtj : (k, k) float
        ``J^T J`` of the residuals' Jacobian J at the minimum.
    residuals : (n,) float
    index : int
        The parameter, ``0 <= index < k``.

    Returns
    -------
    float
        NaN with ``n <= k`` or a singular ``J^T J``.
    """
    dof = len(residuals) - jtj.shape[0]
    if dof <= 0:
        return float("nan")
    try:
        cov = np.linalg.inv(jtj) * float(residuals @ residuals) / dof
    except np.linalg.LinAlgError:
        return float("nan")
    v = cov[index, index]
    return math.sqrt(v) if v >= 0 else float("nan")


@dataclass(frozen=True, eq=False)
class Solution:
    """Where :func:`minimise` stopped: the state, its residuals and ``J^T J`` (k, k), and why."""

    state: Any
    residuals: np.ndarray
    jtj: np.ndarray
    evaluations: int
    converged: bool
    message: str


Model = Callable[[Any], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]


def minimise(model: Model, state: Any, retract: Callable[[Any, np.ndarray], Any],
            size: Callable[[Any], float]) -> Solution:
    """Minimise ``|f|^2`` by Newton steps, Levenberg-Marquardt where they fail (see the module docstring).

    Parameters
    ----------
    model : callable
        ``state -> (f (n,), J^T J (k, k), J^T f (k,), S (k, k))``: the
        residuals, the normal equations of their Jacobian J and the
        second-order term ``sum f_i Hess(f_i)`` about ``state``.
    state : object
        The start.
    retract : callable
        ``(state, dx (k,)) -> state``: the state moved by a step.
    size : callable
        ``state -> |x|``, the scale of the step tolerance.
    """
    f, jtj, g, s2 = model(state)
    evaluations, lam = 1, 0.0
    cost = float(f @ f)
    if not math.isfinite(cost):
        return Solution(state, f, jtj, evaluations, False, "the start gives non-finite residuals")
    while evaluations < _MAX_EVALUATIONS:
        step = None
        if lam == 0.0:
            h = jtj + s2
            try:
                np.linalg.cholesky(h)  # Newton only where its model has a minimum
                step = np.linalg.solve(h, -g)
            except np.linalg.LinAlgError:
                lam = 1e-6
        if step is None:
            d = np.diag(jtj).copy()
            d[d <= 0] = 1.0
            try:
                step = np.linalg.solve(jtj + lam * np.diag(d), -g)
            except np.linalg.LinAlgError:
                return Solution(state, f, jtj, evaluations, False, "a singular Jacobian")
        small = float(np.linalg.norm(step)) <= _XTOL * (_XTOL + size(state))
        new = retract(state, step)
        fn, jn, gn, sn = model(new)
        evaluations += 1
        cn = float(fn @ fn)
        # near the minimum the decrease a step makes is below the cost's round-off: a cost equal to
        # round-off is no rise (else the wandering that follows would depend on the last bits)
        if math.isfinite(cn) and cn <= cost * (1.0 + _COST_ROUNDOFF):
            state, f, jtj, g, s2, cost = new, fn, jn, gn, sn, cn
            lam = 0.0 if lam <= 1e-5 else lam / 10.0
            if small:
                return Solution(state, f, jtj, evaluations, True, "the step fell under xtol")
            continue
        if small:  # a step this small that does not lower the cost is round-off: the minimum
            return Solution(state, f, jtj, evaluations, True, "the step fell under xtol")
        lam = 1e-6 if lam == 0.0 else lam * 10.0
    return Solution(state, f, jtj, evaluations, False, f"no convergence within {_MAX_EVALUATIONS} evaluations")
