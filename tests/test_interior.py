"""The dense interior point of the rows phase (design/constrained/solvers/interior.py): its
condensed Newton step against the full primal-dual system solved directly, and its solves on a
tiny problem with a known feasible set (to `tol`, handed on within `accept`, given up by its schedule)."""

from __future__ import annotations

import numpy as np
import pytest
from test_solvers import _tiny_constrained_problem

from semiquad_jax.design.constrained.solvers.interior import direction, interior_polisher


def test_condensed_step_solves_the_full_primal_dual_system():
    """dy, ds, dλ, dz from the condensed (n + p) system equal the solution of the whole
    linearised barrier KKT system (stationarity, primal rows, the three complementarities)."""
    rng = np.random.default_rng(3)
    n, p, m, mu, prox = 4, 1, 6, 0.1, 0.3
    lo, hi = -np.ones(n), 2.0 * np.ones(n)
    y = rng.uniform(-0.5, 1.5, n)
    s = rng.uniform(0.1, 2.0, m)
    h, g = rng.normal(size=p), rng.normal(size=m)
    lam_h, lam_g = rng.normal(size=p), rng.normal(size=m)
    zl, zu, zs = rng.uniform(0.1, 2.0, n), rng.uniform(0.1, 2.0, n), rng.uniform(0.1, 2.0, m)
    gf, jh, jg = rng.normal(size=n), rng.normal(size=(p, n)), rng.normal(size=(m, n))
    step = direction(y, s, lo, hi, h, g, lam_h, lam_g, zl, zu, zs, mu, prox, lambda _: (gf, jh, jg))
    dy, ds, dlh, dlg, dzl, dzu, dzs, _ = step

    # The full system in (dy, ds, dλ_h, dλ_g, dz_l, dz_u, dz_s).
    sizes = [n, m, p, m, n, n, m]
    at = np.cumsum([0] + sizes)
    big = np.zeros((at[-1], at[-1]))
    rhs = np.zeros(at[-1])
    blk = lambda r, c, a: big.__setitem__((slice(at[r], at[r + 1]), slice(at[c], at[c + 1])), a)  # noqa: E731
    eye = np.eye
    blk(0, 0, (prox + 1e-8) * eye(n)), blk(0, 2, jh.T), blk(0, 3, jg.T), blk(0, 4, -eye(n)), blk(0, 5, eye(n))
    rhs[at[0] : at[1]] = -(gf + jh.T @ lam_h + jg.T @ lam_g - zl + zu)
    blk(1, 3, eye(m)), blk(1, 6, -eye(m))
    rhs[at[1] : at[2]] = -(lam_g - zs)
    blk(2, 0, jh), blk(2, 2, -1e-9 * eye(p))
    rhs[at[2] : at[3]] = -h
    blk(3, 0, jg), blk(3, 1, eye(m))
    rhs[at[3] : at[4]] = -(g + s)
    blk(4, 0, np.diag(zl)), blk(4, 4, np.diag(y - lo))
    rhs[at[4] : at[5]] = mu - (y - lo) * zl
    blk(5, 0, -np.diag(zu)), blk(5, 5, np.diag(hi - y))
    rhs[at[5] : at[6]] = mu - (hi - y) * zu
    blk(6, 1, np.diag(zs)), blk(6, 6, np.diag(s))
    rhs[at[6] : at[7]] = mu - s * zs
    full = np.linalg.solve(big, rhs)
    np.testing.assert_allclose(np.concatenate([dy, ds, dlh, dlg, dzl, dzu, dzs]), full, rtol=1e-8, atol=1e-10)


def test_interior_point_reaches_the_rows_of_a_tiny_problem():
    """From a start far outside (a² + b² = 12.5 against 2), a rows-only solve ends on the circle
    with a ≥ 0 to `tol`, named "feasible at iteration k", at its first iterate that close; the
    fixed entry x[0] untouched."""
    problem = _tiny_constrained_problem()
    pol = interior_polisher(problem, tol=1e-9, max_iter=100)
    res = pol.solve([0.5, 2.5, 2.5], cost=False)
    assert res["success"], res
    a, b = res["x"][1:]
    assert abs(a**2 + b**2 - 2.0) <= 1e-9 and a >= -1e-9
    assert res["x"][0] == 0.5
    k = len(pol.history) - 1
    assert res["message"] == f"feasible at iteration {k}"
    assert pol.history[-1] <= 1e-9 and all(v > 1e-9 for v in pol.history[:-1])
    assert pol.history[0] == pytest.approx(10.5)  # the circle's row at the start


def test_interior_point_hands_on_within_accept_and_gives_up_by_its_schedule():
    problem = _tiny_constrained_problem()
    exact = interior_polisher(problem, tol=1e-9, max_iter=100)
    full = exact.solve([0.5, 3.0, 3.0], cost=False)
    loose = interior_polisher(problem, tol=1e-9, max_iter=100, accept=0.5, share=exact)
    rows = loose.solve([0.5, 3.0, 3.0], cost=False)
    assert rows["success"] and 1e-9 < rows["violation"] <= 0.5
    assert rows["message"].startswith("handed on at iteration ")
    assert rows["iterations"] < full["iterations"]
    stopped = interior_polisher(problem, tol=1e-9, max_iter=100, give_up=((2, 1e-3),), share=exact)
    res = stopped.solve([0.5, 3.0, 3.0], cost=False)
    assert not res["success"]
    assert res["message"].startswith("given up at iteration 2 (violation ")
    assert len(stopped.history) == 3
    with pytest.raises(ValueError, match="`accept` must be None or >= `tol`"):
        interior_polisher(problem, tol=1e-6, accept=1e-7)
    with pytest.raises(ValueError, match=r"`proximal` must be >= 0"):
        interior_polisher(problem, proximal=-1.0)
    flat = problem._replace(upper=np.array([1.0, -3.0, 3.0]))  # a = −3 fixed by its box
    with pytest.raises(ValueError, match=r"lower < upper in every free parameter; not so at \[1\]"):
        interior_polisher(flat)


class _FakeRows:
    """A rows-phase solver that records its starts and succeeds where told."""

    def __init__(self, ok: bool, iterations: int):
        self.ok, self.iterations, self.starts = ok, iterations, []

    def solve(self, x0, cost=True):
        assert cost is False
        self.starts.append(np.array(x0))
        return dict(x=np.asarray(x0) + 1.0, success=self.ok, iterations=self.iterations, message="m")


@pytest.mark.parametrize(
    "oks, solver, calls, iterations",
    [
        ((True, True, True), "elastic", (1, 0, 0), 7),
        ((False, True, True), "interior point", (1, 1, 0), 7 + 9),
        ((False, False, True), "IPOPT", (1, 1, 1), 7 + 9 + 40),
        ((False, False, False), "none", (1, 1, 1), 7 + 9 + 40),
    ],
)
def test_start_solver_tries_its_rows_solvers_in_turn_from_the_same_start(oks, solver, calls, iterations):
    from semiquad_jax.design.constrained.start_solver import StartSolver

    solver_ = StartSolver.__new__(StartSolver)  # the phases' solvers replaced by fakes
    fakes = [_FakeRows(ok, n) for ok, n in zip(oks, (7, 9, 40), strict=True)]
    solver_.rows = list(zip(("elastic", "interior point", "IPOPT"), fakes, strict=True))
    x0 = np.array([0.5, 1.0, 2.0])
    rec = solver_.rows_phase(x0)
    assert rec["rows_solver"] == solver and rec["success"] == any(oks)
    assert rec["iterations"] == iterations  # every solver's iterations counted
    assert tuple(len(f.starts) for f in fakes) == calls
    for fake in fakes:
        for start in fake.starts:
            np.testing.assert_array_equal(start, x0)  # each from the start, not the other's end
    solver_.rows = solver_.rows[2:]  # IPOPT alone
    assert solver_.rows_phase(x0)["rows_solver"] == ("IPOPT" if oks[2] else "none")


def test_rows_solvers_are_checked_and_built_in_order():
    from semiquad_jax.design.constrained.solvers.elastic import Elastic
    from semiquad_jax.design.constrained.solvers.interior import InteriorPoint
    from semiquad_jax.design.constrained.solvers.slsqp import slsqp_polisher
    from semiquad_jax.design.constrained.start_solver import ProblemSpec, check_rows_solvers, rows_solvers

    assert check_rows_solvers(["Interior", " elastic"]) == ("interior", "elastic")
    for bad in ([], ["elastic", "elastic"], ["newton"]):
        with pytest.raises(ValueError, match="rows_solvers"):
            check_rows_solvers(bad)
    problem = _tiny_constrained_problem()
    spec = ProblemSpec(3, 0.1, "rigid", "energy", {}, rows_solvers=("interior", "elastic"))
    share = slsqp_polisher(problem)
    built = rows_solvers(problem, spec, share)
    assert [name for name, _ in built] == ["interior point", "elastic"]
    assert isinstance(built[0][1].method, InteriorPoint) and isinstance(built[1][1].method, Elastic)
    # one set of compiled rows (values, Jacobians, batched trials) for all, each its own cache
    assert built[1][1].evaluator.compiled is built[0][1].evaluator.compiled is share.evaluator.compiled
    assert built[1][1].evaluator is not built[0][1].evaluator


def test_batched_trial_values_match_the_single_ones():
    """The line search's batched values equal :meth:`_values` at each point: rows only, with the
    cost, and with a projection's anchor."""
    pol = interior_polisher(_tiny_constrained_problem(), tol=1e-9)
    xs = np.array([[0.5, 1.0, 0.5], [0.5, -2.0, 2.5], [0.5, 0.3, -1.2]])
    for weight, anchor in ((0.0, None), (1.0, None), (1.0, np.array([0.5, 1.0, 1.0]))):
        pol.evaluator.cost_weight, pol.evaluator.anchor = weight, anchor
        pol.evaluator.reset()
        batch = pol.evaluator.batch_values(xs)
        for i, x in enumerate(xs):
            f, h, g = pol.evaluator.values(x)
            assert batch[0][i] == pytest.approx(f, rel=1e-14, abs=1e-15)
            np.testing.assert_allclose(batch[1][i], h, rtol=1e-14)
            np.testing.assert_allclose(batch[2][i], g, rtol=1e-14)


def test_an_infeasible_problem_stops_where_no_step_is_accepted():
    """a² + b² + 1 = 0 has no solution (its least violation is 1, at a = b = 0): the solve
    comes near that and stops once the restorations have run out, before its iteration limit,
    saying so."""
    pol = interior_polisher(_infeasible_problem(), tol=1e-9, max_iter=200)
    res = pol.solve([0.5, 2.0, 1.0], cost=False)
    assert not res["success"]
    assert res["message"].startswith("no acceptable step at iteration "), res["message"]
    assert len(pol.history) < 200
    assert 1.0 <= min(pol.history) <= 1.1  # never below the least violation, and near it


def _infeasible_problem():
    """The tiny problem with its circle a² + b² + 1 = 0: no solution, least violation 1 at 0."""
    import jax.numpy as jnp

    def evaluate(x, mv=None):
        return dict(
            f=x[1] + x[2],
            h=dict(circle=jnp.reshape(x[1] ** 2 + x[2] ** 2 + 1.0, (1,))),
            g=dict(positive=jnp.reshape(-x[1], (1,))),
        )

    return _tiny_constrained_problem()._replace(evaluate=evaluate)
