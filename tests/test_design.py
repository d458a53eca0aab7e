"""Tests of the gait-design layer: the design space, the fast-path objective's gradients, the
fast path against the simulator of record, the multi-start driver, and the impact-kinematics
proof that no realisable gait exists with the thesis's fixed configurations (DESIGN.md §7)."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import semiquad_jax  # noqa: F401  (float64)
from semiquad_jax import impact, metrics, model
from semiquad_jax.design import (
    DesignSettings,
    DesignSpace,
    design,
    fast_cycle,
    make_objective,
    polish_periodicity,
)
from semiquad_jax.design.multistart import verify_config
from semiquad_jax.gait import double_support_angle, load_gait
from semiquad_jax.hybrid import Status, simulate_reduced
from semiquad_jax.params import RobotParams

# Compiles dominate the run time of these tests; reuse them across runs.
jax.config.update("jax_compilation_cache_dir", "/tmp/semiquad_jax_cache")

DATA = Path(__file__).resolve().parents[1] / "semiquad_jax" / "data"


@pytest.mark.parametrize("impact_mode", ["rigid", "thesis"])
@pytest.mark.parametrize("degree", [2, 3, 4, 6])
@pytest.mark.parametrize("step", ["medium", 0.06])
def test_count_and_round_trip(degree, impact_mode, step):
    space = DesignSpace(degree, step, impact_mode)
    expected = 16 * degree - (17 if impact_mode == "rigid" else 13) + (8 if step == 0.06 else 0)
    assert space.count() == expected == len(space.names)
    z = space.random_start(jax.random.PRNGKey(degree))
    x = space.to_physical(z)
    lo, hi = space.bounds()
    assert np.all(np.asarray(x) > lo) and np.all(np.asarray(x) < hi)
    gait = space.to_gait(z)
    assert gait.degree == degree
    np.testing.assert_allclose(space.gait_to_physical(gait), x, atol=1e-14)
    np.testing.assert_allclose(space.from_gait(gait), z, rtol=1e-7, atol=1e-7)
    # The cycle closes: the hind-impact configuration is the relabelled start.
    pts = np.asarray(gait.points)
    np.testing.assert_allclose(pts[3, :, -1], -pts[0, ::-1, 0])


def test_box_transform_never_leaves_bounds():
    space = DesignSpace(3, "medium")
    z = 1e3 * jax.random.normal(jax.random.PRNGKey(0), (space.count(),))
    x = np.asarray(space.to_physical(z))
    lo, hi = space.bounds()
    assert np.all(np.isfinite(x)) and np.all(x >= lo - 1e-12) and np.all(x <= hi + 1e-12)  # saturates, to rounding


def test_bad_arguments():
    with pytest.raises(ValueError, match="degree"):
        DesignSpace(1)
    with pytest.raises(ValueError, match="step"):
        DesignSpace(3, "huge")
    with pytest.raises(ValueError, match="impact"):
        DesignSpace(3, "medium", "soft")
    with pytest.raises(ValueError, match="kind"):
        make_objective(DesignSpace(3), "beauty")


def test_no_realisable_gait_with_thesis_configurations():
    """After a rigid impact the trailing (old stance) foot moves with v = K(q)·I, linear in the
    impulse I = (I_t, I_n) on the landing foot, since it was at rest before.  At the thesis's
    hind-impact configuration lift-off (v_y ≥ 0) with I_n > 0 needs I_t/I_n ≥ −K_yn/K_yt ≈ 15.8,
    far outside the friction cone μ = 0.7: no realisable gait with these configurations."""
    params = RobotParams()
    joints = jnp.array([1.3, 0.9, 0.9, 1.3])
    q = jnp.concatenate([double_support_angle(params, joints)[None], joints])
    assert abs(float(model.swing_foot_height(params, q))) < 1e-12
    rates = jax.random.normal(jax.random.PRNGKey(3), (12, 5))
    hits = jax.vmap(lambda qd: impact.rigid_impact(params, q, qd))(rates)
    impulse, velocity = np.asarray(hits.impulse), np.asarray(hits.trailing_foot_velocity)
    gain, *_ = np.linalg.lstsq(impulse, velocity, rcond=None)  # velocity = impulse @ gain
    np.testing.assert_allclose(impulse @ gain, velocity, atol=1e-12 * np.max(np.abs(velocity)) + 1e-14)
    k_yt, k_yn = gain[:, 1]
    assert k_yn < 0 < k_yt
    np.testing.assert_allclose([k_yt, k_yn], [8.7e-5, -1.38e-3], rtol=0.05)
    ratio = -k_yn / k_yt
    assert ratio > 15.0 > params.friction


@pytest.mark.parametrize("degree", [2, 4])
def test_objective_gradient_matches_finite_differences(degree):
    """Full fast-path objective (cost + all penalties, realisability included) vs central
    differences with Richardson extrapolation, along a random direction."""
    space = DesignSpace(degree, "medium", "rigid")
    loss, _ = make_objective(space, "energy", realisable=True)
    z = space.random_start(jax.random.PRNGKey(10 * degree), spread=0.05)
    direction = jax.random.normal(jax.random.PRNGKey(1), z.shape)
    direction = direction / jnp.linalg.norm(direction)
    value, grad = jax.jit(jax.value_and_grad(loss))(z)
    assert np.isfinite(float(value)) and np.all(np.isfinite(np.asarray(grad)))
    analytic = float(grad @ direction)
    f = jax.jit(loss)

    def central(h):
        return (float(f(z + h * direction)) - float(f(z - h * direction))) / (2 * h)

    h = 1e-4
    fd = (4 * central(h / 2) - central(h)) / 3
    scale = max(abs(analytic), 1e-3 * float(jnp.linalg.norm(grad)))
    assert abs(analytic - fd) <= 1e-5 * scale, (analytic, fd, float(value))


def test_objective_finite_far_from_feasible():
    """Random starts far from any gait give finite losses and gradients (no NaN in a batch)."""
    space = DesignSpace(3, "medium", "rigid")
    loss, _ = make_objective(space, "speed", realisable=True)
    z = jax.vmap(space.random_start)(jax.random.split(jax.random.PRNGKey(5), 16))
    z = z.at[:4].multiply(6.0)  # saturated boxes
    values, grads = jax.jit(jax.vmap(jax.value_and_grad(loss)))(z)
    assert np.all(np.isfinite(np.asarray(values))) and np.all(np.isfinite(np.asarray(grads)))


def test_saved_gait_is_periodic_and_fast_path_agrees():
    """The saved rigid medium degree-3 gait: periodic to 1e-9 in the simulator of record, and the
    θ-domain fast path reproduces its phase times, θ̇0 and cost."""
    path = DATA / "rigid_medium_deg3.json"
    if not path.exists():
        pytest.skip("no saved gait yet")
    gait = load_gait(path)
    sol = simulate_reduced(gait, config=verify_config("rigid"))
    met = jax.device_get(metrics.gait_metrics(sol))
    assert int(met["status"]) == Status.OK
    assert np.max(np.abs(np.asarray(sol.periodicity_residual))) < 1e-9
    assert bool(met["feasible"])
    fast = jax.device_get(fast_cycle(gait, impact="rigid", hzd=gait.rules.hzd_invariance, c1=gait.rules.c1_at_stop))
    np.testing.assert_allclose(fast["phase_times"], np.asarray(sol.phases.duration), rtol=0, atol=1e-8)
    np.testing.assert_allclose(float(fast["thetadot0"]), float(gait.thetadot0), rtol=1e-9)
    np.testing.assert_allclose(fast["points"], np.asarray(sol.phases.points), atol=1e-9)
    assert abs(float(fast["periodicity"])) < 1e-9 and abs(float(fast["stop_residual_3"])) < 1e-9
    mg = float(jnp.sum(RobotParams().mass)) * RobotParams().gravity
    cot = float(fast["work_positive"]) / (mg * float(fast["step_length"]))
    np.testing.assert_allclose(cot, float(met["cost_of_transport"]), rtol=2e-3)  # kinks of max(τq̇, 0)


@pytest.mark.slow
def test_tiny_multistart_runs_without_nan(tmp_path):
    space = DesignSpace(2, "medium", "rigid")
    settings = DesignSettings(steps=4, chunk=2, polish=2, polish_iterations=2, secant_steps=1)
    res = design(space, "energy", starts=8, seed=0, settings=settings, save_dir=tmp_path, verbose=False)
    assert res["counts"]["starts"] == 8
    assert len(res["results"]) >= 1
    for r in res["results"]:
        assert r["loss"] is not None and np.isfinite(r["loss"])
        assert all(np.isfinite(r["z"]))
    assert np.isfinite(res["best_violation"]) and res["binding"]
    json.dumps(res)  # JSON-able


def test_polish_reaches_fast_residual_tolerance():
    """Gauss–Newton on [periodicity, stop_residual_3] from a perturbed periodic gait."""
    path = DATA / "rigid_medium_deg3.json"
    if not path.exists():
        pytest.skip("no saved gait yet")
    space = DesignSpace(3, "medium", "rigid")
    z = space.from_gait(load_gait(path))
    z = z + 1e-3 * jax.random.normal(jax.random.PRNGKey(2), z.shape)
    _, res = polish_periodicity(space, z[None], iterations=12)
    assert float(res[0]) < 1e-12
