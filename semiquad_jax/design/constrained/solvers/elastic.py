"""An elastic (smoothed ℓ1) barrier method for the rows phase: the least violation by Gauss–Newton.

The rows phase of the search (:class:`..start_solver.StartSolver`) asks for a point that satisfies the
scaled rows h(x) = 0, g(x) ≤ 0 of a :class:`~...problem.constraints.ConstrainedProblem` inside its box, from
a start far from it.  The dense interior point of interior.py linearises every row and asks the
step to satisfy them all: from a start far off, its Newton steps are tens of box widths long and
the fraction-to-the-boundary rule on the slacks cuts them to a small fraction, so it creeps.  IPOPT gets through from such starts
in its restoration phase, which minimises the ℓ1 norm of the violation with elastic variables.

This module solves that elastic problem as the whole rows phase.  Every row as an inequality,
c = [h; −h; g] ≤ 0, each with an elastic variable t_k ≥ 0 (c_k ≤ t_k) and a log barrier on t_k and
on its slack t_k − c_k, weight μ:

    minimise  Σ_k ψ_μ(c_k(y)) − μ_box Σ_i [log(y_i − lo_i) + log(hi_i − y_i)],
    ψ_μ(c) = min_t  t − μ log t − μ log(t − c)

over y = x[1:] / width (x[0] = θ̇0 fixed, as in the other polishers).  The inner minimum is in
closed form (t = (c + 2μ + R) / 2, t − c = (2μ − c + R) / 2, R = √(c² + 4μ²)), so ψ_μ is a smooth,
convex, increasing function of c: ≈ max(c, 0) where |c| ≫ μ, with slope μ / (t − c) ∈ (0, 1) and
curvature μ (1 − c / R) / (2 (t − c)²).  Its sum has the gradient Jᵀψ' and the Gauss–Newton
Hessian Jᵀ diag(ψ'') J (the rows' own curvature left out, as in Levenberg–Marquardt), with a
damping λ·max diag added; the step is cut by the fraction to the box's boundary (τ = 0.99) and
then by an Armijo backtracking search on the sum (the shorter steps evaluated in one batched
call).  μ starts at :data:`MU_START` and halves down to :data:`MU_FLOOR` whenever a step is
short (‖α dy‖ < 10⁻³) or the predicted decrease is below 10 μ.  A larger μ lets the many
satisfied rows' barrier terms outweigh the few violated ones (the solve then parks inside the
feasible side of every satisfied row); a smaller one sharpens ψ into a kinked ℓ1 with more
local minima.  A solve stops within `accept` (success, as the other rows solvers), by the
give-up schedule, at a stationary point (μ at its floor and three short steps running, or no
damping giving a decrease: a local least violation, most at the lift-off plateau), or at its
iteration limit.
"""

from __future__ import annotations

import time

import numpy as np

from ...problem.constraints import ConstrainedProblem
from .common import Evaluator, Polisher, StopRules, largest_violation
from .interior import check_open_box, scaled_start

__all__ = ["Elastic", "elastic_polisher", "elastic_row", "ITERATIONS", "GIVE_UP", "HANDOFF"]

MU_START = 0.03  # the elastic barrier's first weight
MU_FLOOR = 0.003  # … and its smallest (module docstring)
MU_FACTOR = 0.5  # μ's reduction
BOX_MU = 1e-3  # the box's log-barrier weight
DAMPING = 1e-3  # λ at the start of a solve (relative to the largest diagonal entry)
DAMPING_TRIES = 6  # λ raised tenfold at most this often per iteration before the solve stops
ARMIJO = 1e-4  # sufficient decrease
SHORT = 1e-3  # a step shorter than this (box widths) counts as short
STATIONARY = 3  # this many short steps in a row with μ at its floor: a stationary point
TAU = 0.99  # fraction to the boundary of the box
BACKTRACKS = 10  # the full step and 9 halvings (the interior point's batched trial shape)
ITERATIONS = 60
GIVE_UP = ()
# The largest violation at which it hands its point on in the search (the rows phase's hand-off
# where that is smaller; start_solver.rows_solvers): the projection onto the fine rows gets back
# to them only where the cost phase began close to the rows.
HANDOFF = 0.01


def elastic_row(c, mu: float):
    """ψ_μ(c), ψ_μ'(c), ψ_μ''(c) of rows `c` (any shape), from the closed-form elastic variable."""
    r = np.sqrt(c * c + 4.0 * mu * mu)
    t = 0.5 * ((c + 2.0 * mu) + r)
    s = 0.5 * ((2.0 * mu - c) + r)  # t − c, without cancellation where c ≫ μ
    value = t - mu * np.log(t) - mu * np.log(s)
    return value, mu / s, 0.5 * mu / s**2 * (1.0 - c / r)


def elastic_polisher(
    problem: ConstrainedProblem,
    tol: float = 1e-9,
    max_iter: int = ITERATIONS,
    give_up=GIVE_UP,
    share: Polisher | None = None,
    accept: float | None = None,
) -> Polisher:
    """The elastic method (:class:`Elastic`) on `problem`, at most `max_iter` iterations a solve,
    the compiled functions of `share` where given."""
    check_open_box(problem, "the elastic method")
    return Polisher(problem, Elastic(tol, give_up, accept), max_iter, share)


class Elastic:
    """The elastic barrier method of this module as a :class:`.common.RowsMethod`.  Rows only: a
    solve with a cost or a projection's anchor is refused.

    Arguments: `tol`, `give_up` ((iteration, violation) pairs) and `accept` (a solve stops, and
    succeeds, at its first iterate within it) as :class:`.common.StopRules`'."""

    def __init__(self, tol: float = 1e-9, give_up=GIVE_UP, accept: float | None = None):
        self.stops = StopRules(tol, give_up, accept)
        self.history: list[float] = []  # the largest scaled violation of each iterate, last solve

    def warm_up(self, ev: Evaluator) -> None:
        """Compile the values, Jacobians and the line search's batched trial values."""
        ev.warm_up(trials=BACKTRACKS - 1)

    def solve_rows(self, ev: Evaluator, x0, max_iter: int, rows) -> dict:
        """The elastic method from x0 on the equalities and the inequality rows `rows` (indices;
        None: all)."""
        if not ev.rows_only():
            raise ValueError("the elastic method solves the rows alone (cost=False, nearest=False)")
        t0 = time.perf_counter()
        y, lo, hi, sel, full = scaled_start(ev, x0, rows)

        def stacked(h, g):  # every row as an inequality c ≤ 0 (last axis)
            return np.concatenate([h, -h, g[..., sel]], axis=-1)

        def merit(c, y, mu):  # the elastic sum and the box barrier; rows (..., m), points (..., n)
            box = np.log(y - lo).sum(axis=-1) + np.log(hi - y).sum(axis=-1)
            return elastic_row(c, mu)[0].sum(axis=-1) - BOX_MU * box

        _, h, g = ev.values(full(y))
        mu, damping, short = MU_START, DAMPING, 0
        self.history = []
        message, k = "iteration limit", 0
        for k in range(max_iter + 1):
            viol = largest_violation(h, g[sel])[0]
            self.history.append(viol)
            reason = self.stops.reason(k, viol, ev.rows_only())
            if reason is not None:
                message = reason
                break
            if short >= STATIONARY:
                message = f"stationary at iteration {k} (violation {viol:.3g}): a local least violation"
                break
            if k == max_iter:
                break
            step = self._step(ev, y, lo, hi, stacked(h, g), mu, damping, full, stacked, merit, sel)
            if step is None:
                message = f"no descent at iteration {k} (violation {viol:.3g})"
                break
            y, h, g, length, slope, damping = step
            short = short + 1 if (mu <= MU_FLOOR and length < SHORT) else 0
            if length < SHORT or -slope < 10.0 * mu:
                mu = max(mu * MU_FACTOR, MU_FLOOR)
        x = np.clip(full(y), ev.problem.lower, ev.problem.upper)
        return ev.result(x, k, message, t0, self.stops)

    def _step(self, ev, y, lo, hi, c, mu, damping, full, stacked, merit, sel):
        """One damped Gauss–Newton step with its line search: (y, h, g, step length, predicted
        decrease ∇ψ·dy, the next damping), or None where no damping gives a decrease."""
        _, jh, jg = ev.jacobians(full(y))
        w = ev.width[1:]
        jac = np.vstack([jh[:, 1:], -jh[:, 1:], jg[sel, 1:]]) * w
        _, d1, d2 = elastic_row(c, mu)
        dl, du = y - lo, hi - y
        grad = jac.T @ d1 - BOX_MU / dl + BOX_MU / du
        hess = (jac.T * d2) @ jac
        hess[np.diag_indices(y.size)] += BOX_MU / dl**2 + BOX_MU / du**2
        scale = max(float(np.max(np.diag(hess))), 1e-12)
        phi0 = float(merit(c, y, mu))
        for _ in range(DAMPING_TRIES):
            a = hess.copy()
            a[np.diag_indices(y.size)] += damping * scale
            try:
                dy = np.linalg.solve(a, -grad)
            except np.linalg.LinAlgError:
                damping *= 10.0
                continue
            slope = float(grad @ dy)
            if not (np.all(np.isfinite(dy)) and slope < 0):
                damping *= 10.0
                continue
            neg = dy < 0
            a_max = min(1.0, np.min(-TAU * dl[neg] / dy[neg], initial=np.inf),
                        np.min(TAU * du[~neg] / dy[~neg], initial=np.inf))  # fmt: skip
            alphas = a_max * 0.5 ** np.arange(BACKTRACKS)
            trial = self._trial(ev, y, dy, alphas, full, stacked, merit, mu, phi0, slope)
            if trial is not None:
                j, h, g = trial
                if j == 0 and a_max >= 1.0:
                    damping = max(damping / 10.0, 1e-8)
                elif j > 2:
                    damping *= 3.0
                return y + alphas[j] * dy, h, g, alphas[j] * float(np.linalg.norm(dy)), slope, damping
            damping *= 10.0
        return None

    def _trial(self, ev, y, dy, alphas, full, stacked, merit, mu, phi0, slope):
        """The first step length of `alphas` with sufficient decrease: (its index, h, g), or None.
        The full step alone first, the shorter ones in one batched call."""
        _, h, g = ev.values(full(y + alphas[0] * dy))
        if merit(stacked(h, g), y + alphas[0] * dy, mu) <= phi0 + ARMIJO * alphas[0] * slope:
            return 0, h, g
        points = y + alphas[1:, None] * dy
        _, hs, gs = ev.batch_values(np.stack([full(p) for p in points]))
        values = merit(stacked(hs, gs), points, mu)
        ok = np.flatnonzero(np.isfinite(values) & (values <= phi0 + ARMIJO * alphas[1:] * slope))
        if ok.size == 0:
            return None
        j = int(ok[0])
        return j + 1, hs[j], gs[j]
