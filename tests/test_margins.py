"""Margins of a simulated cycle (metrics.gait_margins) against independent paths: the impact
quantities of the solution, Newton's law for the centre of mass (stance forces), and a much finer
grid (the stated sampling error)."""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np
import pytest

from semiquad_jax import model
from semiquad_jax.gait import load_gait
from semiquad_jax.hybrid import SimConfig, Status, simulate_reduced
from semiquad_jax.metrics import MARGIN_KEYS, gait_margins, trajectory
from semiquad_jax.params import RobotParams

PARAMS = RobotParams()
BUNDLED = Path(__file__).resolve().parents[1] / "semiquad_jax" / "data" / "rigid_medium_deg3.json"
# Sampling error of the default 48-point grid against a fine one (benchmarks/margins_grid.py;
# the bound stated in gait_margins' docstring).
GRID_ERROR = {
    "friction_stance": 5e-3,
    "normal_force": 0.05,
    "torque": 1e-3,
    "clearance": 1e-4,
    "joint_height": 1e-4,
}


@pytest.fixture(scope="module")
def runs():
    gait = load_gait(BUNDLED)
    coarse = simulate_reduced(gait, config=SimConfig(rtol=1e-12, atol=1e-12))
    fine = simulate_reduced(
        gait, config=SimConfig(rtol=1e-12, atol=1e-12, grid=377)
    )  # 377 = 8·47 + 1: contains the 48-point grid
    assert int(coarse.status) == Status.OK and int(fine.status) == Status.OK
    return coarse, fine


def test_keys_signs_and_impact_margins(runs):
    coarse, _ = runs
    m = {k: float(v) for k, v in gait_margins(coarse).items()}
    assert tuple(m) == MARGIN_KEYS
    vy = np.asarray(coarse.trailing_foot_velocity[:, 1])
    assert m["lift_off"] == pytest.approx(vy.min(), abs=1e-15)
    assert m["lift_off"] < 0  # this gait's trailing foot sinks after the closing impact: violated
    impulse = np.asarray(coarse.impulse)
    assert np.all(impulse[:, 1] > 0)
    ratio = np.abs(impulse[:, 0]) / impulse[:, 1]
    assert m["friction_impact"] == pytest.approx(PARAMS.friction - ratio.max(), abs=1e-12)
    assert 0 < m["torque"] < 1 and m["normal_force"] > 0 and m["clearance"] > 0 and m["joint_height"] > 0


def test_stance_force_margins_obey_newton(runs):
    """F = m_tot (a_com + g ŷ) with a_com by central differences of the COM velocity in time (h ≈
    0.6 ms; with the joins of the solver's dense interpolant that path is good to ≈ 0.1 N of forces
    of 50–100 N, so 0.2 N is the bound; a wrong force term would be off by newtons)."""
    _, fine = runs
    traj = jax.tree_util.tree_map(np.asarray, trajectory(fine, PARAMS))
    m_tot = float(np.sum(PARAMS.mass))

    def com_velocity(q, qd):
        return jax.jvp(lambda q_: model.com_position(PARAMS, q_), (q,), (qd,))[1]

    vel = np.asarray(jax.vmap(jax.vmap(com_velocity))(traj["q"], traj["qdot"]))
    for k in range(4):
        t = traj["t"][k]
        acc = np.gradient(vel[k], t, axis=0)[2:-2]
        force = m_tot * (acc + np.array([0.0, PARAMS.gravity]))
        np.testing.assert_allclose(force[:, 1], traj["normal_force"][k][2:-2], rtol=0, atol=0.2)
        np.testing.assert_allclose(force[:, 0], traj["tangential_force"][k][2:-2], rtol=0, atol=0.2)
    m = gait_margins(fine)
    assert float(m["normal_force"]) == pytest.approx(traj["normal_force"].min(), abs=1e-12)
    ratio = np.abs(traj["tangential_force"]) / traj["normal_force"]
    assert float(m["friction_stance"]) == pytest.approx(PARAMS.friction - ratio.max(), abs=1e-12)


def test_grid_margins_within_the_stated_sampling_error(runs):
    coarse, fine = runs
    mc = {k: float(v) for k, v in gait_margins(coarse).items()}
    mf = {k: float(v) for k, v in gait_margins(fine).items()}
    for key in ("lift_off", "friction_impact"):  # impact quantities: no sampling
        assert mc[key] == pytest.approx(mf[key], abs=1e-9)
    for key, bound in GRID_ERROR.items():
        # A grid can only miss an extremum: the coarse margin is the larger, by at most `bound`
        # (clearance: also the linear interpolation at the 10 % cut, second order, either sign).
        low = -bound if key == "clearance" else -1e-9
        assert low <= mc[key] - mf[key] <= bound, key


def test_max_joint_speed_against_time_differences(runs):
    """max_joint_speed (q̇ = (1, Φ′(θ)) θ̇ on the grid) against the joint angles differentiated in
    time (second-order differences of q on the fine grid, one-sided at the phase ends, where the
    largest speeds sit: before an impact, after one), coordinate by coordinate, to 0.2 %; and the
    coarse grid's, a subset of the fine one's, no larger."""
    coarse, fine = runs
    from semiquad_jax.metrics import JOINT_COORDINATES, gait_metrics

    traj = trajectory(fine)
    q, t = np.asarray(traj["q"]), np.asarray(traj["t"])
    by_time = np.max([np.abs(np.gradient(q[k], t[k], axis=0, edge_order=2)) for k in range(4)], axis=(0, 1))
    reported = np.asarray(gait_metrics(fine)["max_joint_speed"])
    assert reported.shape == (len(JOINT_COORDINATES),)
    np.testing.assert_allclose(reported, by_time, rtol=2e-3)
    assert np.all(np.asarray(gait_metrics(coarse)["max_joint_speed"]) <= reported + 1e-12)
