"""The JAX hybrid zero dynamics against an independent numpy/scipy implementation.

`benchmarks/scipy_baseline.py` shares no code with `semiquad_jax`: closed-form M, C, G (no autodiff),
its own Bezier, impact and relabel maps, and `solve_ivp` (DOP853) with terminal events.  Both run at
rtol = atol = 1e-12, so event times, stop angles and switch rates must agree to 1e-8 (seen: ~1e-11).
"""

from __future__ import annotations

import ast
import dataclasses
import importlib.util
import json
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from semiquad_jax import model
from semiquad_jax.gait import THESIS_GAITS_FILE, ColumnRules, thesis_gaits
from semiquad_jax.hybrid import SimConfig, Status, simulate_reduced
from semiquad_jax.params import RobotParams

ROOT = Path(__file__).resolve().parents[1]
TOL = 1e-12  # solver tolerances on both sides
AGREE = 1e-8  # absolute agreement of times [s], angles [rad] and rates [rad/s]


def _load_baseline():
    path = ROOT / "benchmarks" / "scipy_baseline.py"
    spec = importlib.util.spec_from_file_location("scipy_baseline", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["scipy_baseline"] = module
    spec.loader.exec_module(module)
    return module


sb = _load_baseline()


@pytest.fixture(scope="module")
def thesis_entries():
    return json.loads(THESIS_GAITS_FILE.read_text())["gaits"]


@pytest.fixture(scope="module")
def jax_gaits():
    return thesis_gaits()


def _scipy(gait, config):
    """The baseline with the JAX configuration's limits (time limit, θ bounds, floor tolerance)."""
    return sb.simulate_cycle(
        gait,
        impact=config.impact,
        rtol=TOL,
        atol=TOL,
        max_phase_time=config.max_phase_time,
        theta_bounds=config.theta_bounds,
        touchdown_tol=config.touchdown_tol,
        floor_tolerance=config.floor_tolerance,
    )


def _jax(gait, config):
    sol = simulate_reduced(gait, config=config)
    return jax.tree_util.tree_map(np.asarray, sol)


def test_baseline_is_independent():
    """The reference imports neither semiquad_jax nor JAX (independence is the point)."""
    tree = ast.parse((ROOT / "benchmarks" / "scipy_baseline.py").read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            imported.add(node.module.split(".")[0])
    assert not imported & {"semiquad_jax", "jax", "jaxlib", "diffrax", "equinox"}, imported


def test_model_matrices_match():
    params, robot = RobotParams(), sb.Robot()
    rng = np.random.default_rng(20240611)
    for _ in range(10):
        q = rng.uniform(-np.pi, np.pi, 5)
        qdot = rng.normal(scale=3.0, size=5)
        np.testing.assert_allclose(sb.mass_matrix(robot, q), model.mass_matrix(params, q), rtol=0, atol=1e-12)
        np.testing.assert_allclose(
            sb.gravity_vector(robot, q), model.gravity_vector(params, q), rtol=0, atol=1e-12
        )
        np.testing.assert_allclose(
            sb.coriolis_matrix(robot, q, qdot), model.coriolis_matrix(params, q, qdot), rtol=0, atol=1e-12
        )
        np.testing.assert_allclose(
            sb.bias_forces(robot, q, qdot), model.bias_forces(params, q, qdot), rtol=0, atol=1e-12
        )


def _assert_phases_agree(ref, sol, phases):
    ph = sol.phases
    for name, a, b in (
        ("duration", ref.durations, ph.duration),
        ("theta_start", ref.theta_start, ph.theta_start),
        ("thetadot_start", ref.thetadot_start, ph.thetadot_start),
        ("theta_end", ref.theta_end, ph.theta_end),
        ("thetadot_end", ref.thetadot_end, ph.thetadot_end),
    ):
        np.testing.assert_allclose(a[:phases], b[:phases], rtol=0, atol=AGREE, err_msg=name)
    np.testing.assert_allclose(ref.points[:phases], ph.points[:phases], rtol=0, atol=AGREE, err_msg="points")


@pytest.mark.parametrize(
    "gait_id", ["2_energy_long", "2_velocity_small", "2_velocity_medium", "2_velocity_long", "3_energy_long"]
)
def test_thesis_mode_matches_scipy(gait_id, thesis_entries, jax_gaits):
    entry = next(e for e in thesis_entries if e["id"] == gait_id)
    config = SimConfig.thesis(rtol=TOL, atol=TOL)
    ref, sol = _scipy(entry, config), _jax(jax_gaits[gait_id], config)
    assert ref.ok, f"scipy: {ref.status_name} in phase {ref.failed_phase}"
    assert int(sol.status) == Status.OK, (
        f"jax: {Status(int(sol.status)).name} in phase {int(sol.failed_phase)}"
    )
    _assert_phases_agree(ref, sol, 4)
    assert abs(ref.total_time - float(np.sum(sol.phases.duration))) <= AGREE
    assert abs(ref.theta_final - float(sol.theta_final)) <= AGREE
    assert abs(ref.thetadot_final - float(sol.thetadot_final)) <= AGREE
    np.testing.assert_allclose(ref.impact_qdot_plus, sol.impact_qdot_plus, rtol=0, atol=AGREE)
    # The published cycle times are reproduced within 2 % (reproduction notes of the gait file).
    assert abs(ref.total_time - entry["T_tot"]) <= 0.02 * entry["T_tot"]


def test_rigid_mode_matches_scipy(thesis_entries, jax_gaits):
    """Under the rigid impact 2_energy_long completes phases 1–2 and falls in phase 3 in both."""
    gait_id = "2_energy_long"
    entry = next(e for e in thesis_entries if e["id"] == gait_id)
    config = SimConfig(rtol=TOL, atol=TOL)
    ref, sol = _scipy(entry, config), _jax(jax_gaits[gait_id], config)
    assert not ref.ok and int(sol.status) != Status.OK
    assert ref.failed_phase == int(sol.failed_phase) == 3
    assert ref.status == int(sol.status) == Status.FELL
    _assert_phases_agree(ref, sol, 3)  # phase 3 up to the fall: its duration is the fall time
    np.testing.assert_allclose(ref.impact_qdot_plus[0], sol.impact_qdot_plus[0], rtol=0, atol=AGREE)
    np.testing.assert_allclose(ref.impulse[0], sol.impulse[0], rtol=0, atol=AGREE)


@pytest.mark.slow  # one more compile (the rules are static): ~12 s
def test_rigid_mode_column_rules_match_scipy(thesis_entries, jax_gaits):
    """C¹ at the stops and HZD impact invariance: 2_velocity_medium then runs all four phases
    under the rigid impact and puts the hind foot through the floor in phase 4, in both."""
    gait_id = "2_velocity_medium"
    entry = next(e for e in thesis_entries if e["id"] == gait_id)
    rules = ColumnRules(continuity=True, c1_at_stop=True, hzd_invariance=True)
    gait = dataclasses.replace(jax_gaits[gait_id], rules=rules)
    ref_gait = dataclasses.replace(sb.gait_from_mapping(entry), c1_at_stop=True, hzd_invariance=True)
    config = SimConfig(rtol=TOL, atol=TOL)
    ref, sol = _scipy(ref_gait, config), _jax(gait, config)
    assert ref.failed_phase == int(sol.failed_phase) == 4
    assert ref.status == int(sol.status) == Status.FOOT_THROUGH_FLOOR
    _assert_phases_agree(ref, sol, 4)  # derived second columns of phases 2–4 included
    np.testing.assert_allclose(ref.impact_qdot_plus[0], sol.impact_qdot_plus[0], rtol=0, atol=AGREE)
    # HZD invariance: the post-impact rates lie on the phase-3 constraint.
    np.testing.assert_allclose(sol.invariance_residual[0], 0.0, atol=1e-10)
