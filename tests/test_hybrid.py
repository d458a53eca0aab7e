"""Reduced dynamics (reduced.py) and the four-phase hybrid simulation (hybrid.py).

* the integral of motion vanishes along the simulated reduced motion, and the constraint torques
  reproduce the reduced motion in the full model;
* thesis mode reproduces the published cycle times; rigid mode fails them with a reported phase;
* gradients through the event times agree with finite differences;
* a batch of gaits runs under `vmap` with per-member statuses, and compiles once.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from semiquad_jax import model, reduced
from semiquad_jax.gait import PhaseCurve
from semiquad_jax.hybrid import SimConfig, Status, simulate_reduced, status_message
from semiquad_jax.params import RobotParams

PARAMS = RobotParams()
# The small-step degree-2 gait: the fastest cycle of the five, used where one gait is enough.
SHARED_GAIT = "2_velocity_small"
T_TOT_REL = 0.02  # published cycle times are matched to 2% (thesis_gaits.json notes)
THETADOT_PERIODICITY = 0.04  # |Δθ̇| per cycle of the published (rounded) gaits [rad/s]


def to_numpy(tree):
    return jax.tree_util.tree_map(np.asarray, jax.block_until_ready(tree))


def non_finite_leaves(tree) -> list[str]:
    """Names of the leaves that hold a NaN or an infinity."""
    return [
        jax.tree_util.keystr(path)
        for path, leaf in jax.tree_util.tree_leaves_with_path(tree)
        if not np.all(np.isfinite(np.asarray(leaf, dtype=float)))
    ]


@pytest.fixture(scope="module")
def thesis_solutions(thesis_gaits):
    return {
        name: to_numpy(simulate_reduced(g, config=SimConfig.thesis())) for name, g in thesis_gaits.items()
    }


@pytest.fixture(scope="module")
def rigid_solutions(thesis_gaits):
    return {name: to_numpy(simulate_reduced(g, config=SimConfig())) for name, g in thesis_gaits.items()}


# ------------------------------------------------------------------------------ reduced dynamics


@pytest.fixture(scope="module")
def tight_solution(thesis_gaits):
    """One thesis-mode cycle at rtol = atol = 1e-12 with its dense grid."""
    return simulate_reduced(thesis_gaits[SHARED_GAIT], config=SimConfig.thesis(rtol=1e-12, atol=1e-12))


_integral_on_grid = jax.jit(jax.vmap(reduced.integral_of_motion, in_axes=(None, None, None, None, 0, 0)))


def test_integral_of_motion_vanishes_along_reduced_solution(tight_solution):
    sol = tight_solution
    assert int(sol.status) == Status.OK
    ph = sol.phases
    for k in range(4):
        thetadot = ph.thetadot_grid[k]
        assert np.ptp(np.asarray(ph.theta_grid[k])) > 0.05  # a real phase, not a dummy
        residual = _integral_on_grid(
            PARAMS, ph.curve(k), ph.theta_start[k], ph.thetadot_start[k], ph.theta_grid[k], thetadot
        )
        assert float(jnp.max(jnp.abs(residual))) < 1e-8, (k, np.asarray(residual))
        # θ̇² itself is O(10): the check is not vacuous
        assert float(jnp.max(thetadot**2)) > 1.0


def test_speed_profile_predicts_the_stops(tight_solution):
    """The quadrature of the integral of motion finds θ̇ = 0 where the event-based simulation stopped."""
    ph = tight_solution.phases
    for k in (0, 2):
        # I(θ*, 0) = −Y(θ*): the quadrature's θ̇² at the simulated stop
        y_end = -_integral_on_grid(
            PARAMS,
            ph.curve(k),
            ph.theta_start[k],
            ph.thetadot_start[k],
            ph.theta_grid[k],
            0.0 * ph.theta_grid[k],
        )[-1]
        assert float(ph.theta_grid[k][-1]) == float(ph.theta_end[k])
        assert abs(float(y_end)) < 1e-8
        assert abs(float(ph.thetadot_end[k])) < 1e-9


def test_constraint_torques_reproduce_the_reduced_motion(thesis_gaits):
    """u from eq. 35 makes the passive row vanish, and the full model driven by u follows q̄′θ̈ + q̄″θ̇²."""
    rng = np.random.default_rng(21)
    gait = thesis_gaits[SHARED_GAIT]

    @jax.jit
    @jax.vmap
    def check(points, theta, thetadot):
        curve = PhaseCurve(points, jnp.asarray(1.2), jnp.asarray(2.4))
        thetaddot = reduced.theta_acceleration(PARAMS, curve, theta, thetadot)
        u, passive = reduced.constraint_torques(PARAMS, curve, theta, thetadot)
        _, _, gamma = reduced.alpha_beta_gamma(PARAMS, curve, theta)
        q, qdot, qddot = reduced.joint_state(curve, theta, thetadot, thetaddot)
        return passive, gamma, model.forward_dynamics(PARAMS, q, qdot, u), qddot, u

    n = 12
    points = jnp.repeat(gait.points, n // 4, axis=0)  # every phase's constraint, three states each
    passive, gamma, qddot_full, qddot, u = check(
        points, jnp.asarray(rng.uniform(1.2, 2.4, n)), jnp.asarray(rng.normal(scale=3.0, size=n))
    )
    assert np.all(np.abs(passive) < 1e-12 * np.maximum(1.0, np.abs(gamma)))
    np.testing.assert_allclose(qddot_full, qddot, rtol=1e-9, atol=1e-9)
    assert np.max(np.abs(u)) > 1.0


# ------------------------------------------------------------------- thesis and rigid impact modes


def test_thesis_mode_reproduces_published_gait(thesis_gait_id, thesis_solutions, thesis_entries):
    sol = thesis_solutions[thesis_gait_id]
    published = thesis_entries[thesis_gait_id]["T_tot"]
    assert int(sol.status) == Status.OK, status_message(sol.status, sol.failed_phase)
    assert int(sol.failed_phase) == 0
    np.testing.assert_array_equal(sol.phases.status, np.zeros(4))
    total = float(np.sum(sol.phases.duration))
    assert abs(total - published) < T_TOT_REL * published, (total, published)
    assert np.all(sol.phases.duration > 0.02)
    residual = np.asarray(sol.periodicity_residual)
    assert abs(residual[1]) < THETADOT_PERIODICITY
    # the hind-impact configuration is the mirrored start configuration, so θ closes exactly
    assert abs(residual[0]) < 1e-9
    assert not non_finite_leaves(sol)


def test_thesis_mode_events_sit_on_their_guards(thesis_gait_id, thesis_solutions):
    """Lift phases end at θ̇ = 0; in thesis mode the swing phases end where θ reaches θ_end."""
    ph = thesis_solutions[thesis_gait_id].phases
    np.testing.assert_allclose(ph.thetadot_end[[0, 2]], 0.0, atol=1e-9)
    np.testing.assert_allclose(ph.theta_end[[1, 3]], ph.theta_b[[1, 3]], atol=1e-9)
    # phases start where the previous ones ended (the rest switches are identities)
    np.testing.assert_allclose(ph.theta_start[[1, 3]], ph.theta_end[[0, 2]], atol=0)
    np.testing.assert_allclose(ph.thetadot_start[[1, 3]], 0.0, atol=0)
    assert np.all(np.sign(ph.thetadot_grid[:, 1:-1]) == np.array([1, -1, -1, 1])[:, None])


def test_thesis_mode_impacts_keep_the_rates(thesis_gait_id, thesis_solutions):
    """θ̇⁺ = Σ q̇⁻ (docs/model.md §4): the velocity-preserving map followed by the relabelling."""
    sol = thesis_solutions[thesis_gait_id]
    np.testing.assert_allclose(sol.impact_qdot_plus[:, 0], np.sum(sol.impact_qdot_minus, axis=1), rtol=1e-14)
    np.testing.assert_array_equal(sol.impulse, np.zeros((2, 2)))
    np.testing.assert_allclose(sol.phases.thetadot_start[2], sol.impact_qdot_plus[0, 0], rtol=1e-14)


def test_rigid_mode_fails_published_gait_with_reported_phase(thesis_gait_id, rigid_solutions):
    sol = rigid_solutions[thesis_gait_id]
    status = int(sol.status)
    assert status != Status.OK
    assert status in {int(s) for s in Status}
    assert 1 <= int(sol.failed_phase) <= 4
    # the reported failure is the first failing phase
    phase_codes = np.asarray(sol.phases.status)
    assert phase_codes[int(sol.failed_phase) - 1] == status
    assert np.all(phase_codes[: int(sol.failed_phase) - 1] == Status.OK)
    assert status_message(status, sol.failed_phase).startswith(Status(status).name.lower())
    # no silent NaNs: every reported output is finite, the cycle time included
    assert np.isfinite(np.sum(sol.phases.duration))
    assert not non_finite_leaves(sol)


def test_rigid_mode_front_impact_sits_on_the_floor(rigid_solutions):
    """Where a rigid-mode cycle got past phase 2, the impact happened with the swing foot on the floor."""
    checked = 0
    for sol in rigid_solutions.values():
        if int(sol.failed_phase) >= 3:
            height = float(model.swing_foot_height(PARAMS, jnp.asarray(sol.impact_q[0])))
            assert abs(height) < 1e-9
            # a rigid impact, not the velocity-preserving one: it changed the rates through an impulse
            assert abs(sol.impulse[0, 1]) > 1e-3
            checked += 1
    assert checked >= 1


def test_invalid_input_is_a_status_not_an_exception(thesis_gaits, thesis_solutions):
    gait = thesis_gaits[SHARED_GAIT]
    bad = to_numpy(
        simulate_reduced(dataclasses.replace(gait, thetadot0=jnp.asarray(-1.0)), config=SimConfig.thesis())
    )
    assert int(bad.status) == Status.INVALID_INPUT
    assert int(bad.failed_phase) == 1


# ---------------------------------------------------------------------------------------- gradients

# (phase, joint, column) entries, drawn once at random (seed 0) from the free columns of each phase,
# with two each in phases 1 and 3; column 0 of phases 2-4 is set by position continuity.
GRAD_ENTRIES = ((0, 0, 1), (0, 2, 2), (1, 0, 1), (2, 1, 1), (2, 3, 2), (3, 2, 1))
GRAD_REL = 1e-5


@pytest.fixture(scope="module")
def gradient_problem(thesis_gaits):
    """f(v) = (T_tot, Δθ̇) with v the offsets of GRAD_ENTRIES and of θ̇0; one compiled value + VJP."""
    gait = thesis_gaits[SHARED_GAIT]
    config = SimConfig.thesis(rtol=1e-12, atol=1e-12, grid=0)
    rows = jnp.asarray(GRAD_ENTRIES)

    def f(v):
        points = gait.points.at[rows[:, 0], rows[:, 1], rows[:, 2]].add(v[:-1])
        sol = simulate_reduced(
            dataclasses.replace(gait, points=points, thetadot0=gait.thetadot0 + v[-1]), config=config
        )
        return jnp.stack([sol.total_time, sol.periodicity_residual[1]]), sol.status

    @jax.jit
    def value_and_vjp(v, cotangent):
        out, pullback, status = jax.vjp(f, v, has_aux=True)
        return out, pullback(cotangent)[0], status

    return value_and_vjp, len(GRAD_ENTRIES) + 1


@pytest.mark.slow  # compiles the simulator's VJP: ~30 s cold
def test_gradients_match_finite_differences(gradient_problem):
    value_and_vjp, n = gradient_problem
    v0 = jnp.zeros(n)
    rows = []
    for cotangent in jnp.eye(2):
        out, grad, status = value_and_vjp(v0, cotangent)
        assert int(status) == Status.OK
        rows.append(np.asarray(grad))
    jac = np.stack(rows)  # (2 outputs, n parameters)

    def central(h):
        cols = []
        for i in range(n):
            e = np.zeros(n)
            e[i] = h
            plus, _, s_plus = value_and_vjp(jnp.asarray(e), jnp.zeros(2))
            minus, _, s_minus = value_and_vjp(jnp.asarray(-e), jnp.zeros(2))
            assert int(s_plus) == int(s_minus) == Status.OK
            cols.append((np.asarray(plus) - np.asarray(minus)) / (2 * h))
        return np.stack(cols, axis=1)

    # h balances truncation (h²) against the solver's 1e-12 noise (1e-12/h); Richardson removes h².
    h = 1e-5
    fd = (4.0 * central(h / 2) - central(h)) / 3.0
    assert np.all(np.abs(jac) > 0), jac  # every chosen entry moves the cycle
    rel = np.abs(jac - fd) / np.abs(fd)
    assert np.all(rel < GRAD_REL), (rel, jac, fd)


# ---------------------------------------------------------------------------------- vmap, no retrace

BATCH = 64


@pytest.fixture(scope="module")
def batched(thesis_gaits):
    gait = thesis_gaits[SHARED_GAIT]
    config = SimConfig.thesis()
    traces = []

    @jax.jit
    @eqx.debug.assert_max_traces(max_traces=1)
    def run(points):
        traces.append(points.shape)
        return jax.vmap(lambda p: simulate_reduced(dataclasses.replace(gait, points=p), config=config))(
            points
        )

    rng = np.random.default_rng(31)

    def perturbed(scale=3e-3):
        return jnp.asarray(np.asarray(gait.points) + scale * rng.normal(size=(BATCH, *gait.points.shape)))

    first_points = perturbed()
    first = to_numpy(run(first_points))
    second_points = perturbed().at[0, 0, 0, 1].set(jnp.nan)  # one invalid member
    second = to_numpy(run(second_points))
    return dict(
        gait=gait, config=config, traces=traces, points=(first_points, second_points), sols=(first, second)
    )


def test_vmap_reports_status_per_member(batched):
    valid = {int(s) for s in Status}
    for sol in batched["sols"]:
        status = np.asarray(sol.status)
        assert status.shape == (BATCH,)
        assert set(status.tolist()) <= valid
        assert np.sum(status == Status.OK) >= BATCH // 4
        failed = status != Status.OK
        assert np.all((sol.failed_phase[failed] >= 1) & (sol.failed_phase[failed] <= 4))
        assert np.all(sol.failed_phase[~failed] == 0)
    second = batched["sols"][1]
    assert int(second.status[0]) == Status.INVALID_INPUT


def test_vmap_members_are_not_poisoned(batched):
    """Failed members (the NaN one included) leave every other member's outputs finite."""
    for sol in batched["sols"]:
        for i in range(1, BATCH):
            member = jax.tree_util.tree_map(lambda x, i=i: x[i], sol)
            assert not non_finite_leaves(member), (i, int(member.status), non_finite_leaves(member))


def test_vmap_members_equal_single_runs(batched):
    sol = batched["sols"][0]
    points = batched["points"][0]
    for i in (int(np.argmax(sol.status == Status.OK)), int(np.argmax(sol.status != Status.OK))):
        single = to_numpy(
            simulate_reduced(dataclasses.replace(batched["gait"], points=points[i]), config=batched["config"])
        )
        assert int(single.status) == int(sol.status[i])
        assert int(single.failed_phase) == int(sol.failed_phase[i])
        np.testing.assert_allclose(np.sum(single.phases.duration), np.sum(sol.phases.duration[i]), rtol=1e-9)
        np.testing.assert_allclose(single.thetadot_final, sol.thetadot_final[i], rtol=1e-9, atol=1e-9)


def test_vmap_second_call_does_not_retrace(batched):
    assert batched["traces"] == [(BATCH, 4, 4, 3)]


def test_settings_passed_as_values_share_one_compiled_simulator():
    """Tolerances, the phase time limit, the θ range and the floor tolerance are values of the
    compiled simulator (hybrid.VALUE_FIELDS): changing them traces nothing new, changing `grid`
    does; and the values are used (another tolerance gives another cycle time to rounding, a θ
    range below the cycle's largest θ a failure)."""
    from pathlib import Path

    from semiquad_jax.gait import load_gait

    gait = load_gait(Path(__file__).resolve().parents[1] / "semiquad_jax" / "data" / "rigid_medium_deg3.json")
    traced = []

    def listen(event, _, fun_name="", **kw):
        if event == "/jax/core/compile/jaxpr_trace_duration":
            traced.append(fun_name)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        _check_value_settings(gait, traced)
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)


def _check_value_settings(gait, traced):
    base = simulate_reduced(gait, config=SimConfig(rtol=1e-9, atol=1e-9))
    assert int(base.status) == Status.OK
    top = float(np.max(np.asarray(base.phases.theta_end)))
    traced.clear()
    tight = simulate_reduced(
        gait, config=SimConfig(rtol=1e-11, atol=1e-11, floor_tolerance=5e-7, max_phase_time=1.9)
    )
    fenced = simulate_reduced(gait, config=SimConfig(rtol=1e-9, atol=1e-9, theta_bounds=(0.0, top - 0.05)))
    assert "_simulate" not in traced, traced
    assert int(tight.status) == Status.OK and 0 < abs(float(tight.total_time) - float(base.total_time)) < 1e-6
    assert int(fenced.status) != Status.OK
    simulate_reduced(gait, config=SimConfig(rtol=1e-9, atol=1e-9, grid=12))
    assert "_simulate" in traced  # the test can fail: a static setting does trace again
