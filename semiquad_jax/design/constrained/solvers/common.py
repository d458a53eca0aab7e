"""What every solver of one start's rows shares, by composition: the interface a solver
implements (:class:`RowsMethod`), the helper each one is handed (:class:`Evaluator`: the rows'
values and Jacobians of a :class:`~...problem.constraints.ConstrainedProblem`, cached, and the
record of a solve), the stop rules of the iterative ones (:class:`StopRules`) and the front every
caller uses (:class:`Polisher`: a solve with or without the cost, a projection, a working set,
the two-phase :meth:`Polisher.run`).

A solver (SLSQP, IPOPT, the interior point, the elastic method: the modules beside this one) is a
:class:`RowsMethod`: it solves the equalities and some inequality rows from a start, through the
:class:`Evaluator` it is given, and returns the record :meth:`Evaluator.result` builds.  The
:class:`Polisher` holds one evaluator and one solver; which cost the evaluator presents (the
design cost, none, a projection's distance) is set by :meth:`Polisher.solve`, so a solver sees
one smooth problem either way.
"""

from __future__ import annotations

import time
from typing import Protocol

import jax
import jax.numpy as jnp
import numpy as np

from ...problem.constraints import ConstrainedProblem

__all__ = ["Evaluator", "Polisher", "RowsMethod", "StopRules", "largest_violation", "stacked"]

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


def largest_violation(h, g) -> tuple[float, str, int]:
    """max(‖h‖∞, max g₊) of scaled rows and where it is: ("h" or "g", the row's index)."""
    vh, vg = np.abs(h), np.maximum(g, 0.0)
    top_h, top_g = float(vh.max(initial=0.0)), float(vg.max(initial=0.0))
    if vh.size and top_h >= top_g:
        return top_h, "h", int(np.argmax(vh))
    return top_g, "g", int(np.argmax(vg)) if vg.size else -1


class _Compiled:
    """The jitted rows of one problem: values, forward-mode Jacobian (x has at most ~80 entries)
    and values batched over trial points (compiled on first use).  One per problem, shared by
    every evaluator of it."""

    def __init__(self, problem: ConstrainedProblem):
        self.problem = problem
        self.rows = jax.jit(stacked(problem.rows))
        self.jac = jax.jit(jax.jacfwd(stacked(problem.rows)))
        self.trials = jax.jit(jax.vmap(stacked(problem.rows), in_axes=(0, None)))


class Evaluator:
    """The rows of a problem as a solver sees them: (w·f, h, g) and their Jacobians at a point,
    non-finite entries replaced (values by large ones, derivatives by 0), each cached for the
    last point; the cost is the design cost times `cost_weight`, or with `anchor` set the
    projection's ½‖(x − anchor)/width‖².

    Arguments:
        problem: the :class:`ConstrainedProblem`.
        share: another evaluator of the same problem, whose compiled functions this one uses.
    """

    def __init__(self, problem: ConstrainedProblem, share: Evaluator | None = None):
        if share is not None and share.problem is not problem:
            raise ValueError("`share` must be a polisher of the same problem")
        self.problem = problem
        self.compiled = _Compiled(problem) if share is None else share.compiled
        self.cost_weight = 1.0
        self.anchor = None  # with a point here, the cost is ½‖(x − anchor)/width‖² (`nearest`)
        self.width = np.maximum(problem.upper - problem.lower, 1e-12)
        self._vx = self._jx = None
        self.set_margins(problem.margins)

    def set_margins(self, margins) -> None:
        """Evaluate with these margins from now on (a :class:`Margins`; no recompile)."""
        from ...problem.constraints import margin_vector

        self.mv = None if margins is None else margin_vector(margins)
        self.reset()

    def reset(self) -> None:
        """Forget the cached values and Jacobians."""
        self._vx = self._jx = None

    def values(self, x):
        """(w·f, h, g) at x; cached for the last x."""
        if self._vx is None or not np.array_equal(self._vx, x):
            out = self.compiled.rows(np.asarray(x, dtype=float), self.mv)
            f, h, g = self.finish_values(x, *self._split(out))
            self._vcache = (float(f), h, g)
            self._vx = np.array(x)
        return self._vcache

    def batch_values(self, xs):
        """(w·f, h, g) at each row of `xs` as :meth:`values` gives them at one x, from one batched
        call: a line search's shorter steps together (a single call is nearly all dispatch)."""
        return self.finish_values(
            xs, *self._split(self.compiled.trials(np.asarray(xs, dtype=float), self.mv))
        )

    def _split(self, out, axis: int = -1):
        """(f, h, g) of an output of the stacked rows (:func:`stacked`), on the host, split along
        `axis`: the last for values (one x, or a batch), 0 for a Jacobian."""
        out = np.asarray(out)
        p, lead = 1 + len(self.problem.h_names), (slice(None),) * (axis % out.ndim)
        return out[(*lead, 0)], out[(*lead, slice(1, p))], out[(*lead, slice(p, None))]

    def finish_values(self, x, f, h, g):
        """(w·f, h, g) from the rows' values at x (one point, or one a row of a 2-D x): non-finite
        entries replaced by large values, and in a projection (`anchor`) the cost ½‖(x −
        anchor)/width‖² in place of the design cost."""
        if self.anchor is not None:
            f = 0.5 * np.sum(((x - self.anchor) / self.width) ** 2, axis=-1)
        else:
            f = self.cost_weight * _clean(np.asarray(f), 1e6)
        return f, _clean(np.asarray(h), 1e3), _clean(np.asarray(g), 1e3)

    def jacobians(self, x):
        """(w·∇f, ∂h/∂x, ∂g/∂x) at x (non-finite entries 0); cached for the last x.  Kept apart
        from :meth:`values`: a line search asks for values at trial points it rejects."""
        if self._jx is None or not np.array_equal(self._jx, x):
            jacs = self._split(self.compiled.jac(np.asarray(x, dtype=float), self.mv), axis=0)
            grad = self.cost_weight * _clean(jacs[0], 0.0)
            if self.anchor is not None:
                grad = (x - self.anchor) / self.width**2
            self._jcache = (grad, _clean(jacs[1], 0.0), _clean(jacs[2], 0.0))
            self._jx = np.array(x)
        return self._jcache

    def warm_up(self, trials: int = 0) -> None:
        """Compile the values and Jacobians (and, with `trials`, the values batched over that many
        points) at the middle of the box, and forget them."""
        mid = 0.5 * (self.problem.lower + self.problem.upper)
        self.values(mid)
        self.jacobians(mid)
        self.reset()
        if trials:
            self.batch_values(np.stack([mid] * trials))

    def rows_only(self) -> bool:
        """Whether the solve under way is on the rows alone (no cost, no anchor): the one kind
        that a solver's `accept` applies to."""
        return self.cost_weight == 0.0 and self.anchor is None

    def violation(self, x) -> tuple[float, str]:
        """Largest scaled violation max(‖h‖∞, max g₊) at x and the name of its row."""
        _, h, g = self.values(np.asarray(x, dtype=float))
        value, kind, i = largest_violation(h, g)
        return value, (self.problem.h_names if kind == "h" else self.problem.g_names)[i]

    def result(self, x, iterations: int, message: str, t0: float, stops: StopRules) -> dict:
        """The record of a solver's end point `x`: x, f, violation, binding (the row with the
        largest violation, or the most nearly active inequality when feasible), success (the
        violation within `stops.accept` on a rows-only solve, `stops.tol` otherwise, and a finite
        cost), iterations, message, wall_s (since `t0`)."""
        viol, name = self.violation(x)
        f, _, g = self.values(x)
        accept = stops.accept if self.rows_only() else stops.tol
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


class RowsMethod(Protocol):
    """A solver of a problem's rows, as a :class:`Polisher` holds it.

    Attributes:
        stops: its tolerance, its `accept` and give-up schedule (:class:`StopRules`).
        history: the largest scaled violation of each iterate of its last solve.
    """

    stops: StopRules
    history: list

    def solve_rows(self, ev: Evaluator, x0, max_iter: int, rows) -> dict:
        """From x0 on the equalities and the inequality rows `rows` (indices; None: all), at most
        `max_iter` iterations; the record of :meth:`Evaluator.result`."""
        ...

    def warm_up(self, ev: Evaluator) -> None:
        """Compile what :meth:`solve_rows` calls."""
        ...


class StopRules:
    """When a rows solver's solve succeeds and when it stops: a success within `tol`, within
    `accept` on a rows-only solve; for the iterative solvers (IPOPT's callback, the interior
    point's and the elastic method's loops) also: a rows-only solve is done, and succeeds, at its first iterate
    within `accept` (default `tol`); a solve is given up at the first iteration ≥ k whose largest
    scaled violation still exceeds v, for each (k, v) of `give_up` (starts that lead nowhere,
    cut early instead of at the iteration limit)."""

    def __init__(self, tol: float, give_up=(), accept: float | None = None):
        if tol <= 0:
            raise ValueError(f"`tol` must be > 0, got {tol}")
        if accept is not None and not accept >= tol:
            raise ValueError(f"`accept` must be None or >= `tol` ({tol}), got {accept}")
        self.tol = float(tol)
        self.accept = self.tol if accept is None else float(accept)
        self.give_up = tuple(sorted((int(k), float(v)) for k, v in give_up))

    def reason(self, k: int, viol: float, rows_only: bool) -> str | None:
        """Why a solve stops at iterate k of largest scaled violation `viol`, or None."""
        if rows_only and viol <= self.accept:
            if viol <= self.tol:
                return f"feasible at iteration {k}"
            return f"handed on at iteration {k} (violation {viol:.3g} <= {self.accept:g})"
        if any(k >= it and viol > v for it, v in self.give_up):
            return f"given up at iteration {k} (violation {viol:.3g})"
        return None


class Polisher:
    """One solver (a :class:`RowsMethod`) on one problem, through its own :class:`Evaluator`:
    :meth:`solve` (rows and cost, the rows alone, or the nearest feasible point), on every row or
    on a working set, and :meth:`run` (the rows, then the cost from there).

    Arguments:
        problem: the :class:`ConstrainedProblem`.
        method: the solver.
        max_iter: its iterations per solve.
        share: another polisher of the same problem, whose compiled functions this one uses.
        working_set: None (every row in every solve), or δ > 0: a solve sees the equalities and
            only the inequality rows within δ of active (g > −δ) at its start; where its end
            point violates a row left out, that row and those within δ there are added and the
            solve goes on from there, at most :data:`WORKING_SET_ROUNDS` times (the success test
            is on every row either way).  Most rows are far from active at the screened starts,
            and the solvers' own work grows with the rows.
    """

    def __init__(
        self,
        problem: ConstrainedProblem,
        method: RowsMethod,
        max_iter: int,
        share: Polisher | None = None,
        working_set: float | None = None,
    ):
        if max_iter < 1:
            raise ValueError(f"`max_iter` must be >= 1, got {max_iter}")
        if working_set is not None and not working_set > 0:
            raise ValueError(f"`working_set` must be None or > 0, got {working_set}")
        self.method, self.max_iter = method, int(max_iter)
        self.working_set = None if working_set is None else float(working_set)
        self.evaluator = Evaluator(problem, None if share is None else share.evaluator)

    @property
    def problem(self) -> ConstrainedProblem:
        return self.evaluator.problem

    @property
    def tol(self) -> float:
        return self.method.stops.tol

    @property
    def history(self) -> list:
        """The largest scaled violation of each iterate of the last solve (iterative solvers)."""
        return self.method.history

    def set_margins(self, margins) -> None:
        """Solve with these margins from now on (a :class:`Margins`; no recompile)."""
        self.evaluator.set_margins(margins)

    def violation(self, x) -> tuple[float, str]:
        """Largest scaled violation max(‖h‖∞, max g₊) at x and the name of its row."""
        return self.evaluator.violation(x)

    def warm_up(self) -> None:
        """Compile what a solve calls, and forget the values."""
        self.method.warm_up(self.evaluator)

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
        ev = self.evaluator
        ev.cost_weight = 1.0 if cost else 0.0
        ev.anchor = (
            np.clip(np.asarray(x0, dtype=float), self.problem.lower, self.problem.upper) if nearest else None
        )
        ev.reset()
        try:
            rec = self._solve(x0, self.max_iter if max_iter is None else int(max_iter))
        finally:
            ev.cost_weight, ev.anchor = 1.0, None
            ev.reset()
        rec["f"] = float(ev.values(rec["x"])[0])
        rec["phase"] = "nearest feasible point" if nearest else ("optimality" if cost else "feasibility")
        return rec

    def _solve(self, x0, max_iter: int) -> dict:
        """The solver from x0 (physical), at most `max_iter` iterations, on every row or on a
        working set (`working_set`)."""
        ev, method = self.evaluator, self.method
        if self.working_set is None:
            return method.solve_rows(ev, x0, max_iter, None)
        t0 = time.perf_counter()
        x = np.clip(np.asarray(x0, dtype=float), self.problem.lower, self.problem.upper)
        chosen = np.zeros(len(self.problem.g_names), dtype=bool)
        iterations = 0
        for _ in range(WORKING_SET_ROUNDS):
            chosen |= ev.values(x)[2] > -self.working_set
            rec = method.solve_rows(ev, x, max(1, max_iter - iterations), np.flatnonzero(chosen))
            iterations += rec["iterations"]
            x = rec["x"]
            _, h, g = ev.values(x)
            inside = largest_violation(h, g[chosen])[0] <= self.tol
            left_out = np.max(g[~chosen], initial=-np.inf) > self.tol
            if not (inside and left_out) or iterations >= max_iter:
                break
        return ev.result(x, iterations, rec["message"], t0, method.stops)
