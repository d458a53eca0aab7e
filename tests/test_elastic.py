"""The elastic (smoothed ℓ1) rows solver of design/constrained/solvers/elastic.py: its closed-form
row function against a direct minimisation and finite differences, and solves of tiny problems."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize_scalar
from test_interior import _infeasible_problem
from test_solvers import _tiny_constrained_problem

from semiquad_jax.design.constrained.solvers.elastic import elastic_polisher, elastic_row


@pytest.mark.parametrize("mu", [0.1, 0.01])
def test_elastic_row_is_the_inner_minimum_with_its_derivatives(mu):
    """ψ_μ(c) = min over t > max(c, 0) of t − μ log t − μ log(t − c): the closed form against a
    bounded scalar minimisation, its slope and curvature against central differences, and ψ
    within a few μ of max(c, 0) far from c = 0."""
    cs = np.array([-5.0, -0.3, -0.02, 0.0, 0.01, 0.4, 7.0])
    value, slope, curve = elastic_row(cs, mu)
    for c, v in zip(cs, value, strict=True):
        lo = max(c, 0.0)
        inner = minimize_scalar(
            lambda t, c=c: t - mu * np.log(t) - mu * np.log(t - c),
            bounds=(lo + 1e-12, lo + 50.0), method="bounded", options=dict(xatol=1e-12),
        )  # fmt: skip
        assert v == pytest.approx(inner.fun, abs=1e-9)
    step = 1e-5
    up, down = elastic_row(cs + step, mu), elastic_row(cs - step, mu)
    np.testing.assert_allclose(slope, (up[0] - down[0]) / (2 * step), rtol=1e-6)
    np.testing.assert_allclose(curve, (up[1] - down[1]) / (2 * step), rtol=1e-5)
    assert np.all((slope > 0) & (slope < 1) & (curve > 0))
    far = np.abs(cs) >= 0.3
    # ψ − max(c, 0) is the barrier's own part, −μ log of numbers near |c| and μ: a few μ
    assert np.all(
        np.abs(value[far] - np.maximum(cs[far], 0.0)) <= mu * (2 + 2 * np.abs(np.log(mu)) + np.log(8))
    )


def test_elastic_method_reaches_the_rows_of_a_tiny_problem():
    """From a start far outside (a² + b² = 12.5 against 2), a rows-only solve hands on within
    `accept`, the fixed entry untouched; a cost or a projection is refused."""
    problem = _tiny_constrained_problem()
    pol = elastic_polisher(problem, tol=1e-9, max_iter=100, accept=1e-3)
    res = pol.solve([0.5, 2.5, 2.5], cost=False)
    assert res["success"], res
    a, b = res["x"][1:]
    assert abs(a**2 + b**2 - 2.0) <= 1e-3 and a >= -1e-3
    assert res["x"][0] == 0.5
    assert (
        res["message"]
        == f"handed on at iteration {len(pol.history) - 1} (violation {res['violation']:.3g} <= 0.001)"
    )
    assert pol.history[0] == pytest.approx(10.5)
    for kwargs in (dict(cost=True), dict(cost=False, nearest=True)):
        with pytest.raises(ValueError, match="the elastic method solves the rows alone"):
            pol.solve([0.5, 2.5, 2.5], **kwargs)


def test_an_infeasible_problem_stops_at_its_least_violation():
    """a² + b² + 1 = 0 has no solution (its least violation is 1, at a = b = 0): the solve goes
    there and stops at that stationary point, before its iteration limit, saying so (three short
    steps there, or no step that lowers the elastic sum, whichever comes first)."""
    pol = elastic_polisher(_infeasible_problem(), tol=1e-9, max_iter=200, accept=1e-3)
    res = pol.solve([0.5, 2.0, 1.0], cost=False)
    assert not res["success"]
    assert res["message"].startswith(("stationary at iteration ", "no descent at iteration ")), res["message"]
    assert len(pol.history) < 200
    assert res["violation"] == pytest.approx(1.0, abs=0.02)
    assert np.all(np.abs(res["x"][1:]) < 0.15)
