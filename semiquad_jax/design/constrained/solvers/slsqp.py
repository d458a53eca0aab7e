"""Exact-constraint polish: scipy's SLSQP on a :class:`~...problem.constraints.ConstrainedProblem`.

The cost, equality and inequality rows and their exact Jacobians (forward mode: x has at most
~80 entries) are jitted once per problem and cached; SLSQP runs one candidate at a time in the
physical parameters x with the space's box as bounds (x[0] = θ̇0 is fixed: the fast path derives
it).  A candidate is accepted when ‖h‖∞ ≤ `tol` and max g ≤ `tol`.

:class:`SlsqpPolisher` also holds what every rows solver shares (the compiled rows and Jacobians,
the scaling, the working set, the record of a solve): the IPOPT, interior-point and elastic
solvers are its subclasses and override :meth:`SlsqpPolisher._solve_rows`.
"""

from __future__ import annotations

import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import minimize

from ...problem.constraints import ConstrainedProblem

__all__ = ["SlsqpPolisher", "stacked"]

# A working-set solve (`working_set`) adds the rows it violated and goes on at most this often.
WORKING_SET_ROUNDS = 4


def _clean(a, fill):
    """`a` with its non-finite entries replaced by `fill` (`a` itself where it has none)."""
    a = np.asarray(a)
    bad = ~np.isfinite(a)
    if bad.any():
        a = np.where(bad, fill, a)
    return a


def stacked(rows):
    """`rows` (x, mv) → (f, h, g) as one flat array [f, h…, g…]: one output of a jitted call to
    copy to the host instead of three (the split is done in numpy)."""

    def flat(x, mv=None):
        f, h, g = rows(x, mv)
        return jnp.concatenate([jnp.reshape(f, (1,)), h, g])

    return flat


def _largest_violation(h, g) -> tuple[float, str, int]:
    """max(‖h‖∞, max g₊) of scaled rows and where it is: ("h" or "g", the row's index)."""
    vh, vg = np.abs(h), np.maximum(g, 0.0)
    top_h, top_g = float(vh.max(initial=0.0)), float(vg.max(initial=0.0))
    if vh.size and top_h >= top_g:
        return top_h, "h", int(np.argmax(vh))
    return top_g, "g", int(np.argmax(vg)) if vg.size else -1


class SlsqpPolisher:
    """Jitted value/Jacobian functions of a problem, and :meth:`run` on one start.

    Arguments:
        problem: the :class:`ConstrainedProblem`.
        tol: feasibility tolerance on the scaled rows.
        max_iter: SLSQP iterations.
        share: another polisher of the same problem, whose compiled functions this one uses.
        working_set: None (every row in every solve), or δ > 0: a solve sees the equalities and
            only the inequality rows within δ of active (g > −δ) at its start; where its end
            point violates a row left out, that row and those within δ there are added and the
            solve goes on from there, at most :data:`WORKING_SET_ROUNDS` times (the success test
            is on every row either way).  Most rows are far from active at the screened starts,
            and the solvers' own work grows with the rows.
        diverged: None, or (n, v): a solve stops where each of its last n iterates violates a row
            by more than v (scaled), the message "diverged at iteration k (violation …)".  A
            projection that fails does so at once, its violation far above the rows from its
            first iterate on; one that succeeds may jump above them for an iterate or two.
    """

    def __init__(
        self,
        problem: ConstrainedProblem,
        tol: float = 1e-9,
        max_iter: int = 200,
        share=None,
        working_set: float | None = None,
        diverged: tuple | None = None,
    ):
        if tol <= 0:
            raise ValueError(f"`tol` must be > 0, got {tol}")
        if max_iter < 1:
            raise ValueError(f"`max_iter` must be >= 1, got {max_iter}")
        if working_set is not None and not working_set > 0:
            raise ValueError(f"`working_set` must be None or > 0, got {working_set}")
        if diverged is not None and not (len(diverged) == 2 and int(diverged[0]) >= 1 and diverged[1] > 0):
            raise ValueError(f"`diverged` must be None or (n >= 1, violation > 0), got {diverged}")
        self.diverged = None if diverged is None else (int(diverged[0]), float(diverged[1]))
        self.problem, self.tol, self.max_iter = problem, float(tol), int(max_iter)
        self.accept = self.tol  # the violation at which a solve counts as a success
        self.working_set = None if working_set is None else float(working_set)

        if share is not None:  # another polisher of the same problem: its compiled functions
            if share.problem is not problem:
                raise ValueError("`share` must be a polisher of the same problem")
            self._rows, self._jac = share._rows, share._jac
        else:
            self._rows = jax.jit(stacked(problem.rows))
            self._jac = jax.jit(jax.jacfwd(stacked(problem.rows)))
        self._cache_x = self._vx = None
        self.cost_weight = 1.0
        self._anchor = None  # with a point here, the cost is ½‖(x − anchor)/width‖² (`nearest`)
        self._width = np.maximum(problem.upper - problem.lower, 1e-12)
        self.set_margins(problem.margins)

    def set_margins(self, margins) -> None:
        """Solve with these margins from now on (a :class:`Margins`; no recompile)."""
        from ...problem.constraints import margin_vector

        self._mv = None if margins is None else margin_vector(margins)
        self._reset()

    def _values(self, x):
        """(w·f, h, g) at x: non-finite entries replaced by large values; cached for the last x."""
        if self._vx is None or not np.array_equal(self._vx, x):
            f, h, g = self._finish_values(x, *self._split(self._rows(np.asarray(x, dtype=float), self._mv)))
            self._vcache = (float(f), h, g)
            self._vx = np.array(x)
        return self._vcache

    def _split(self, out, axis: int = -1):
        """(f, h, g) of an output of the stacked rows (:func:`stacked`), on the host, split along
        `axis`: the last for values (one x, or a batch), 0 for a Jacobian."""
        out = np.asarray(out)
        p, lead = 1 + len(self.problem.h_names), (slice(None),) * (axis % out.ndim)
        return out[(*lead, 0)], out[(*lead, slice(1, p))], out[(*lead, slice(p, None))]

    def _finish_values(self, x, f, h, g):
        """(w·f, h, g) from the rows' values at x (one point, or one a row of a 2-D x): non-finite
        entries replaced by large values, and in a projection (`nearest`) the cost ½‖(x −
        anchor)/width‖² in place of the design cost."""
        if self._anchor is not None:
            f = 0.5 * np.sum(((x - self._anchor) / self._width) ** 2, axis=-1)
        else:
            f = self.cost_weight * _clean(np.asarray(f), 1e6)
        return f, _clean(np.asarray(h), 1e3), _clean(np.asarray(g), 1e3)

    def _jacobians(self, x):
        """(w·∇f, ∂h/∂x, ∂g/∂x) at x (non-finite entries 0); cached for the last x.  Kept apart
        from :meth:`_values`: a line search asks for values at trial points it rejects."""
        if self._cache_x is None or not np.array_equal(self._cache_x, x):
            jacs = self._split(self._jac(np.asarray(x, dtype=float), self._mv), axis=0)
            w = self.cost_weight
            grad = w * _clean(jacs[0], 0.0)
            if self._anchor is not None:
                grad = (x - self._anchor) / self._width**2
            self._jcache = (grad, _clean(jacs[1], 0.0), _clean(jacs[2], 0.0))
            self._cache_x = np.array(x)
        return self._jcache

    def _reset(self) -> None:
        self._cache_x = self._vx = None

    def warm_up(self) -> None:
        """Compile the values and Jacobians (at the middle of the box), and forget them."""
        mid = 0.5 * (self.problem.lower + self.problem.upper)
        self._values(mid)
        self._jacobians(mid)
        self._reset()

    def _rows_only(self) -> bool:
        """Whether the solve under way is on the rows alone (no cost, no anchor): the one kind
        that `accept` applies to."""
        return self.cost_weight == 0.0 and self._anchor is None

    def violation(self, x) -> tuple[float, str]:
        """Largest scaled violation max(‖h‖∞, max g₊) at x and the name of its row."""
        _, h, g = self._values(np.asarray(x, dtype=float))
        value, kind, i = _largest_violation(h, g)
        return value, (self.problem.h_names if kind == "h" else self.problem.g_names)[i]

    def run(self, x0, optimise: bool = True) -> dict:
        """Two phases from x0: the rows alone (cost weight 0: a feasibility problem, which the
        solver settles far more reliably), then, if that succeeded and `optimise`, the cost too
        from there; the second result is kept where it is feasible, else the first."""
        first = self.solve(x0, cost=False)
        if not first["success"] or not optimise:
            return first
        second = self.solve(first["x"], cost=True)
        if second["success"]:
            second["iterations"] += first["iterations"]
            return second
        first["phase"] = "feasibility (the cost phase lost feasibility)"
        return first

    def solve(self, x0, cost: bool = True, nearest: bool = False, max_iter: int | None = None) -> dict:
        """One solve from x0: rows and cost (`cost`), the rows alone, or (`nearest`) the
        feasible point nearest to x0 (cost ½‖(x − x0)/width‖², width the box: a projection that
        keeps what an optimality phase gained, where the rows alone would drift to the middle
        of the feasible set); at most `max_iter` iterations (default: the polisher's).  The
        record's ``f`` is the design cost either way."""
        self.cost_weight = 1.0 if cost else 0.0
        self._anchor = (
            np.clip(np.asarray(x0, dtype=float), self.problem.lower, self.problem.upper) if nearest else None
        )
        self._reset()
        try:
            rec = self._solve(x0, self.max_iter if max_iter is None else int(max_iter))
        finally:
            self.cost_weight, self._anchor = 1.0, None
            self._reset()
        rec["f"] = float(self._values(rec["x"])[0])
        rec["phase"] = "nearest feasible point" if nearest else ("optimality" if cost else "feasibility")
        return rec

    def _solve(self, x0, max_iter: int) -> dict:
        """The solver from x0 (physical), at most `max_iter` iterations, on every row or on a
        working set (`working_set`). Returns x, f, violation, binding (the row with the largest
        violation, or the most nearly active inequality when feasible), success, iterations,
        message."""
        if self.working_set is None:
            return self._solve_rows(x0, max_iter, None)
        t0 = time.perf_counter()
        x = np.clip(np.asarray(x0, dtype=float), self.problem.lower, self.problem.upper)
        chosen = np.zeros(len(self.problem.g_names), dtype=bool)
        iterations = 0
        for _ in range(WORKING_SET_ROUNDS):
            chosen |= self._values(x)[2] > -self.working_set
            rec = self._solve_rows(x, max(1, max_iter - iterations), np.flatnonzero(chosen))
            iterations += rec["iterations"]
            x = rec["x"]
            _, h, g = self._values(x)
            inside = _largest_violation(h, g[chosen])[0] <= self.tol
            left_out = np.max(g[~chosen], initial=-np.inf) > self.tol
            if not (inside and left_out) or iterations >= max_iter:
                break
        return self._result(x, iterations, rec["message"], t0)

    def _solve_rows(self, x0, max_iter: int, rows) -> dict:
        """SLSQP from x0 on the equalities and the inequality rows `rows` (indices; None: all),
        in the variables scaled by the box (y = x / width)."""
        x0 = np.clip(np.asarray(x0, dtype=float), self.problem.lower, self.problem.upper)
        fixed = x0[0]
        sel = slice(None) if rows is None else np.asarray(rows)
        w = self._width[1:]

        def full(y):
            return np.concatenate([[fixed], y * w])

        # The cost's value and gradient apart: SLSQP's line search asks for values only, and
        # each gradient here is the whole Jacobian of the rows.
        def fun(y):
            return self._values(full(y))[0]

        def grad(y):
            return self._jacobians(full(y))[0][1:] * w

        cons = [
            dict(
                type="eq",
                fun=lambda y: self._values(full(y))[1],
                jac=lambda y: self._jacobians(full(y))[1][:, 1:] * w,
            ),
            dict(
                type="ineq",
                fun=lambda y: -self._values(full(y))[2][sel],
                jac=lambda y: -self._jacobians(full(y))[2][sel, 1:] * w,
            ),
        ]
        bounds = list(zip(self.problem.lower[1:] / w, self.problem.upper[1:] / w, strict=True))
        t0 = time.perf_counter()
        recent: list[float] = []  # the largest violation of each iterate (`diverged`)

        def watch(y):
            _, h, g = self._values(full(y))
            recent.append(_largest_violation(h, g[sel])[0])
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
        x = np.clip(full(res.x), self.problem.lower, self.problem.upper)
        message = str(res.message)
        if res.status == 99 and recent:  # stopped by `watch`
            message = f"diverged at iteration {len(recent)} (violation {recent[-1]:.3g})"
        return self._result(x, int(res.nit), message, t0)

    def _result(self, x, iterations: int, message: str, t0: float) -> dict:
        """The polish record of a solver's end point `x` (shared by every polisher)."""
        viol, name = self.violation(x)
        f, _, g = self._values(x)
        accept = self.accept if self._rows_only() else self.tol
        if viol <= accept:
            name = self.problem.g_names[int(np.argmax(g))] if g.size else ""
        return dict(
            x=x,
            f=float(f),
            violation=viol,
            binding=name,
            success=bool(viol <= accept and np.isfinite(f)),
            iterations=iterations,
            message=message,
            wall_s=time.perf_counter() - t0,
        )


class _StopRules:
    """The stop rules of an iterative rows solver (IPOPT's callback, interior.py's loop): a
    rows-only solve is done, and succeeds, at its first iterate within `accept`; a solve is given
    up at the first iteration ≥ k whose largest scaled violation still exceeds v, for each
    (k, v) of `give_up` (starts that lead nowhere, cut early instead of at max_iter)."""

    def _set_stop_rules(self, give_up, accept) -> None:
        if accept is not None and not accept >= self.tol:
            raise ValueError(f"`accept` must be None or >= `tol` ({self.tol}), got {accept}")
        self.accept = self.tol if accept is None else float(accept)
        self.give_up = tuple(sorted((int(k), float(v)) for k, v in give_up))
        self.history: list[float] = []  # the largest scaled violation of each iterate, last solve

    def _stop_reason(self, k: int, viol: float) -> str | None:
        """Why a solve stops at iterate k of largest scaled violation `viol`, or None."""
        if self._rows_only() and viol <= self.accept:
            if viol <= self.tol:
                return f"feasible at iteration {k}"
            return f"handed on at iteration {k} (violation {viol:.3g} <= {self.accept:g})"
        if any(k >= it and viol > v for it, v in self.give_up):
            return f"given up at iteration {k} (violation {viol:.3g})"
        return None
