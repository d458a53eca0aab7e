"""The solvers of one start (design/constrained/solvers/): the shared evaluator (the stacked rows
split apart, their Jacobians, non-finite entries replaced), SLSQP and IPOPT on a tiny problem with
a known solution (rows and cost, the rows alone, the nearest feasible point, a working set), and
their stop rules (IPOPT's give-up schedule, its first feasible point, a hand-off within `accept`,
SLSQP's divergence)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from semiquad_jax.design.constrained.solvers.slsqp import slsqp_polisher
from semiquad_jax.design.problem.constraints import ConstrainedProblem


def _tiny_constrained_problem():
    """x = (fixed, a, b): min a + b s.t. a² + b² = 2, −a ≤ 0.  Without the inequality the
    minimum would be a = b = −1; with it, a = 0, b = −√2 (the inequality active)."""

    def evaluate(x, mv=None):
        return dict(
            f=x[1] + x[2],
            h=dict(circle=jnp.reshape(x[1] ** 2 + x[2] ** 2 - 2.0, (1,))),
            g=dict(positive=jnp.reshape(-x[1], (1,))),
        )

    lower, upper = np.array([0.0, -3.0, -3.0]), np.array([1.0, 3.0, 3.0])
    return ConstrainedProblem(
        evaluate, None, None, None, ("circle",), ("positive",), lower, upper, None, None
    )


def test_slsqp_polish_on_a_tiny_problem():
    pol = slsqp_polisher(_tiny_constrained_problem(), tol=1e-9)
    res = pol.run([0.5, 1.0, 0.5])
    assert res["success"]
    np.testing.assert_allclose(res["x"][1:], [0.0, -np.sqrt(2.0)], atol=1e-6)
    assert res["x"][0] == 0.5  # the fixed entry
    assert res["binding"] == "positive"
    # An infeasible problem (the circle out of the box) says which row is violated.
    far = pol.run([0.5, 3.0, 3.0])
    assert far["success"] or far["binding"] in ("circle", "positive")


def test_polisher_values_and_jacobians_from_the_stacked_rows():
    """The polisher's (f, h, g) and their Jacobians, from one stacked output a call, are the
    problem's rows and their forward-mode Jacobians split apart; non-finite entries replaced."""
    problem = _tiny_constrained_problem()
    pol = slsqp_polisher(problem, tol=1e-9)
    x = np.array([0.5, 0.3, -1.2])
    f, h, g = pol.evaluator.values(x)
    want = problem.rows(jnp.asarray(x))
    np.testing.assert_array_equal([f], [float(want[0])])
    np.testing.assert_array_equal(h, want[1])
    np.testing.assert_array_equal(g, want[2])
    jf, jh, jg = pol.evaluator.jacobians(x)
    wj = jax.jacfwd(problem.rows)(jnp.asarray(x))
    np.testing.assert_array_equal(jf, wj[0])
    np.testing.assert_array_equal(jh, wj[1])
    np.testing.assert_array_equal(jg, wj[2])
    assert jf.shape == (3,) and jh.shape == (1, 3) and jg.shape == (1, 3)
    np.testing.assert_array_equal(jf, [0.0, 1.0, 1.0])  # ∂(a + b)/∂x
    # a batch of values, split along the last axis
    out = np.stack([np.concatenate([[1.0], [2.0], [3.0]]), [np.inf, np.nan, -4.0]])
    bf, bh, bg = pol.evaluator._split(out)
    np.testing.assert_array_equal(bh, [[2.0], [np.nan]])
    np.testing.assert_array_equal(bg, [[3.0], [-4.0]])
    from semiquad_jax.design.constrained.solvers.common import _clean

    finite = np.array([1.0, -2.0])
    assert _clean(finite, 0.0) is finite  # nothing to replace: no copy
    np.testing.assert_array_equal(_clean(bf, 7.0), [1.0, 7.0])


@pytest.mark.parametrize("cls", ["slsqp", "ipopt"])
def test_working_set_adds_the_rows_a_solve_violated(cls):
    """With `working_set` = 0.5 the start's inequality (−a = −1 there) is left out: the first
    round ends at a = b = −1, which violates it; the second round has it and ends where the
    solve on every row does (a = 0, b = −√2)."""
    from semiquad_jax.design.constrained.solvers.ipopt import ipopt_polisher

    seen = []

    def recording(base):
        def build(*args, **kwargs):  # the polisher, its solver's calls recorded
            pol = base(*args, **kwargs)
            solve_rows = pol.method.solve_rows

            def recorded(ev, x0, max_iter, rows):
                seen.append(None if rows is None else list(rows))
                return solve_rows(ev, x0, max_iter, rows)

            pol.method.solve_rows = recorded
            return pol

        return build

    base = slsqp_polisher if cls == "slsqp" else ipopt_polisher
    problem = _tiny_constrained_problem()
    res = recording(base)(problem, tol=1e-9, working_set=0.5).solve([0.5, 1.0, 0.5])
    assert res["success"], res
    np.testing.assert_allclose(res["x"][1:], [0.0, -np.sqrt(2.0)], atol=1e-6)
    assert seen == [[], [0]]
    seen.clear()
    full = recording(base)(problem, tol=1e-9).solve([0.5, 1.0, 0.5])
    assert seen == [None]
    np.testing.assert_allclose(full["x"], res["x"], atol=1e-6)
    with pytest.raises(ValueError, match="working_set"):
        base(problem, working_set=0.0)


@pytest.mark.parametrize("cls", ["slsqp", "ipopt"])
def test_nearest_feasible_point_on_a_tiny_problem(cls):
    """`nearest`: the feasible point nearest to the start (the box widths are equal here, so the
    Euclidean projection onto the circle's arc a ≥ 0), reported with the design cost a + b."""
    from semiquad_jax.design.constrained.solvers.ipopt import ipopt_polisher

    problem = _tiny_constrained_problem()
    pol = slsqp_polisher(problem, tol=1e-9) if cls == "slsqp" else ipopt_polisher(problem, tol=1e-9)
    start = np.array([0.5, 1.5, 0.5])
    res = pol.solve(start, cost=False, nearest=True)
    assert res["success"], res
    expected = np.sqrt(2.0) * start[1:] / np.linalg.norm(start[1:])
    np.testing.assert_allclose(res["x"][1:], expected, atol=1e-6)
    assert res["f"] == pytest.approx(expected.sum(), abs=1e-6)
    # Afterwards the polisher minimises the design cost again.
    assert pol.solve(start, cost=True)["x"][1] == pytest.approx(0.0, abs=1e-6)


def test_ipopt_gives_up_a_start_by_its_schedule():
    """A start still violating its rows by more than v at iteration k stops there, named so."""
    from semiquad_jax.design.constrained.solvers.ipopt import ipopt_polisher

    problem = _tiny_constrained_problem()
    pol = ipopt_polisher(problem, tol=1e-9, give_up=((2, 1e-3),))
    res = pol.solve([0.5, 3.0, 3.0], cost=False)
    assert not res["success"]
    assert res["message"].startswith("given up at iteration 2 (violation ")
    assert len(pol.history) == 3 and pol.history[-1] > 1e-3
    # Without the schedule the same start converges.
    free = ipopt_polisher(problem, tol=1e-9, share=pol)
    assert free.solve([0.5, 3.0, 3.0], cost=False)["success"]
    with pytest.raises(ValueError, match="same problem"):
        slsqp_polisher(_tiny_constrained_problem(), share=pol)


def test_ipopt_stops_a_rows_only_solve_at_its_first_feasible_point():
    """Without a cost (a feasibility problem) IPOPT stops at the first iterate within `tol`,
    named so; with the cost it goes on to the optimum (a = 0, b = −√2)."""
    from semiquad_jax.design.constrained.solvers.ipopt import ipopt_polisher

    pol = ipopt_polisher(_tiny_constrained_problem(), tol=1e-6)
    rows = pol.solve([0.5, 3.0, 3.0], cost=False)
    assert rows["success"] and rows["violation"] <= 1e-6
    assert rows["message"] == f"feasible at iteration {len(pol.history) - 1}"
    assert pol.history[-1] <= 1e-6 and all(v > 1e-6 for v in pol.history[:-1])
    best = pol.solve([0.5, 3.0, 3.0], cost=True)
    assert best["success"] and best["message"] != rows["message"]
    np.testing.assert_allclose(best["x"][1:], [0.0, -np.sqrt(2.0)], atol=1e-6)


def test_ipopt_hands_a_rows_only_solve_on_within_accept():
    """With `accept`, a rows-only solve is done, and a success, at its first iterate within it
    (named a hand-off where it is above `tol`); a solve with the cost still needs `tol`; an
    `accept` below `tol` and a hand-off outside [0, 1] are refused by name."""
    from semiquad_jax.design.constrained.search import SearchSettings
    from semiquad_jax.design.constrained.solvers.ipopt import ipopt_polisher

    problem = _tiny_constrained_problem()
    exact = ipopt_polisher(problem, tol=1e-9)
    full = exact.solve([0.5, 3.0, 3.0], cost=False)
    loose = ipopt_polisher(problem, tol=1e-9, accept=0.5, share=exact)
    rows = loose.solve([0.5, 3.0, 3.0], cost=False)
    k = len(loose.history) - 1
    assert rows["success"] and 1e-9 < rows["violation"] <= 0.5
    assert rows["message"] == f"handed on at iteration {k} (violation {rows['violation']:.3g} <= 0.5)"
    assert all(v > 0.5 for v in loose.history[:-1])
    assert rows["iterations"] < full["iterations"]  # the test can fail: the hand-off comes earlier
    best = loose.solve([0.5, 3.0, 3.0], cost=True)
    assert best["success"] and best["violation"] <= 1e-9
    np.testing.assert_allclose(best["x"][1:], [0.0, -np.sqrt(2.0)], atol=1e-6)
    with pytest.raises(ValueError, match="`accept` must be None or >= `tol`"):
        ipopt_polisher(problem, tol=1e-6, accept=1e-7)
    with pytest.raises(ValueError, match=r"`rows_handoff` must be in \[0, 1\], got 1.5"):
        SearchSettings(rows_handoff=1.5)


def test_a_diverging_slsqp_solve_stops_after_n_iterates_above_the_violation():
    """`diverged` = (n, v): the solve stops at the n-th iterate in a row whose largest scaled
    violation exceeds v, named so; without it (or with v above every iterate's) the same solve
    runs on to the rows."""
    problem = _tiny_constrained_problem()
    free = slsqp_polisher(problem, tol=1e-9)
    full = free.solve([0.5, 3.0, 3.0], cost=False)
    assert full["success"] and full["iterations"] > 2
    stopped = slsqp_polisher(problem, tol=1e-9, diverged=(2, 1e-6), share=free)
    res = stopped.solve([0.5, 3.0, 3.0], cost=False)
    assert not res["success"] and res["iterations"] == 2
    assert res["message"] == f"diverged at iteration 2 (violation {res['violation']:.3g})"
    lax = slsqp_polisher(problem, tol=1e-9, diverged=(2, 1e3), share=free)
    np.testing.assert_array_equal(lax.solve([0.5, 3.0, 3.0], cost=False)["x"], full["x"])
    for bad in ((0, 1.0), (2, 0.0), (2,)):
        with pytest.raises(ValueError, match="`diverged` must be None or"):
            slsqp_polisher(problem, diverged=bad)
