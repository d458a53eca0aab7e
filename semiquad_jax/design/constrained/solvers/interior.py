"""A dense primal-dual interior point for the rows phase: few variables, many rows.

The rows phase of the search (:class:`..start_solver.StartSolver`) asks for a point that satisfies the
scaled rows h(x) = 0, g(x) ≤ 0 of a :class:`~...problem.constraints.ConstrainedProblem` inside its box, from
a start far from it.  IPOPT does that reliably, but spends most of an iteration inside itself
(MUMPS on a sparse KKT matrix of some thousand rows for a few dozen variables), several times
what the rows and their Jacobian cost.  With so few variables the Newton system condenses
to a dense (n + p) × (n + p) one (p equalities), which numpy solves in microseconds.

The method is IPOPT's (Wächter & Biegler 2006) cut to what a feasibility problem needs:

* variables y = x[1:] / width (x[0] = θ̇0 fixed, as in the other polishers), the box as
  log-barrier bounds, a slack s ≥ 0 per inequality (g + s = 0), barrier parameter μ fixed at
  :data:`MU` (a rows-only solve stops at its first iterate within `accept`, long before μ would
  fall);
* the Hessian of the Lagrangian taken as a proximal term δ·I, δ ≥ :data:`PROXIMAL` (a feasibility
  problem needs little curvature): the primal-dual
  barrier terms alone give the condensed matrix Σ_y + δI + J_gᵀ Σ_s J_g, positive definite;
* the fraction-to-the-boundary rule (τ = 0.99) and IPOPT's filter line search on
  (θ = ‖h‖₁ + ‖g + s‖₁, the barrier function), at most :data:`BACKTRACKS` halvings;
* where no step is accepted, a cheap restoration: the slacks below −g raised to it (the
  residual g + s of those rows, satisfied ones, is then 0; a violated row keeps g + s > 0), the
  filter cleared and δ raised tenfold (a shorter, more gradient-like step; it falls back tenfold
  after each accepted step); where δ is at its largest and no slack is below −g, the solve stops
  (the next iteration would be the same).

It has no second-order correction, no watchdog and no restoration phase of its own, so it fails
from starts that IPOPT gets through; :class:`..start_solver.StartSolver` therefore runs it first, with an
early give-up schedule (:data:`GIVE_UP`), after the elastic method and before IPOPT where asked.
"""

from __future__ import annotations

import time

import numpy as np

from ...problem.constraints import ConstrainedProblem
from .common import Evaluator, Polisher, StopRules, largest_violation

__all__ = ["InteriorPoint", "interior_polisher", "scaled_start", "GIVE_UP", "ITERATIONS"]

MU = 0.1  # the barrier parameter (IPOPT's initial one)
TAU = 0.99  # fraction to the boundary
BOUND_PUSH = 0.01  # the start moved this far inside the box (relative), as IPOPT's bound_push
SLACK_FLOOR = 0.01  # the slacks' smallest start value (IPOPT's bound_push on the slacks)
BACKTRACKS = 10  # halvings of the step per line search before a restoration
# The filter's constants (IPOPT's names and defaults).
GAMMA_THETA, GAMMA_PHI, ETA_PHI, S_THETA, S_PHI = 1e-5, 1e-8, 1e-8, 1.1, 2.3
KAPPA_SIGMA = 1e10  # bound multipliers kept within this factor of μ / slack
PROX_MAX = 1e4  # the restoration's largest proximal term δ
# δ's floor (variables in box widths): without it the tiny problem of the tests creeps linearly
# (no curvature along its circle).
PROXIMAL = 0.1
# Its iteration limit and give-up schedule in StartSolver: the failures plateau early, so a
# start still far from the rows after a few dozen iterations is given up.
ITERATIONS = 60
GIVE_UP = ((15, 12.0), (20, 6.0), (30, 1.6), (40, 1.1))


def interior_polisher(
    problem: ConstrainedProblem,
    tol: float = 1e-9,
    max_iter: int = ITERATIONS,
    give_up=(),
    share: Polisher | None = None,
    accept: float | None = None,
    proximal: float = PROXIMAL,
) -> Polisher:
    """The interior point (:class:`InteriorPoint`) on `problem`, at most `max_iter` iterations a
    solve, the compiled functions of `share` where given."""
    check_open_box(problem, "the interior point")
    return Polisher(problem, InteriorPoint(tol, give_up, accept, proximal), max_iter, share)


def check_open_box(problem: ConstrainedProblem, what: str) -> None:
    """Refuse a box of zero width in a free parameter (the log barriers need lower < upper)."""
    flat = np.flatnonzero(~(problem.upper[1:] > problem.lower[1:])) + 1
    if flat.size:
        raise ValueError(f"{what} needs lower < upper in every free parameter; not so at {flat.tolist()}")


def scaled_start(ev: Evaluator, x0, rows):
    """The set-up of a solve in y = x[1:] / width: (y0 moved :data:`BOUND_PUSH` inside the box,
    its bounds lo and hi, the inequality rows `sel`, ``full(y)`` the physical x)."""
    lower, upper = ev.problem.lower, ev.problem.upper
    x0 = np.clip(np.asarray(x0, dtype=float), lower, upper)
    fixed, w = x0[0], ev.width[1:]
    sel = slice(None) if rows is None else np.asarray(rows)
    lo, hi = lower[1:] / w, upper[1:] / w

    def full(y):
        return np.concatenate([[fixed], y * w])

    push = np.minimum(BOUND_PUSH * np.maximum(1.0, np.abs(lo)), BOUND_PUSH * (hi - lo))
    return np.clip(x0[1:] / w, lo + push, hi - push), lo, hi, sel, full


class InteriorPoint:
    """The dense interior point of this module as a :class:`.common.RowsMethod`.  Meant for
    rows-only solves (``cost=False``): a cost is taken into the barrier function, but its
    curvature only as δ·I, and such a solve has no test of optimality (it runs to `max_iter` or
    its give-up schedule).

    Arguments: `tol`, `give_up` ((iteration, violation) pairs: a solve stops at the first
    iteration ≥ k whose largest scaled violation still exceeds v) and `accept` (a rows-only solve
    stops, and succeeds, at its first iterate within it) as :class:`.common.StopRules`';
    `proximal`, δ's floor."""

    def __init__(
        self, tol: float = 1e-9, give_up=(), accept: float | None = None, proximal: float = PROXIMAL
    ):
        self.stops = StopRules(tol, give_up, accept)
        if not proximal >= 0:
            raise ValueError(f"`proximal` must be >= 0, got {proximal}")
        self.proximal = float(proximal)
        self.history: list[float] = []  # the largest scaled violation of each iterate, last solve

    def warm_up(self, ev: Evaluator) -> None:
        """Compile the values, Jacobians and the line search's batched trial values."""
        ev.warm_up(trials=BACKTRACKS - 1)

    def solve_rows(self, ev: Evaluator, x0, max_iter: int, rows) -> dict:
        """The interior point from x0 on the equalities and the inequality rows `rows` (indices;
        None: all)."""
        t0 = time.perf_counter()
        lower, upper = ev.problem.lower, ev.problem.upper
        w = ev.width[1:]
        y, lo, hi, sel, full = scaled_start(ev, x0, rows)

        def values(y):
            f, h, g = ev.values(full(y))
            return f, h, g[sel]

        def jacobians(y):
            gf, jh, jg = ev.jacobians(full(y))
            return gf[1:] * w, jh[:, 1:] * w, jg[sel, 1:] * w

        f, h, g = values(y)
        s = np.maximum(-g, SLACK_FLOOR)
        n, p, m = y.size, h.size, g.size
        lam_h, lam_g = np.zeros(p), np.zeros(m)
        zl, zu, zs = np.ones(n), np.ones(n), np.ones(m)
        mu, prox = MU, self.proximal

        def theta(h, g, s):
            return float(np.abs(h).sum() + np.abs(g + s).sum())

        def barrier(f, y, s):
            return float(f - mu * (np.log(s).sum() + np.log(y - lo).sum() + np.log(hi - y).sum()))

        th0 = theta(h, g, s)
        th_max, th_min = 1e4 * max(1.0, th0), 1e-4 * max(1.0, th0)
        filt: list[tuple[float, float]] = []
        self.history = []
        message, k = "iteration limit", 0
        for k in range(max_iter + 1):
            viol = largest_violation(h, g)[0]
            self.history.append(viol)
            reason = self.stops.reason(k, viol, ev.rows_only())
            if reason is not None:
                message = reason
                break
            if k == max_iter:
                break
            step = direction(y, s, lo, hi, h, g, lam_h, lam_g, zl, zu, zs, mu, prox, jacobians)
            if step is None:  # a singular system: a longer proximal term
                prox = min(max(10.0 * prox, 1e-4), PROX_MAX)
                continue
            dy, ds, dlh, dlg, dzl, dzu, dzs, gf = step
            a_max = min(_to_boundary(y - lo, dy), _to_boundary(hi - y, -dy), _to_boundary(s, ds))
            a_z = min(_to_boundary(zl, dzl), _to_boundary(zu, dzu), _to_boundary(zs, dzs))
            th, ph = theta(h, g, s), barrier(f, y, s)
            dphi = float(
                gf @ dy - mu * np.sum(ds / s) - mu * np.sum(dy / (y - lo)) + mu * np.sum(dy / (hi - y))
            )
            found, f_type = False, False
            alphas = a_max * 0.5 ** np.arange(BACKTRACKS)
            later = None  # the values at every shorter step, from one batched call
            for j, a in enumerate(alphas):
                yt, st = y + a * dy, s + a * ds
                if j == 0:
                    ft, ht, gt = values(yt)
                else:
                    if later is None:
                        later = ev.batch_values(np.stack([full(y + b * dy) for b in alphas[1:]]))
                    ft, ht, gt = later[0][j - 1], later[1][j - 1], later[2][j - 1][sel]
                tht, pht = theta(ht, gt, st), barrier(ft, yt, st)
                blocked = tht > th_max or any(tht >= tj and pht >= pj for tj, pj in filt)
                if not blocked:
                    switching = dphi < 0 and a * (-dphi) ** S_PHI > th**S_THETA
                    if th <= th_min and switching:
                        found = f_type = pht <= ph + ETA_PHI * a * dphi
                    else:
                        found = tht <= (1 - GAMMA_THETA) * th or pht <= ph - GAMMA_PHI * th
                if found:
                    break
            if not found:  # restoration: slacks below −g up to it, the filter cleared
                if prox >= PROX_MAX and np.all(s >= -g):  # it would change nothing: stuck
                    message = f"no acceptable step at iteration {k} (violation {viol:.3g})"
                    break
                s = np.maximum(s, -g)
                zs = np.clip(zs, mu / (KAPPA_SIGMA * s), KAPPA_SIGMA * mu / s)
                prox = min(max(10.0 * prox, 1e-4), PROX_MAX)
                filt = []
                continue
            if not f_type:
                filt.append(((1 - GAMMA_THETA) * th, ph - GAMMA_PHI * th))
            y, s, f, h, g = yt, st, ft, ht, gt
            lam_h, lam_g = lam_h + a * dlh, lam_g + a * dlg
            zl = np.clip(zl + a_z * dzl, mu / (KAPPA_SIGMA * (y - lo)), KAPPA_SIGMA * mu / (y - lo))
            zu = np.clip(zu + a_z * dzu, mu / (KAPPA_SIGMA * (hi - y)), KAPPA_SIGMA * mu / (hi - y))
            zs = np.clip(zs + a_z * dzs, mu / (KAPPA_SIGMA * s), KAPPA_SIGMA * mu / s)
            prox = max(prox / 10.0, self.proximal)
        x = np.clip(full(y), lower, upper)
        return ev.result(x, k, message, t0, self.stops)


def direction(y, s, lo, hi, h, g, lam_h, lam_g, zl, zu, zs, mu, prox, jacobians):
    """The primal-dual Newton step (dy, ds, dλ_h, dλ_g, dz_l, dz_u, dz_s, ∇f) with the
    Hessian δ·I, from the condensed system [K J_hᵀ; J_h 0], K = Σ_y + δI + J_gᵀ Σ_s J_g;
    None where that system is singular."""
    gf, jh, jg = jacobians(y)
    dl, du = y - lo, hi - y
    sig_l, sig_u, sig_s = zl / dl, zu / du, zs / s
    r_y = gf + jh.T @ lam_h + jg.T @ lam_g - mu / dl + mu / du
    r_s = lam_g - mu / s
    r_g = g + s
    n, p = y.size, h.size
    kkt = np.zeros((n + p, n + p))
    kkt[:n, :n] = (jg.T * sig_s) @ jg
    kkt[np.diag_indices(n)] += sig_l + sig_u + prox + 1e-8
    kkt[:n, n:], kkt[n:, :n] = jh.T, jh
    kkt[n:, n:] = -1e-9 * np.eye(p)
    rhs = np.concatenate([-r_y - jg.T @ (sig_s * r_g - r_s), -h])
    try:
        sol = np.linalg.solve(kkt, rhs)
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(sol)):
        return None
    dy, dlh = sol[:n], sol[n:]
    dlg = sig_s * (jg @ dy + r_g) - r_s
    ds = -(r_s + dlg) / sig_s
    dzl = mu / dl - zl - sig_l * dy
    dzu = mu / du - zu + sig_u * dy
    dzs = mu / s - zs - sig_s * ds
    return dy, ds, dlh, dlg, dzl, dzu, dzs, gf


def _to_boundary(v, dv) -> float:
    """The largest α ≤ 1 with v + α·dv ≥ (1 − τ)·v (v > 0): the fraction-to-the-boundary rule."""
    neg = dv < 0
    return float(min(1.0, np.min(-TAU * v[neg] / dv[neg], initial=np.inf)))
