"""Physics of the single-support Lagrangian model (model.py): invariants, not stored numbers."""

from __future__ import annotations

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from semiquad_jax import model
from semiquad_jax.full import full_dynamics
from semiquad_jax.gait import double_support_angle
from semiquad_jax.params import RobotParams

PARAMS = RobotParams()
N_STATES = 16
# The double-support check configuration of docs/model.md §2.
DS_JOINTS = np.array([-1.3, -0.9, -0.9, -1.3])
DS_THETA = 2.2


def random_states(seed: int, n: int = N_STATES):
    """Random configurations over the whole circle and rates of a few rad/s."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-np.pi, np.pi, size=(n, 5))
    qdot = rng.normal(scale=3.0, size=(n, 5))
    u = rng.normal(scale=10.0, size=(n, 4))
    return jnp.asarray(q), jnp.asarray(qdot), jnp.asarray(u)


mass_matrix = jax.jit(jax.vmap(lambda q: model.mass_matrix(PARAMS, q)))
coriolis = jax.jit(jax.vmap(lambda q, qd: model.coriolis_matrix(PARAMS, q, qd)))
bias = jax.jit(jax.vmap(lambda q, qd: model.bias_forces(PARAMS, q, qd)))
mass_rate = jax.jit(jax.vmap(lambda q, qd: jax.jvp(lambda x: model.mass_matrix(PARAMS, x), (q,), (qd,))[1]))


def test_float64_is_enabled():
    assert jnp.zeros(1).dtype == jnp.float64
    assert model.mass_matrix(PARAMS, jnp.zeros(5)).dtype == jnp.float64


def test_total_mass_and_leg_length():
    assert PARAMS.total_mass == pytest.approx(13.838, abs=1e-12)
    assert PARAMS.leg_length == pytest.approx(0.30, abs=1e-15)


def test_mass_matrix_symmetric_positive_definite():
    q, qdot, _ = random_states(1)
    m = np.asarray(mass_matrix(q))
    for mk in m:
        np.testing.assert_allclose(mk, mk.T, rtol=0, atol=1e-14 * np.max(np.abs(mk)))
        eig = np.linalg.eigvalsh(mk)
        assert eig[0] > 1e-6 * eig[-1], eig
    # M is the Hessian of T in q̇: T = ½ q̇ᵀ M q̇ exactly (T is quadratic in the rates).
    kinetic = jax.vmap(lambda q_, qd_: model.kinetic_energy(PARAMS, q_, qd_))(q, qdot)
    quadratic = 0.5 * np.einsum("ni,nij,nj->n", np.asarray(qdot), m, np.asarray(qdot))
    np.testing.assert_allclose(kinetic, quadratic, rtol=1e-13)


def test_mass_matrix_stance_row_independent_of_rotor_inertia():
    """docs/model.md §2: rotor inertia acts on the relative joint rates q̇2..5 only, not on row 1."""
    q, _, _ = random_states(2, 4)
    heavy = RobotParams(rotor_inertia=1e-4, gear_ratio=50.0)
    for qk in q:
        m0 = model.mass_matrix(PARAMS, qk)
        m1 = model.mass_matrix(heavy, qk)
        np.testing.assert_allclose(m1[0], m0[0], rtol=0, atol=1e-15)
        np.testing.assert_allclose(m1[1:, 1:] - m0[1:, 1:], 50.0 * 1e-4 * np.eye(4), rtol=0, atol=1e-14)


@pytest.mark.parametrize(
    "params", [PARAMS, RobotParams(rotor_inertia=3e-5, gear_ratio=40.0)], ids=["table1", "with_rotor"]
)
def test_dynamics_terms_match_the_lagrangian_reference_forms(params):
    """The Jacobian hot path (dynamics_terms) equals the Hessian / Euler-Lagrange forms of one Lagrangian."""
    q, qdot, _ = random_states(8, 8)

    def both(q_, qd_):
        mass, bias_, grav = model.dynamics_terms(params, q_, qd_)
        return (
            (mass, bias_, grav),
            (
                model.mass_matrix_hessian(params, q_),
                model.bias_forces_lagrangian(params, q_, qd_),
                jax.grad(lambda x: model.potential_energy(params, x))(q_),
            ),
        )

    fast, reference = jax.jit(jax.vmap(both))(q, qdot)
    for a, b in zip(fast, reference, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.max(np.abs(np.asarray(b))))
    np.testing.assert_allclose(
        jax.vmap(lambda x: model.mass_matrix(params, x))(q), reference[0], rtol=1e-12, atol=1e-14
    )
    np.testing.assert_allclose(
        jax.vmap(lambda x: model.gravity_vector(params, x))(q), reference[2], rtol=1e-12, atol=1e-12
    )


def test_mdot_minus_two_c_is_skew_symmetric():
    q, qdot, _ = random_states(3)
    n = np.asarray(mass_rate(q, qdot)) - 2.0 * np.asarray(coriolis(q, qdot))
    scale = np.max(np.abs(np.asarray(mass_rate(q, qdot))))
    np.testing.assert_allclose(n + np.swapaxes(n, 1, 2), 0.0, atol=1e-13 * scale)
    # and the Coriolis matrix is not trivially zero
    assert np.max(np.abs(np.asarray(coriolis(q, qdot)))) > 1e-2


def test_bias_forces_equal_coriolis_matrix_times_rates():
    q, qdot, _ = random_states(4)
    c = np.asarray(coriolis(q, qdot))
    h = np.asarray(bias(q, qdot))
    np.testing.assert_allclose(h, np.einsum("nij,nj->ni", c, np.asarray(qdot)), rtol=1e-12, atol=1e-12)


def test_power_balance_with_torques():
    """d/dt (T + V) = u · q̇_{2..5} along q̈ = forward_dynamics(q, q̇, u): the model is one Lagrangian."""
    q, qdot, u = random_states(5)

    def energy_rate(q_, qd_, u_):
        qdd = model.forward_dynamics(PARAMS, q_, qd_, u_)
        return jax.jvp(lambda a, b: model.total_energy(PARAMS, a, b), (q_, qd_), (qd_, qdd))[1]

    rate = jax.vmap(energy_rate)(q, qdot, u)
    power = jnp.sum(u * qdot[:, 1:], axis=1)
    np.testing.assert_allclose(rate, power, rtol=1e-10, atol=1e-10)


def test_angular_momentum_about_stance_foot_changes_by_gravity_only():
    """The joint torques are internal and the ankle is passive: dL/dt = −m g x_com about the foot."""
    q, qdot, u = random_states(6)
    origin = jnp.zeros(2)

    def rate_and_torque(q_, qd_, u_):
        qdd = model.forward_dynamics(PARAMS, q_, qd_, u_)
        rate = jax.jvp(lambda a, b: model.angular_momentum(PARAMS, a, b, origin), (q_, qd_), (qd_, qdd))[1]
        return rate, -jnp.sum(PARAMS.mass) * PARAMS.gravity * model.com_position(PARAMS, q_)[0]

    rate, torque = jax.vmap(rate_and_torque)(q, qdot, u)
    np.testing.assert_allclose(rate, torque, rtol=1e-10, atol=1e-10)


def test_double_support_configuration():
    """docs/model.md §2: q2..5 = [−1.3, −0.9, −0.9, −1.3] is symmetric double support at θ = 2.2."""
    q = jnp.concatenate([jnp.array([DS_THETA]), jnp.asarray(DS_JOINTS)])
    assert abs(float(model.swing_foot_height(PARAMS, q))) < 1e-14
    assert float(double_support_angle(PARAMS, jnp.asarray(DS_JOINTS))) == pytest.approx(DS_THETA, abs=1e-13)
    # symmetric: the body (link 3) is level
    assert float(model.absolute_angles(q)[2]) == pytest.approx(0.0, abs=1e-15)
    joints = model.joint_positions(PARAMS, q)
    np.testing.assert_allclose(joints[-1], model.swing_foot(PARAMS, q), atol=1e-15)


def test_double_support_angle_puts_swing_foot_on_floor():
    rng = np.random.default_rng(7)
    joints = jnp.asarray(DS_JOINTS + rng.normal(scale=0.3, size=(32, 4)))
    theta = jax.vmap(lambda j: double_support_angle(PARAMS, j))(joints)
    assert np.all((np.asarray(theta) >= 0) & (np.asarray(theta) < np.pi))
    heights = jax.vmap(lambda th, j: model.swing_foot_height(PARAMS, jnp.concatenate([th[None], j])))(
        theta, joints
    )
    np.testing.assert_allclose(heights, 0.0, atol=1e-14)


@pytest.mark.parametrize("solver", [diffrax.Dopri8(), diffrax.Tsit5()], ids=["Dopri8", "Tsit5"])
def test_passive_full_model_conserves_energy(solver):
    """With u = 0 the pinned chain is conservative: |E(t) − E(0)| < 1e-8 J over 1 s."""
    q0 = jnp.concatenate([jnp.array([DS_THETA]), jnp.asarray(DS_JOINTS)])
    qdot0 = jnp.array([1.0, -2.0, 1.0, 0.5, 3.0])
    x0 = jnp.concatenate([q0, qdot0])
    ts = jnp.linspace(0.0, 1.0, 101)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(lambda t, x, args: full_dynamics(PARAMS, x, jnp.zeros(4))),
        solver,
        t0=0.0,
        t1=1.0,
        dt0=None,
        y0=x0,
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.PIDController(rtol=1e-12, atol=1e-12),
        max_steps=100_000,
    )
    assert sol.result == diffrax.RESULTS.successful
    energy = np.asarray(jax.vmap(lambda x: model.total_energy(PARAMS, x[:5], x[5:]))(sol.ys))
    assert np.max(np.abs(energy - energy[0])) < 1e-8
    # the motion is not trivial: the chain moves a lot and exchanges kinetic and potential energy
    kinetic = np.asarray(jax.vmap(lambda x: model.kinetic_energy(PARAMS, x[:5], x[5:]))(sol.ys))
    assert np.ptp(kinetic) > 1.0
