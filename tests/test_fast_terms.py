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

    def reference(th, rate, acc):  # the model's own functions, node by node (vmap: one pass)
        u, passive = reduced.constraint_torques(params, curve, th, rate, acc)
        q, qd, qdd = reduced.joint_state(curve, th, rate, acc)
        joints = model.joint_positions(params, q)
        force = model.stance_foot_force(params, q, qd, qdd)
        return u, passive, force, joints[5, 1], jnp.min(joints[1:5, 1]), curve(th)[1]

    u, passive, force_ref, foot_ref, joint_ref, dphi_ref = jax.vmap(reference)(theta, rate, acc)
    assert np.max(np.abs(passive)) < 1e-9  # θ̈ is the reduced one
    np.testing.assert_allclose(tau, u, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(force, force_ref, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(foot, foot_ref, atol=1e-13)
    np.testing.assert_allclose(joint, joint_ref, atol=1e-13)
    np.testing.assert_allclose(dphi, dphi_ref, rtol=1e-11, atol=1e-11)


def test_cos_sin_matches_the_library_and_its_derivative():
    """The fast path's own cos/sin (range reduction and polynomials) against numpy's, over the
    angles a cycle meets and far beyond, and its derivative against the analytic one."""
    x = np.concatenate([np.linspace(-40.0, 40.0, 200_001), [0.0, np.pi / 4, np.pi / 2, -np.pi, 1e3 + 0.1]])
    c, s = jax.jit(fast.cos_sin)(jnp.asarray(x))
    np.testing.assert_allclose(np.asarray(c), np.cos(x), rtol=0, atol=2.5e-16)
    np.testing.assert_allclose(np.asarray(s), np.sin(x), rtol=0, atol=2.5e-16)
    xs = jnp.asarray(np.linspace(-7.0, 7.0, 101))
    dc = jax.vmap(jax.grad(lambda t: fast.cos_sin(t)[0]))(xs)
    ds = jax.vmap(jax.grad(lambda t: fast.cos_sin(t)[1]))(xs)
    np.testing.assert_allclose(np.asarray(dc), -np.sin(np.asarray(xs)), rtol=0, atol=2.5e-16)
    np.testing.assert_allclose(np.asarray(ds), np.cos(np.asarray(xs)), rtol=0, atol=2.5e-16)
    # Second derivative (the design's gradients of gradients): −cos and −sin.
    ddc = jax.vmap(jax.grad(jax.grad(lambda t: fast.cos_sin(t)[0])))(xs)
    np.testing.assert_allclose(np.asarray(ddc), -np.cos(np.asarray(xs)), rtol=0, atol=2.5e-16)


_TWO_DEVICE_SCRIPT = """
import json, sys
import jax, jax.numpy as jnp, numpy as np
from semiquad_jax.design import fast
assert len(jax.devices()) == 2, jax.devices()
def member(x):  # a cheap stand-in for a cycle: a non-linear map of one member's row
    c, s = fast.cos_sin(x)
    return jnp.sum(c * s) + x[0] ** 3
x = jnp.asarray(np.random.default_rng(0).normal(size=(12, 5)))
plain = jax.jit(jax.vmap(jax.value_and_grad(member)))(x)
split = jax.jit(fast.chunked_vmap(jax.value_and_grad(member), 4, jax.devices()))(x)
odd = jax.jit(fast.chunked_vmap(member, 4, jax.devices()))(x[:7])
print("RESULT " + json.dumps(dict(
    value=float(jnp.max(jnp.abs(plain[0] - split[0]))), grad=float(jnp.max(jnp.abs(plain[1] - split[1]))),
    odd=float(jnp.max(jnp.abs(odd - jax.vmap(member)(x[:7])))),
    devices=sorted(str(d) for d in split[0].sharding.device_set))))
"""


def test_chunked_vmap_splits_a_batch_across_devices(run_on_two_devices):
    """`chunked_vmap` with two (forced) CPU devices: chunks of 4 on each device, the same values
    and gradients as one vmap, the result laid out on both devices; an odd batch on one."""
    out = run_on_two_devices(_TWO_DEVICE_SCRIPT)
    assert out["value"] < 1e-14 and out["grad"] < 1e-14 and out["odd"] < 1e-14
    assert len(out["devices"]) == 2


def test_local_jacobians_give_the_same_cycle_and_derivatives():
    """fast_cycle with each phase differentiated by its own curve and interval (the constraint
    rows' setting) against plain autodiff through the whole cycle: the same values, and the same forward-mode Jacobian and reverse-mode gradient in the 35 parameters of a
    free-configuration space, at a random point of the space (a wrong contraction of the
    phases' tangents, or a phase input left out of them, shows at 1e-2 and more)."""
    from semiquad_jax.design.space import DesignSpace

    space = DesignSpace(3, 0.0636, "rigid")
    x = space.to_physical(space.random_start(jax.random.PRNGKey(5)))

    def cycle(x, local):
        f = space.cycle(space.physical_to_gait(x), nodes=9, local_jacobians=local)
        s = f["samples"]
        return jnp.concatenate(
            [jnp.stack([f["periodicity"], f["stop_residual_3"], f["T_tot"], f["work_positive"]]),
             s["torque"].ravel(), s["normal_force"].ravel(), s["y"].ravel(), f["trailing_vy"]]
        )  # fmt: skip

    plain, local = (jax.jit(lambda x, b=b: cycle(x, b)) for b in (False, True))
    # The same operations; the parameters enter a phase as an argument instead of a constant,
    # which moves XLA's constant folding by an ulp or two.
    np.testing.assert_allclose(np.asarray(local(x)), np.asarray(plain(x)), rtol=1e-13, atol=1e-13)
    jac_plain, jac_local = (np.asarray(jax.jit(jax.jacfwd(f))(x)) for f in (plain, local))
    scale = np.maximum(np.abs(jac_plain).max(axis=1, keepdims=True), 1.0)
    assert np.max(np.abs(jac_local - jac_plain) / scale) < 1e-9
    assert np.max(np.abs(jac_plain[:, 1:])) > 1.0  # the check has something to compare

    def energy(x, local):
        return cycle(x, local)[3]

    g_plain, g_local = (np.asarray(jax.jit(jax.grad(lambda x, b=b: energy(x, b)))(x)) for b in (False, True))
    np.testing.assert_allclose(g_local, g_plain, rtol=1e-9, atol=1e-9 * np.abs(g_plain).max())
