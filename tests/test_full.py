"""Full-order (10-state) simulation (full.py) against the reduced solution it is built on.

Started exactly on the nominal orbit, the full model under the nominal open-loop torques, or under
constraint-enforcing control, moves on the constraint, so θ(t) must follow the reduced solution.
Both simulations use the same `SimConfig.thesis()` (rtol = atol = 1e-10), and their phase grids are
both `linspace(0, duration, grid)`, so they can be compared sample by sample.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from semiquad_jax import model
from semiquad_jax.full import (
    ConstraintPD,
    NominalTorque,
    contact_report,
    nominal_start,
    perturb_state,
    simulate_full,
)
from semiquad_jax.gait import PhaseCurve
from semiquad_jax.hybrid import SimConfig, Status, simulate_reduced
from semiquad_jax.params import RobotParams
from semiquad_jax.reduced import constraint_torques

PARAMS = RobotParams()
SHARED_GAIT = "2_velocity_small"
CONFIG = SimConfig.thesis(rtol=1e-10, atol=1e-10)
FOLLOW = 1e-6  # agreement of θ [rad] and phase times [s] between full and reduced runs


def to_numpy(tree):
    return jax.tree_util.tree_map(np.asarray, jax.block_until_ready(tree))


@pytest.fixture(scope="module")
def reduced_solution(thesis_gaits):
    sol = simulate_reduced(thesis_gaits[SHARED_GAIT], config=CONFIG)
    assert int(sol.status) == Status.OK
    return sol


@pytest.fixture(scope="module")
def open_loop(reduced_solution):
    return to_numpy(
        simulate_full(reduced_solution, nominal_start(reduced_solution), NominalTorque(), config=CONFIG)
    )


@pytest.fixture(scope="module")
def closed_loop(reduced_solution):
    return to_numpy(
        simulate_full(reduced_solution, nominal_start(reduced_solution), ConstraintPD(), config=CONFIG)
    )


def constraint_error(reduced_solution, full, k):
    """max |q_{2..5} − Φ_k(θ)| over the samples of phase k of a full run."""
    ph = reduced_solution.phases
    curve = PhaseCurve(ph.points[k], ph.theta_a[k], ph.theta_b[k])
    x = jnp.asarray(full.x_grid[k])
    phi = jax.vmap(lambda th: curve(th)[0])(x[:, 0])
    return float(jnp.max(jnp.abs(x[:, 1:5] - phi)))


def test_nominal_start_is_on_the_orbit(reduced_solution):
    x0 = np.asarray(nominal_start(reduced_solution))
    gait_points = np.asarray(reduced_solution.phases.points[0])
    assert x0[0] == pytest.approx(float(reduced_solution.theta0), abs=0)
    np.testing.assert_allclose(x0[1:5], gait_points[:, 0], atol=1e-15)
    assert abs(float(model.swing_foot_height(PARAMS, jnp.asarray(x0[:5])))) < 1e-14  # double support
    assert x0[5] == pytest.approx(float(reduced_solution.thetadot0), abs=0)


def test_open_loop_follows_reduced_solution_through_phase_one(reduced_solution, open_loop):
    ph = to_numpy(reduced_solution.phases)
    assert int(open_loop.phase_status[0]) == Status.OK
    assert abs(float(open_loop.duration[0]) - float(ph.duration[0])) < FOLLOW
    assert abs(float(open_loop.x_end[0, 0]) - float(ph.theta_end[0])) < FOLLOW
    assert abs(float(open_loop.x_end[0, 5])) < 1e-9  # phase 1 ended at rest
    assert open_loop.x_grid.shape[1] == ph.theta_grid.shape[1]
    np.testing.assert_allclose(open_loop.t_grid[0], ph.t_grid[0], rtol=0, atol=FOLLOW)
    np.testing.assert_allclose(open_loop.x_grid[0, :, 0], ph.theta_grid[0], rtol=0, atol=FOLLOW)
    np.testing.assert_allclose(open_loop.x_grid[0, :, 5], ph.thetadot_grid[0], rtol=0, atol=FOLLOW)
    assert constraint_error(reduced_solution, open_loop, 0) < FOLLOW


def test_open_loop_torques_are_the_nominal_ones(reduced_solution, open_loop):
    ph = reduced_solution.phases
    curve = ph.curve(0)
    expected = jax.jit(jax.vmap(lambda th, thd: constraint_torques(PARAMS, curve, th, thd)[0]))(
        ph.theta_grid[0], ph.thetadot_grid[0]
    )
    np.testing.assert_allclose(open_loop.u_grid[0], expected, rtol=0, atol=1e-6)
    assert np.max(np.abs(open_loop.u_grid[0])) > 1.0


def test_constraint_pd_completes_the_thesis_cycle(reduced_solution, closed_loop):
    ph = to_numpy(reduced_solution.phases)
    assert int(closed_loop.status) == Status.OK
    assert int(closed_loop.failed_phase) == 0
    assert int(closed_loop.cycles_completed) >= 1
    np.testing.assert_array_equal(closed_loop.phase_status, np.zeros(4))
    np.testing.assert_allclose(closed_loop.x_end[:, 0], ph.theta_end, rtol=0, atol=FOLLOW)
    np.testing.assert_allclose(closed_loop.duration, ph.duration, rtol=0, atol=FOLLOW)
    np.testing.assert_allclose(np.sum(closed_loop.duration), np.sum(ph.duration), rtol=0, atol=4 * FOLLOW)
    for k in range(4):
        assert constraint_error(reduced_solution, closed_loop, k) < FOLLOW, k
        np.testing.assert_allclose(closed_loop.x_grid[k, :, 0], ph.theta_grid[k], rtol=0, atol=FOLLOW)
    # the next phase starts where the previous one ended, in the relabelled coordinates after impacts
    np.testing.assert_allclose(closed_loop.x_start[[1, 3]], closed_loop.x_end[[0, 2]], atol=0)
    np.testing.assert_allclose(closed_loop.x_start[2, 0], ph.theta_start[2], atol=FOLLOW)
    assert np.max(closed_loop.max_abs_torque) <= PARAMS.torque_limit


def test_simulate_full_rejects_bad_arguments(reduced_solution):
    x0 = nominal_start(reduced_solution)
    with pytest.raises(ValueError, match="`cycles`"):
        simulate_full(reduced_solution, x0, cycles=0, config=CONFIG)
    with pytest.raises(ValueError, match="`floor`"):
        simulate_full(reduced_solution, x0, cycles=1, floor=np.zeros((2, 4)), config=CONFIG)
    with pytest.raises(ValueError, match="elbow"):
        perturb_state(x0, {"elbow": 0.1})
    moved = perturb_state(x0, {"thetadot": 0.05, "q2": -0.01})
    np.testing.assert_allclose(np.asarray(moved - x0), [0, -0.01, 0, 0, 0, 0.05, 0, 0, 0, 0], atol=1e-15)


@pytest.mark.slow  # two full-model simulations with contact, ~27 s cold
def test_lift_off_contact_catches_a_foot_moving_into_the_floor():
    """Rigid mode, the bundled gait with θ̇0 − 0.1 rad/s: the lifting foot starts moving down at
    ≈ −4 cm/s.  With `lift_off_contact` the floor stops it at the start (the logged phase-1 start
    is the initial state after the impulse of impact.lift_off_contact, foot at rest vertically),
    and phase 1 then completes under constraint PD."""
    from pathlib import Path

    from semiquad_jax.gait import load_gait
    from semiquad_jax.impact import lift_off_contact

    gait = load_gait(Path(__file__).resolve().parents[1] / "semiquad_jax" / "data" / "rigid_medium_deg3.json")
    config = SimConfig.for_impact("rigid", grid=4)
    sol = simulate_reduced(gait, config=config)
    x0 = perturb_state(nominal_start(sol), {"thetadot": -0.1})
    assert float(model.swing_foot_velocity(PARAMS, x0[:5], x0[5:])[1]) < -0.03
    res = to_numpy(simulate_full(sol, x0, ConstraintPD(), config=config, lift_off_contact=True))
    qd, impulse, acts = lift_off_contact(PARAMS, x0[:5], x0[5:])
    assert bool(acts) and float(impulse[1]) > 0
    np.testing.assert_allclose(res.x_start[0], np.concatenate([x0[:5], qd]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.contact_impulses[0], impulse, rtol=1e-10, atol=1e-14)
    assert abs(float(model.swing_foot_velocity(PARAMS, res.x_start[0][:5], res.x_start[0][5:])[1])) < 1e-12
    assert res.phase_status[0] == Status.OK


@pytest.mark.slow  # two full-model configurations compiled: ~30 s cold
def test_a_designed_gait_whose_lifting_foot_sinks_is_reported_so():
    """A designed rigid gait (degree 3, small step) whose trailing foot leaves the closing impact
    at −3.7 mm/s — a property of the thesis's configurations, where lift-off would need an
    impulse far outside the friction cone: on its constraint the lifting foot sinks below the
    floor right after the start of phase 1.  The single-foot full model says so
    (FOOT_THROUGH_FLOOR in phase 1, not a solver failure); with the complementary lift-off contact
    the floor holds the foot and two cycles complete, near the reduced orbit."""
    from pathlib import Path

    from semiquad_jax.gait import load_gait

    gait = load_gait(Path(__file__).resolve().parent / "data" / "rigid_small_deg3_sinking_foot.json")
    config = SimConfig.for_impact("rigid", rtol=1e-12, atol=1e-12, grid=4)
    sol = simulate_reduced(gait, config=config)
    assert int(sol.status) == Status.OK
    assert float(sol.trailing_foot_velocity[1, 1]) < -1e-3
    x0 = nominal_start(sol)
    plain = simulate_full(sol, x0, ConstraintPD(), config=config, cycles=2, lift_off_contact=False)
    assert int(plain.status) == Status.FOOT_THROUGH_FLOOR and int(plain.failed_phase) == 1
    held = simulate_full(sol, x0, ConstraintPD(), config=config, cycles=2)  # the floor: the default
    assert int(held.status) == Status.OK and int(held.cycles_completed) == 2
    assert float(np.linalg.norm(np.asarray(held.x_final) - np.asarray(x0))) < 0.1
    report = contact_report(held)
    assert report["count"] > 0 and report["max_impulse"] > 0
    assert all((p - 1) % 4 in (0, 2) for p in report["phases"])  # only at the start of lift phases


def test_lift_off_contact_counts_on_the_bundled_gait():
    """The bundled gait's trailing foot leaves the closing impact moving into the floor
    (trailing_foot_vy < 0): on the nominal orbit the floor holds it once per cycle, at the start of
    phase 1 (the default full model); turned off, the count is zero by definition."""
    from pathlib import Path

    from semiquad_jax.gait import load_gait

    gait = load_gait(Path(__file__).resolve().parents[1] / "semiquad_jax" / "data" / "rigid_medium_deg3.json")
    config = SimConfig.for_impact("rigid", grid=4)
    sol = simulate_reduced(gait, config=config)
    vy = np.asarray(sol.trailing_foot_velocity[:, 1])
    assert vy[1] < 0  # after the closing (hind-foot) impact
    res = simulate_full(sol, nominal_start(sol), ConstraintPD(), config=config, cycles=2)
    report = contact_report(res)
    assert int(res.status) == Status.OK
    expected = [p for c in range(2) for k, v in ((1, vy[1]), (3, vy[0])) if v < 0 for p in [4 * c + k]]
    # Phase 1 of cycle 1 starts from the nominal state, i.e. just after the closing impact.
    assert report["phases"] == sorted(expected) and report["count"] == len(expected) > 0
    assert report["per_cycle"] == [len(expected) // 2] * 2


def test_no_lift_off_contact_where_the_trailing_foot_lifts_off(reduced_solution, closed_loop):
    """Thesis mode (2_velocity_small): the trailing foot leaves both impacts upwards, so on the
    nominal orbit the floor never has to act: zero contacts with the (default) contact on."""
    assert np.all(np.asarray(reduced_solution.trailing_foot_velocity[:, 1]) > 0)
    for k in (0, 2):  # the lifting foot at the start of the full model's lift phases
        x = closed_loop.x_start[k]
        assert float(model.swing_foot_velocity(PARAMS, x[:5], x[5:])[1]) >= 0
    report = contact_report(closed_loop)
    assert report == {
        "count": 0,
        "per_cycle": [0],
        "phases": [],
        "max_impulse": 0.0,
        "max_normal_impulse": 0.0,
    }
