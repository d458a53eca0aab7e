"""Exact-constraint polish: scipy's SLSQP on a :class:`~...problem.constraints.ConstrainedProblem`.

SLSQP runs one candidate at a time in the physical parameters x, scaled by the box (y = x / width),
with the box as bounds (x[0] = θ̇0 is fixed: the fast path derives it), on the rows' values and
exact Jacobians of the :class:`.common.Evaluator` it is handed.  A candidate is accepted when
‖h‖∞ ≤ `tol` and max g ≤ `tol`.  :func:`slsqp_polisher` gives the :class:`.common.Polisher` that
callers use.
"""

from __future__ import annotations

import time
import warnings

import numpy as np
from scipy.optimize import minimize

from ...problem.constraints import ConstrainedProblem
from .common import Evaluator, Polisher, StopRules, largest_violation

__all__ = ["Slsqp", "slsqp_polisher"]


def slsqp_polisher(
    problem: ConstrainedProblem,
    tol: float = 1e-9,
    max_iter: int = 200,
    share: Polisher | None = None,
    working_set: float | None = None,
    diverged: tuple | None = None,
) -> Polisher:
    """SLSQP (:class:`Slsqp`) on `problem`, at most `max_iter` iterations a solve, the compiled
    functions of `share` where given, on a working set (`working_set`, :class:`.common.Polisher`)."""
    return Polisher(problem, Slsqp(tol, diverged), max_iter, share, working_set)


class Slsqp:
    """SLSQP as a :class:`.common.RowsMethod`.

    Arguments:
        tol: feasibility tolerance on the scaled rows.
        diverged: None, or (n, v): a solve stops where each of its last n iterates violates a row
            by more than v (scaled), the message "diverged at iteration k (violation …)".  A
            projection that fails does so at once, its violation far above the rows from its
            first iterate on; one that succeeds may jump above them for an iterate or two.
    """

    def __init__(self, tol: float = 1e-9, diverged: tuple | None = None):
        self.stops = StopRules(tol)
        if diverged is not None and not (len(diverged) == 2 and int(diverged[0]) >= 1 and diverged[1] > 0):
            raise ValueError(f"`diverged` must be None or (n >= 1, violation > 0), got {diverged}")
        self.diverged = None if diverged is None else (int(diverged[0]), float(diverged[1]))
        self.history: list[float] = []  # the largest violation of each iterate (kept with `diverged`)

    def warm_up(self, ev: Evaluator) -> None:
        ev.warm_up()

    def solve_rows(self, ev: Evaluator, x0, max_iter: int, rows) -> dict:
        """SLSQP from x0 on the equalities and the inequality rows `rows` (indices; None: all),
        in the variables scaled by the box (y = x / width)."""
        problem = ev.problem
        x0 = np.clip(np.asarray(x0, dtype=float), problem.lower, problem.upper)
        fixed = x0[0]
        sel = slice(None) if rows is None else np.asarray(rows)
        w = ev.width[1:]

        def full(y):
            return np.concatenate([[fixed], y * w])

        # The cost's value and gradient apart: SLSQP's line search asks for values only, and
        # each gradient here is the whole Jacobian of the rows.
        def fun(y):
            return ev.values(full(y))[0]

        def grad(y):
            return ev.jacobians(full(y))[0][1:] * w

        cons = [
            dict(
                type="eq",
                fun=lambda y: ev.values(full(y))[1],
                jac=lambda y: ev.jacobians(full(y))[1][:, 1:] * w,
            ),
            dict(
                type="ineq",
                fun=lambda y: -ev.values(full(y))[2][sel],
                jac=lambda y: -ev.jacobians(full(y))[2][sel, 1:] * w,
            ),
        ]
        bounds = list(zip(problem.lower[1:] / w, problem.upper[1:] / w, strict=True))
        t0 = time.perf_counter()
        recent: list[float] = []  # the largest violation of each iterate (`diverged`)
        self.history = recent

        def watch(y):
            _, h, g = ev.values(full(y))
            recent.append(largest_violation(h, g[sel])[0])
            n, v = self.diverged
            if len(recent) >= n and min(recent[-n:]) > v:
                raise StopIteration

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = minimize(
                fun,
                x0[1:] / w,
                jac=grad,
                method="SLSQP",
                bounds=bounds,
                constraints=cons,
                callback=None if self.diverged is None else watch,
                options=dict(maxiter=max_iter, ftol=1e-10),
            )
        x = np.clip(full(res.x), problem.lower, problem.upper)
        message = str(res.message)
        if res.status == 99 and recent:  # stopped by `watch`
            message = f"diverged at iteration {len(recent)} (violation {recent[-1]:.3g})"
        return ev.result(x, int(res.nit), message, t0, self.stops)
