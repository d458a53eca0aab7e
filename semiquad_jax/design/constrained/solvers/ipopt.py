"""The rows solved by IPOPT (casadi's wheel, MUMPS; limited-memory Hessian) with the exact JAX
Jacobians through casadi callbacks: a filter line search that, unlike SLSQP's merit function,
copes with starts whose rows are far from satisfied."""

from __future__ import annotations

import time

import numpy as np

from ...problem.constraints import ConstrainedProblem
from .common import Evaluator, Polisher, StopRules, largest_violation

__all__ = ["Ipopt", "ipopt_polisher"]


def ipopt_polisher(
    problem: ConstrainedProblem,
    tol: float = 1e-9,
    max_iter: int = 300,
    give_up=(),
    share: Polisher | None = None,
    working_set: float | None = None,
    options: dict | None = None,
    accept: float | None = None,
) -> Polisher:
    """IPOPT (:class:`Ipopt`) on `problem`, at most `max_iter` iterations a solve, the compiled
    functions of `share` where given, on a working set (`working_set`, :class:`.common.Polisher`)."""
    return Polisher(problem, Ipopt(tol, give_up, options, accept), max_iter, share, working_set)


class Ipopt:
    """IPOPT as a :class:`.common.RowsMethod`: a filter line search that, unlike SLSQP's merit
    function, copes with starts whose rows are far from satisfied.

    Arguments:
        tol: feasibility tolerance on the scaled rows (also IPOPT's own constraint tolerances).
        give_up: the schedule of ``(iteration, violation)`` pairs at which a solve stops
            (:class:`.common.StopRules`).
        options: more IPOPT options by IPOPT's names, e.g. ``{"mu_strategy": "adaptive"}``.
        accept: ≥ tol (default tol): a rows-only solve stops at its first iterate whose largest
            scaled violation is within `accept` and counts as a success there — a hand-off to a
            solver that goes on from it (:class:`..start_solver.StartSolver`).
    """

    def __init__(
        self, tol: float = 1e-9, give_up=(), options: dict | None = None, accept: float | None = None
    ):
        import casadi as ca

        self.stops = StopRules(tol, give_up, accept)
        self.options = {f"ipopt.{k}": v for k, v in (options or {}).items()}  # IPOPT's own names
        self.history: list[float] = []  # the largest scaled violation of each iterate, last solve
        self._ca = ca
        self._ev = None  # the evaluator of the solve under way (the callbacks read it)
        self._solvers = {}  # (inequality rows, max_iter) → the casadi solver and its bounds

    def warm_up(self, ev: Evaluator) -> None:
        ev.warm_up()

    def _casadi(self, rows):
        """The casadi NLP on the equalities and the inequality rows `rows` (indices): (nlp, lbg,
        ubg, the iteration callback, the other callbacks to keep alive), the callbacks evaluating
        the cached JAX values and Jacobians."""
        ca = self._ca
        n = len(self._ev.problem.lower)
        nh, ng = len(self._ev.problem.h_names), len(rows)
        owner = self

        class _Fn(ca.Callback):
            def __init__(self, name, which, size, jac=None, of=None):
                ca.Callback.__init__(self)
                self.which, self.size, self.jac_fn, self.of = which, size, jac, of
                self.construct(name, {"enable_fd": False})

            def get_n_in(self):
                return 1 if self.which != "jac" else 2

            def get_n_out(self):
                return 1

            def get_sparsity_in(self, i):
                return ca.Sparsity.dense(n, 1) if i == 0 else ca.Sparsity.dense(self.size, 1)

            def get_sparsity_out(self, i):
                return (
                    ca.Sparsity.dense(self.size, n)
                    if self.which == "jac"
                    else ca.Sparsity.dense(self.size, 1)
                )

            def _output(self, x):
                if self.which == "f":
                    return np.atleast_1d(owner._ev.values(x)[0])
                if self.which == "g":
                    v = owner._ev.values(x)
                    return np.concatenate([v[1], v[2][rows]])
                c = owner._ev.jacobians(x)
                return np.atleast_2d(c[0]) if self.of == "f" else np.vstack([c[1], c[2][rows]])

            def eval(self, arg):
                return [self._output(np.asarray(arg[0], dtype=float).ravel())]

            # Zero-copy evaluation into casadi's buffers: returning a (1102, 35) Jacobian as a
            # numpy array costs casadi an element-by-element conversion, several calls an IPOPT
            # iteration.
            def has_eval_buffer(self):
                return True

            def eval_buffer(self, arg, res):
                x = np.array(np.frombuffer(arg[0], dtype=np.float64))
                out = np.frombuffer(res[0], dtype=np.float64)
                out[:] = self._output(x).ravel(order="F")  # casadi's dense matrices: column-major
                return 0

            def has_jacobian(self):
                return self.jac_fn is not None

            def get_jacobian(self, name, inames, onames, opts):
                return self.jac_fn

        class _Progress(ca.Callback):
            """IPOPT's iteration callback: records the violation, asks to stop per `give_up`."""

            def __init__(self):
                ca.Callback.__init__(self)
                self.construct("progress", {})

            def get_n_in(self):
                return ca.nlpsol_n_out()

            def get_n_out(self):
                return 1

            def get_name_in(self, i):
                return ca.nlpsol_out(i)

            def get_name_out(self, i):
                return "ret"

            def get_sparsity_in(self, i):
                name = ca.nlpsol_out(i)
                if name == "f":
                    return ca.Sparsity.scalar()
                if name in ("x", "lam_x"):
                    return ca.Sparsity.dense(n)
                if name in ("g", "lam_g"):
                    return ca.Sparsity.dense(nh + ng)
                return ca.Sparsity(0, 0)

            def eval(self, arg):
                values = np.asarray(arg[ca.nlpsol_out().index("g")], dtype=float).ravel()
                viol = largest_violation(values[:nh], values[nh:])[0]
                owner.history.append(viol)
                k = len(owner.history) - 1
                # A rows-only solve (no cost, no anchor) is done at its first feasible point:
                # IPOPT would go on to tighten the barrier of a problem without a cost (4.7 % of
                # the rows phase's iterations on the starts that reach the rows).
                return [0 if owner.stops.reason(k, viol, owner._ev.rows_only()) is None else 1]

        jf = _Fn("jf", "jac", 1, of="f")
        jg = _Fn("jg", "jac", nh + ng, of="g")
        fn, gn, progress = _Fn("f", "f", 1, jf), _Fn("g", "g", nh + ng, jg), _Progress()
        x = ca.MX.sym("x", n)
        nlp = {"x": x, "f": fn(x), "g": gn(x)}
        lbg = np.concatenate([np.zeros(nh), np.full(ng, -np.inf)])
        keep = (jf, jg, fn, gn)  # casadi holds the callbacks by reference only
        return nlp, lbg, np.zeros(nh + ng), progress, keep

    def _nlpsol(self, rows, max_iter: int):
        """The casadi IPOPT solver on the inequality rows `rows` with this iteration limit, and
        its row bounds (built once per row set and limit, the last few kept)."""
        key = (rows.tobytes(), max_iter)
        if key not in self._solvers:
            if len(self._solvers) >= 8:
                self._solvers.pop(next(iter(self._solvers)))
            nlp, lbg, ubg, progress, keep = self._casadi(rows)
            solver = self._ca.nlpsol(
                "polish",
                "ipopt",
                nlp,
                {
                    "ipopt.hessian_approximation": "limited-memory",
                    # Feasibility to `tol`; optimality only loosely (the rows decide realisability,
                    # the cost ranks): stop at an acceptable point after 3 such iterations.
                    "ipopt.tol": 1e-6,
                    "ipopt.constr_viol_tol": self.stops.tol,
                    "ipopt.acceptable_tol": 1e-3,
                    "ipopt.acceptable_constr_viol_tol": self.stops.tol,
                    "ipopt.acceptable_iter": 3,
                    "ipopt.max_iter": max_iter,
                    "ipopt.print_level": 0,
                    "print_time": False,
                    "ipopt.sb": "yes",
                    # MUMPS's workspace at 50 % above its estimate (IPOPT's default: 1000 %): the
                    # whole workspace is allocated and zeroed at every factorisation.
                    "ipopt.mumps_mem_percent": 50,
                    "iteration_callback": progress,
                    **self.options,
                },
            )
            self._solvers[key] = (solver, lbg, ubg, (progress, keep))
        return self._solvers[key]

    def solve_rows(self, ev: Evaluator, x0, max_iter: int, rows) -> dict:
        """IPOPT from x0 on the equalities and the inequality rows `rows` (indices; None: all)."""
        problem = ev.problem
        self._ev = ev
        x0 = np.clip(np.asarray(x0, dtype=float), problem.lower, problem.upper)
        rows = np.arange(len(problem.g_names)) if rows is None else np.asarray(rows, dtype=np.int64)
        lbx, ubx = problem.lower.copy(), problem.upper.copy()
        lbx[0] = ubx[0] = x0[0]
        t0 = time.perf_counter()
        self.history = []
        solver, lbg, ubg, _ = self._nlpsol(rows, max_iter)
        sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        stats = solver.stats()
        x = np.clip(np.asarray(sol["x"], dtype=float).ravel(), problem.lower, problem.upper)
        status = str(stats.get("return_status", ""))
        if status == "User_Requested_Stop" and self.history:
            status = self.stops.reason(len(self.history) - 1, self.history[-1], ev.rows_only()) or status
        return ev.result(x, int(stats.get("iter_count", -1)), status, t0, self.stops)
