"""Exact-constraint polish: scipy's SLSQP on a :class:`~.constraints.ConstrainedProblem`.

The cost, equality and inequality rows and their exact Jacobians (forward mode: x has at most
~80 entries) are jitted once per problem and cached; SLSQP runs one candidate at a time in the
physical parameters x with the space's box as bounds (x[0] = θ̇0 is fixed: the fast path derives
it).  A candidate is accepted when ‖h‖∞ ≤ `tol` and max g ≤ `tol`.
"""

from __future__ import annotations

import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import minimize

from .constraints import ConstrainedProblem

__all__ = ["SlsqpPolisher", "polish_slsqp"]


class SlsqpPolisher:
    """Jitted value/Jacobian functions of a problem, and :meth:`run` on one start.

    Arguments:
        problem: the :class:`ConstrainedProblem`.
        tol: feasibility tolerance on the scaled rows.
        max_iter: SLSQP iterations.
    """

    def __init__(self, problem: ConstrainedProblem, tol: float = 1e-9, max_iter: int = 200):
        if tol <= 0:
            raise ValueError(f"`tol` must be > 0, got {tol}")
        if max_iter < 1:
            raise ValueError(f"`max_iter` must be >= 1, got {max_iter}")
        self.problem, self.tol, self.max_iter = problem, float(tol), int(max_iter)

        def rows(x):
            d = problem.evaluate(x)
            flat = lambda v: jnp.concatenate([jnp.ravel(a) for a in v.values()])  # noqa: E731
            return d["f"], flat(d["h"]), flat(d["g"])

        self._rows = jax.jit(rows)
        self._jac = jax.jit(jax.jacfwd(rows))
        self._cache_x = None

    def _eval(self, x):
        if self._cache_x is None or not np.array_equal(self._cache_x, x):
            xj = jnp.asarray(x)
            vals = jax.device_get(self._rows(xj))
            jacs = jax.device_get(self._jac(xj))
            clean = lambda a, fill: np.where(np.isfinite(a), a, fill)  # noqa: E731
            self._cache = (
                float(clean(vals[0], 1e6)),
                clean(vals[1], 1e3),
                clean(vals[2], 1e3),
                clean(jacs[0], 0.0),
                clean(jacs[1], 0.0),
                clean(jacs[2], 0.0),
            )
            self._cache_x = np.array(x)
        return self._cache

    def violation(self, x) -> tuple[float, str]:
        """Largest scaled violation max(‖h‖∞, max g₊) at x and the name of its row."""
        _, h, g, *_ = self._eval(np.asarray(x, dtype=float))
        vh = np.abs(h)
        vg = np.maximum(g, 0.0)
        if vh.size and vh.max() >= (vg.max() if vg.size else 0.0):
            return float(vh.max()), self.problem.h_names[int(np.argmax(vh))]
        return float(vg.max()), self.problem.g_names[int(np.argmax(vg))]

    def run(self, x0) -> dict:
        """SLSQP from x0 (physical). Returns x, f, violation, binding (the row with the largest
        violation, or the most nearly active inequality when feasible), success, iterations, message."""
        x0 = np.clip(np.asarray(x0, dtype=float), self.problem.lower, self.problem.upper)
        fixed = x0[0]

        def full(y):
            return np.concatenate([[fixed], y])

        def fun(y):
            c = self._eval(full(y))
            return c[0], c[3][1:]

        cons = [
            dict(
                type="eq", fun=lambda y: self._eval(full(y))[1], jac=lambda y: self._eval(full(y))[4][:, 1:]
            ),
            dict(
                type="ineq",
                fun=lambda y: -self._eval(full(y))[2],
                jac=lambda y: -self._eval(full(y))[5][:, 1:],
            ),
        ]
        bounds = list(zip(self.problem.lower[1:], self.problem.upper[1:], strict=True))
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = minimize(
                fun,
                x0[1:],
                jac=True,
                method="SLSQP",
                bounds=bounds,
                constraints=cons,
                options=dict(maxiter=self.max_iter, ftol=1e-10),
            )
        x = full(np.clip(res.x, self.problem.lower[1:], self.problem.upper[1:]))
        viol, name = self.violation(x)
        f, _, g, *_ = self._eval(x)
        if viol <= self.tol:
            name = self.problem.g_names[int(np.argmax(g))] if g.size else ""
        return dict(
            x=x,
            f=float(f),
            violation=viol,
            binding=name,
            success=bool(viol <= self.tol and np.isfinite(f)),
            iterations=int(res.nit),
            message=str(res.message),
            wall_s=time.perf_counter() - t0,
        )


def polish_slsqp(problem: ConstrainedProblem, xs, tol: float = 1e-9, max_iter: int = 200) -> list[dict]:
    """:meth:`SlsqpPolisher.run` on every row of `xs` (physical parameters)."""
    polisher = SlsqpPolisher(problem, tol, max_iter)
    return [polisher.run(x) for x in np.atleast_2d(np.asarray(xs, dtype=float))]
