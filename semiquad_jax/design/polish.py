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

__all__ = ["SlsqpPolisher", "IpoptPolisher", "polish_slsqp"]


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

        def rows(x, mv):
            d = problem.evaluate(x, mv)
            flat = lambda v: jnp.concatenate([jnp.ravel(a) for a in v.values()])  # noqa: E731
            return d["f"], flat(d["h"]), flat(d["g"])

        self._rows = jax.jit(rows)
        self._jac = jax.jit(jax.jacfwd(rows))
        self._cache_x = None
        self.cost_weight = 1.0
        self.set_margins(problem.margins)

    def set_margins(self, margins) -> None:
        """Solve with these margins from now on (a :class:`Margins`; no recompile)."""
        from .constraints import margin_vector

        self._mv = None if margins is None else margin_vector(margins)
        self._cache_x = None

    def _eval(self, x):
        if self._cache_x is None or not np.array_equal(self._cache_x, x):
            xj = jnp.asarray(x)
            vals = jax.device_get(self._rows(xj, self._mv))
            jacs = jax.device_get(self._jac(xj, self._mv))
            clean = lambda a, fill: np.where(np.isfinite(a), a, fill)  # noqa: E731
            w = self.cost_weight
            self._cache = (
                w * float(clean(vals[0], 1e6)),
                clean(vals[1], 1e3),
                clean(vals[2], 1e3),
                w * clean(jacs[0], 0.0),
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

    def solve(self, x0, cost: bool = True) -> dict:
        """One solve from x0: rows and cost (`cost`), or the rows alone; the record's ``f`` is
        the cost either way."""
        self.cost_weight, self._cache_x = (1.0 if cost else 0.0), None
        rec = self._solve(x0)
        self.cost_weight, self._cache_x = 1.0, None
        rec["f"] = float(self._eval(rec["x"])[0])
        rec["phase"] = "optimality" if cost else "feasibility"
        return rec

    def _solve(self, x0) -> dict:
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
        return self._result(x, int(res.nit), str(res.message), t0)

    def _result(self, x, iterations: int, message: str, t0: float) -> dict:
        """The polish record of a solver's end point `x` (shared by every polisher)."""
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
            iterations=iterations,
            message=message,
            wall_s=time.perf_counter() - t0,
        )


def polish_slsqp(problem: ConstrainedProblem, xs, tol: float = 1e-9, max_iter: int = 200) -> list[dict]:
    """:meth:`SlsqpPolisher.run` on every row of `xs` (physical parameters)."""
    polisher = SlsqpPolisher(problem, tol, max_iter)
    return [polisher.run(x) for x in np.atleast_2d(np.asarray(xs, dtype=float))]


class IpoptPolisher(SlsqpPolisher):
    """The same rows solved by IPOPT (casadi's wheel, MUMPS; limited-memory Hessian) with the
    exact JAX Jacobians through casadi callbacks: a filter line search that, unlike SLSQP's merit
    function, copes with starts whose rows are far from satisfied."""

    def __init__(self, problem: ConstrainedProblem, tol: float = 1e-9, max_iter: int = 300):
        super().__init__(problem, tol, max_iter)
        import casadi as ca

        self._ca = ca
        n = len(problem.lower)
        nh, ng = len(problem.h_names), len(problem.g_names)
        owner = self

        class _Fn(ca.Callback):
            def __init__(self, name, which, rows, jac=None):
                ca.Callback.__init__(self)
                self.which, self.rows, self.jac_fn = which, rows, jac
                self.construct(name, {"enable_fd": False})

            def get_n_in(self):
                return 1 if self.which != "jac" else 2

            def get_n_out(self):
                return 1

            def get_sparsity_in(self, i):
                return ca.Sparsity.dense(n, 1) if i == 0 else ca.Sparsity.dense(self.rows, 1)

            def get_sparsity_out(self, i):
                return (
                    ca.Sparsity.dense(self.rows, n)
                    if self.which == "jac"
                    else ca.Sparsity.dense(self.rows, 1)
                )

            def eval(self, arg):
                c = owner._eval(np.asarray(arg[0], dtype=float).ravel())
                if self.which == "f":
                    return [c[0]]
                if self.which == "g":
                    return [np.concatenate([c[1], c[2]])]
                return [np.vstack([c[4], c[5]]) if self.rows > 1 else np.atleast_2d(c[3])]

            def has_jacobian(self):
                return self.jac_fn is not None

            def get_jacobian(self, name, inames, onames, opts):
                return self.jac_fn

        self._jf = _Fn("jf", "jac", 1)
        self._jg = _Fn("jg", "jac", nh + ng)
        self._f = _Fn("f", "f", 1, self._jf)
        self._g = _Fn("g", "g", nh + ng, self._jg)
        x = ca.MX.sym("x", n)
        self._nlp = {"x": x, "f": self._f(x), "g": self._g(x)}
        self._lbg = np.concatenate([np.zeros(nh), np.full(ng, -np.inf)])
        self._ubg = np.zeros(nh + ng)
        self._solver = ca.nlpsol(
            "polish",
            "ipopt",
            self._nlp,
            {
                "ipopt.hessian_approximation": "limited-memory",
                # Feasibility to `tol`; optimality only loosely (the rows decide realisability,
                # the cost ranks): stop at an acceptable point after 3 such iterations.
                "ipopt.tol": 1e-6,
                "ipopt.constr_viol_tol": self.tol,
                "ipopt.acceptable_tol": 1e-3,
                "ipopt.acceptable_constr_viol_tol": self.tol,
                "ipopt.acceptable_iter": 3,
                "ipopt.max_iter": self.max_iter,
                "ipopt.print_level": 0,
                "print_time": False,
                "ipopt.sb": "yes",
            },
        )

    def _solve(self, x0) -> dict:
        x0 = np.clip(np.asarray(x0, dtype=float), self.problem.lower, self.problem.upper)
        lbx, ubx = self.problem.lower.copy(), self.problem.upper.copy()
        lbx[0] = ubx[0] = x0[0]
        t0 = time.perf_counter()
        sol = self._solver(x0=x0, lbx=lbx, ubx=ubx, lbg=self._lbg, ubg=self._ubg)
        stats = self._solver.stats()
        x = np.clip(np.asarray(sol["x"], dtype=float).ravel(), self.problem.lower, self.problem.upper)
        return self._result(x, int(stats.get("iter_count", -1)), str(stats.get("return_status", "")), t0)
