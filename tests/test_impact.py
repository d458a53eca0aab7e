"""Impact maps and relabelling (impact.py): conservation laws of an inelastic no-slip impact.

Frames: `rigid_impact` works in the unpinned chain, the old stance foot (the base) at the origin of
the pre-impact coordinates and free to move with `trailing_foot_velocity` afterwards.  The landing
(swing) foot's velocity is then v_base + J_swing q̇⁺, the velocity of every link centre is
v_base + J_ci q̇⁺, and the only external impulse is the one on the landing foot.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from semiquad_jax import model
from semiquad_jax.gait import double_support_angle
from semiquad_jax.impact import (
    impact_map,
    lift_off_contact,
    relabel,
    relabel_matrix,
    rigid_impact,
    thesis_impact,
)
from semiquad_jax.params import RobotParams

PARAMS = RobotParams()
DS_JOINTS = np.array([-1.3, -0.9, -0.9, -1.3])


def pre_impact_states(seed: int, n: int = 24):
    """Random double-support configurations (swing foot on the floor) with random rates."""
    rng = np.random.default_rng(seed)
    joints = DS_JOINTS + rng.normal(scale=0.4, size=(n, 4))
    # half of them mirrored, like the hind-foot impact configurations
    joints[n // 2 :] = -joints[n // 2 :]
    theta = np.asarray(jax.vmap(lambda j: double_support_angle(PARAMS, j))(jnp.asarray(joints)))
    q = np.concatenate([theta[:, None], joints], axis=1)
    qdot = rng.normal(scale=2.0, size=(n, 5))
    return jnp.asarray(q), jnp.asarray(qdot)


def com_velocity(q, qdot, base_velocity):
    return jax.jvp(lambda x: model.com_position(PARAMS, x), (q,), (qdot,))[1] + base_velocity


def unpinned_kinetic_energy(q, qdot, base_velocity):
    return model.kinetic_energy(PARAMS, q, qdot, base_velocity=base_velocity)


@pytest.fixture(scope="module")
def rigid_cases():
    q, qdot = pre_impact_states(11)
    hit = jax.jit(jax.vmap(lambda a, b: rigid_impact(PARAMS, a, b)))(q, qdot)
    return q, qdot, hit


def test_pre_impact_states_are_in_double_support(rigid_cases):
    q, _, _ = rigid_cases
    heights = jax.vmap(lambda x: model.swing_foot_height(PARAMS, x))(q)
    np.testing.assert_allclose(heights, 0.0, atol=1e-14)


def test_rigid_impact_does_not_add_kinetic_energy(rigid_cases):
    q, qdot, hit = rigid_cases
    before = np.asarray(jax.vmap(lambda a, b: model.kinetic_energy(PARAMS, a, b))(q, qdot))
    after = np.asarray(jax.vmap(unpinned_kinetic_energy)(q, hit.qdot, hit.trailing_foot_velocity))
    assert np.all(after <= before * (1 + 1e-12)), after - before
    # Carnot: the loss is the kinetic energy of the velocity jump (the impulse does no work on q̇⁺)
    jump = jax.vmap(unpinned_kinetic_energy)(q, qdot - hit.qdot, -hit.trailing_foot_velocity)
    np.testing.assert_allclose(before - after, jump, rtol=1e-10, atol=1e-12)
    assert np.min(before - after) > 0  # random impacts lose energy


def test_rigid_impact_stops_the_landing_foot(rigid_cases):
    q, _, hit = rigid_cases
    landing = (
        jax.vmap(lambda a, b: model.swing_foot_velocity(PARAMS, a, b))(q, hit.qdot)
        + hit.trailing_foot_velocity
    )
    scale = np.max(np.abs(np.asarray(hit.qdot)))
    np.testing.assert_allclose(landing, 0.0, atol=1e-13 * scale)


def test_rigid_impact_conserves_angular_momentum_about_landing_point(rigid_cases):
    q, qdot, hit = rigid_cases

    def momenta(q_, qd_, qd_plus, v_base):
        point = model.swing_foot(PARAMS, q_)
        before = model.angular_momentum(PARAMS, q_, qd_, point)
        after = model.angular_momentum(PARAMS, q_, qd_plus, point, base_velocity=v_base)
        return before, after

    before, after = jax.vmap(momenta)(q, qdot, hit.qdot, hit.trailing_foot_velocity)
    np.testing.assert_allclose(after, before, rtol=1e-11, atol=1e-12)


def test_rigid_impact_momentum_jump_equals_impulse(rigid_cases):
    """The landing-foot impulse (tangential, normal) is the only external impulse: Δp = F."""
    q, qdot, hit = rigid_cases
    v_minus = jax.vmap(lambda a, b: com_velocity(a, b, jnp.zeros(2)))(q, qdot)
    v_plus = jax.vmap(com_velocity)(q, hit.qdot, hit.trailing_foot_velocity)
    np.testing.assert_allclose(PARAMS.total_mass * (v_plus - v_minus), hit.impulse, rtol=1e-10, atol=1e-11)


def test_rigid_impact_with_rotor_inertia_still_conserves():
    heavy = RobotParams(rotor_inertia=2e-5, gear_ratio=30.0)
    q, qdot = pre_impact_states(12, 6)

    def one(q_, qd_):
        hit = rigid_impact(heavy, q_, qd_)
        landing = model.swing_foot_velocity(heavy, q_, hit.qdot) + hit.trailing_foot_velocity
        before = model.kinetic_energy(heavy, q_, qd_)
        after = model.kinetic_energy(heavy, q_, hit.qdot, base_velocity=hit.trailing_foot_velocity)
        return landing, before, after

    landing, before, after = jax.jit(jax.vmap(one))(q, qdot)
    np.testing.assert_allclose(landing, 0.0, atol=1e-12)
    assert np.all(np.asarray(after) <= np.asarray(before))


def test_thesis_impact_leaves_rates_unchanged():
    q, qdot = pre_impact_states(13, 8)
    for qk, qdk in zip(q, qdot, strict=True):
        hit = thesis_impact(PARAMS, qk, qdk)
        np.testing.assert_array_equal(hit.qdot, qdk)
        np.testing.assert_array_equal(hit.impulse, jnp.zeros(2))
        # its trailing-foot velocity is the one that keeps the landing foot at rest
        landing = model.swing_foot_velocity(PARAMS, qk, hit.qdot) + hit.trailing_foot_velocity
        np.testing.assert_allclose(landing, 0.0, atol=1e-15)


def test_impact_map_selects_and_validates():
    assert impact_map("rigid") is rigid_impact
    assert impact_map("thesis") is thesis_impact
    with pytest.raises(ValueError, match="`impact`"):
        impact_map("elastic")


@pytest.mark.parametrize("first", [1, -1])
def test_relabel_twice_returns_the_state(first):
    rng = np.random.default_rng(14)
    for _ in range(8):
        q = jnp.asarray(rng.uniform(-np.pi, np.pi, 5))
        qdot = jnp.asarray(rng.normal(size=5))
        q1, qd1 = relabel(q, qdot, first)
        q2, qd2 = relabel(q1, qd1, -first)
        np.testing.assert_allclose(q2, q, rtol=0, atol=1e-14)
        np.testing.assert_allclose(qd2, qdot, rtol=0, atol=1e-14)
        # and relabelling really changes the state
        assert np.max(np.abs(np.asarray(q1 - q))) > 1e-3
    r = np.asarray(relabel_matrix())
    np.testing.assert_allclose(r @ r, np.eye(5), atol=0)


@pytest.mark.parametrize("sign", [1, -1])
def test_relabel_swaps_the_feet(sign):
    """The old stance foot, seen from the new stance foot, is where the old swing foot was, mirrored."""
    rng = np.random.default_rng(15)
    for _ in range(8):
        q = jnp.asarray(rng.uniform(-np.pi, np.pi, 5))
        qdot = jnp.asarray(rng.normal(size=5))
        q_new, qdot_new = relabel(q, qdot, sign)
        np.testing.assert_allclose(model.swing_foot(PARAMS, q_new), -model.swing_foot(PARAMS, q), atol=1e-14)
        np.testing.assert_allclose(
            model.swing_foot_velocity(PARAMS, q_new, qdot_new),
            -model.swing_foot_velocity(PARAMS, q, qdot),
            atol=1e-13,
        )


@pytest.mark.parametrize("sign", [1, -1])
def test_relabel_preserves_double_support(sign):
    q, _ = pre_impact_states(16, 8)
    for qk in q:
        q_new, _ = relabel(qk, jnp.zeros(5), sign)
        assert abs(float(model.swing_foot_height(PARAMS, q_new))) < 1e-14
        # the same configuration seen from the other foot has the same potential energy (symmetric robot)
        assert float(model.potential_energy(PARAMS, q_new)) == pytest.approx(
            float(model.potential_energy(PARAMS, qk)), abs=1e-12
        )
    # the check configuration of docs/model.md §2 maps onto its mirror image, hind-impact configuration
    q_ds = jnp.array([2.2, *DS_JOINTS])
    q_new, _ = relabel(q_ds, jnp.zeros(5), sign)
    np.testing.assert_allclose(q_new[1:], -DS_JOINTS, atol=1e-15)


def test_relabelled_post_impact_state_is_the_same_motion(rigid_cases):
    """After a rigid impact, the relabelled rates with the landing foot pinned describe the same motion
    as the unpinned post-impact state: same kinetic energy, same angular momentum about the new stance foot."""
    q, _, hit = rigid_cases
    for k in range(q.shape[0]):
        qk, qd_plus, v_base = q[k], hit.qdot[k], hit.trailing_foot_velocity[k]
        sign = 1.0 if k < q.shape[0] // 2 else -1.0
        q_new, qd_new = relabel(qk, qd_plus, sign)
        t_unpinned = model.kinetic_energy(PARAMS, qk, qd_plus, base_velocity=v_base)
        t_pinned = model.kinetic_energy(PARAMS, q_new, qd_new)
        assert float(t_pinned) == pytest.approx(float(t_unpinned), rel=1e-11, abs=1e-13)
        l_unpinned = model.angular_momentum(
            PARAMS, qk, qd_plus, model.swing_foot(PARAMS, qk), base_velocity=v_base
        )
        l_pinned = model.angular_momentum(PARAMS, q_new, qd_new, jnp.zeros(2))
        assert float(l_pinned) == pytest.approx(float(l_unpinned), rel=1e-11, abs=1e-13)


def test_lift_off_contact_stops_a_foot_moving_into_the_floor():
    """A lifting foot moving down is stopped by an inelastic impulse at it: afterwards its normal
    velocity is zero (and, where the no-slip impulse lies in the friction cone, its tangential
    one too), the floor pushes (normal impulse > 0, inside the cone), the generalised impulse is
    Jᵀ I, and the kinetic energy lost is that of the velocity jump (Carnot); a foot moving up is
    left alone."""
    q, qdot = pre_impact_states(5, n=16)
    qd_plus, impulse, acts = jax.vmap(lambda a, b: lift_off_contact(PARAMS, a, b))(q, qdot)
    v_before = np.asarray(jax.vmap(lambda a, b: model.swing_foot_velocity(PARAMS, a, b))(q, qdot))
    v_after = np.asarray(jax.vmap(lambda a, b: model.swing_foot_velocity(PARAMS, a, b))(q, qd_plus))
    acts = np.asarray(acts)
    assert acts.any() and (~acts).any()
    np.testing.assert_array_equal(acts, v_before[:, 1] < 0)
    np.testing.assert_allclose(v_after[acts, 1], 0.0, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(qd_plus)[~acts], np.asarray(qdot)[~acts])
    imp = np.asarray(impulse)
    assert np.all(imp[acts, 1] > 0) and np.all(np.abs(imp[acts, 0]) <= PARAMS.friction * imp[acts, 1])
    assert np.all(imp[~acts] == 0)
    sticking = acts & (imp[:, 0] != 0)
    assert sticking.any() and (acts & ~sticking).any()  # both cases occur among these states
    np.testing.assert_allclose(v_after[sticking], 0.0, atol=1e-12)
    for i in np.flatnonzero(acts):
        m = model.mass_matrix(PARAMS, q[i])
        jac = jax.jacfwd(lambda x: model.swing_foot(PARAMS, x))(q[i])
        np.testing.assert_allclose(m @ (qd_plus[i] - qdot[i]), jac.T @ impulse[i], rtol=1e-10, atol=1e-10)

        def t(v, qi=q[i]):
            return float(model.kinetic_energy(PARAMS, qi, v))

        np.testing.assert_allclose(t(qdot[i]) - t(qd_plus[i]), t(qdot[i] - qd_plus[i]), rtol=1e-9)
