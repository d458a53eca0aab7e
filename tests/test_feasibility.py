"""The batched feasibility phase (design/constrained/feasibility.py): Levenberg–Marquardt on the rows."""

import jax.numpy as jnp
import numpy as np
import pytest

from semiquad_jax.design.constrained.feasibility import FeasibilitySettings, batched_feasibility
from semiquad_jax.design.problem.constraints import ConstrainedProblem


def _circle_problem(upper_b=3.0):
    """x = (fixed, a, b): a² + b² = 2 (equality), a ≥ 0.5 (inequality −a + 0.5 ≤ 0), box [-3, 3]
    (b ≤ `upper_b`)."""

    def evaluate(x, mv=None):
        return dict(
            f=x[1] + x[2],
            h=dict(circle=jnp.reshape(x[1] ** 2 + x[2] ** 2 - 2.0, (1,))),
            g=dict(right=jnp.reshape(0.5 - x[1], (1,))),
        )

    lower, upper = np.array([0.0, -3.0, -3.0]), np.array([1.0, 3.0, upper_b])
    return ConstrainedProblem(evaluate, None, None, None, ("circle",), ("right",), lower, upper, None, None)


def test_levenberg_marquardt_reaches_the_rows_from_several_starts():
    problem = _circle_problem()
    starts = np.array([[0.3, -2.0, 2.5], [0.7, 0.1, 0.1], [0.1, 2.9, -2.9], [0.9, -0.5, -0.5]])
    settings = FeasibilitySettings(iterations=25)
    x, viol, hist = batched_feasibility(problem, starts, settings)
    assert hist.shape == (4, 25)
    np.testing.assert_array_equal(x[:, 0], starts[:, 0])  # the fixed entry
    a, b = x[:, 1], x[:, 2]
    np.testing.assert_allclose(a**2 + b**2, 2.0, atol=1e-10)
    # The inequality is met with its inward margin ε (aimed at g ≤ −ε).
    assert np.all(0.5 - a <= -settings.margin + 1e-10)
    assert np.all(viol <= 1e-10)
    # φ never rises (a trial point is taken only where it is lower).
    assert np.all(np.diff(hist, axis=1) <= 0.0)


def test_steps_stay_in_the_box_and_an_unreachable_row_is_reported():
    """b ≤ −2 by the box: the circle a² + b² = 2 is then out of reach; the phase ends on the
    box face b = −2 at the least-squares point there (found here by scipy's bounded scalar
    minimiser, an independent path; Gauss–Newton converges only linearly on a problem whose
    residual stays large, so φ is checked to 0.1 %) and reports the violation of its end point."""
    from scipy.optimize import minimize_scalar

    problem = _circle_problem(upper_b=-2.0)
    settings = FeasibilitySettings(iterations=40)
    x, viol, hist = batched_feasibility(problem, np.array([[0.5, 1.0, -2.5]]), settings)
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(hist))
    assert x[0, 2] == pytest.approx(-2.0, abs=1e-12)

    def phi(a):
        return 0.5 * (a**2 + 2.0) ** 2 + 0.5 * max(0.0, 0.5 - a + settings.margin) ** 2

    a = minimize_scalar(phi, bounds=(-3.0, 3.0), method="bounded", options=dict(xatol=1e-12)).x
    end = x[0, 1]
    assert phi(a) <= hist[0, -1] <= 1.001 * phi(a)
    assert hist[0, -1] == pytest.approx(phi(end), rel=1e-12)
    assert viol[0] == pytest.approx(max(end**2 + 2.0, 0.5 - end), rel=1e-12)


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="iterations"):
        FeasibilitySettings(iterations=0)
    with pytest.raises(ValueError, match="dampings"):
        FeasibilitySettings(dampings=(1.0, 0.0))
    with pytest.raises(ValueError, match=r"`xs` must have shape \(K, 3\)"):
        batched_feasibility(_circle_problem(), np.zeros((2, 4)))


@pytest.mark.slow
def test_on_the_design_rows_the_violation_falls_and_agrees_with_the_polisher():
    """Two screened starts of the must-show search: after 10 steps the largest violation is
    below the start's, φ never rose, and the violation reported is the one the polisher (an
    independent evaluation of the same rows) measures at the returned point."""
    import jax

    from semiquad_jax.design.constrained.margins import tightened
    from semiquad_jax.design.constrained.solvers.slsqp import slsqp_polisher
    from semiquad_jax.design.constrained.starts import screened_starts
    from semiquad_jax.design.problem.constraints import Margins, make_constraints
    from semiquad_jax.design.space import DesignSpace

    space = DesignSpace(3, 0.0636, "rigid")
    margins = tightened(Margins(lift_off=0.01, friction=0.1, torque=0.05, normal_force=30.0))
    problem = make_constraints(space, "energy", True, margins, None, 17)
    xs, score = screened_starts(space, problem, jax.random.split(jax.random.PRNGKey(0), 2), draws=8)
    x, viol, hist = batched_feasibility(problem, xs, FeasibilitySettings(iterations=10))
    assert np.all(viol < score)
    assert np.all(np.diff(hist, axis=1) <= 0.0)
    pol = slsqp_polisher(problem)
    for xi, vi in zip(x, viol, strict=True):
        assert pol.violation(xi)[0] == pytest.approx(float(vi), rel=1e-9, abs=1e-12)
