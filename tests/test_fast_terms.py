"""The fast path's closed-form node terms (design/fast.py) against the model's autodiff form.

`node_terms` writes M, C q̇, G and the stance-foot force in closed form from the absolute angles;
`reduced.alpha_beta_gamma`, `reduced.constraint_torques` and `model.stance_foot_force` get the
same quantities from the Lagrangian's Jacobians (model.dynamics_terms, nested jvp), an independent
path.  Random curves and a non-zero rotor inertia (the rotor term enters only the torques).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from semiquad_jax import model, reduced
from semiquad_jax.design import fast
from semiquad_jax.params import RobotParams


@pytest.mark.parametrize("degree", [2, 4])
@pytest.mark.parametrize("kind", ["swing", "lift"])
def test_node_terms_match_the_model(degree, kind):
    params = RobotParams(rotor_inertia=3e-5, gear_ratio=50.0)
    rng = np.random.default_rng(degree)
    points = jnp.asarray(0.6 * rng.normal(size=(4, degree + 1)))
    theta_a, theta_b = 0.35, 0.95
    curve = fast._Curve(points, theta_a, theta_b)
    nodes = 9
    w = np.asarray(fast.chebyshev_operators(nodes)[0])
    # Swing: rest end at θa, s = w²; lift: rest end at θb, s = 1 − w².
    rest, other = (theta_a, theta_b) if kind == "swing" else (theta_b, theta_a)
    theta = jnp.asarray(rest + (other - rest) * w**2)
    basis = fast.node_basis(degree, nodes)[kind]
    terms = fast.node_terms(params, curve, theta, basis)
    by_theta = fast.node_terms(params, curve, theta)  # the Bernstein basis evaluated at θ
    ref = jax.vmap(lambda th: reduced.alpha_beta_gamma(params, curve, th))(theta)
    for key, r in zip(("alpha", "beta", "gamma"), ref, strict=True):
        np.testing.assert_allclose(terms[key], r, rtol=1e-11, atol=1e-11, err_msg=key)
        np.testing.assert_allclose(by_theta[key], r, rtol=1e-11, atol=1e-11, err_msg=key)

    y = jnp.asarray(rng.uniform(0.5, 3.0, size=nodes))
    tau, foot, joint, force, dphi = fast.node_samples(params, terms, y, 1.0)
    rate = jnp.sqrt(y)
    acc = -(terms["beta"] * y + terms["gamma"]) / terms["alpha"]
    for i in range(nodes):
        th = theta[i]
        u, passive = reduced.constraint_torques(params, curve, th, rate[i], acc[i])
        assert abs(float(passive)) < 1e-9  # θ̈ is the reduced one
        np.testing.assert_allclose(tau[i], u, rtol=1e-10, atol=1e-10)
        q, qd, qdd = reduced.joint_state(curve, th, rate[i], acc[i])
        np.testing.assert_allclose(
            force[i], model.stance_foot_force(params, q, qd, qdd), rtol=1e-10, atol=1e-9
        )
        joints = model.joint_positions(params, q)
        np.testing.assert_allclose(foot[i], joints[5, 1], atol=1e-13)
        np.testing.assert_allclose(joint[i], jnp.min(joints[1:5, 1]), atol=1e-13)
        np.testing.assert_allclose(dphi[i], curve(th)[1], rtol=1e-11, atol=1e-11)
