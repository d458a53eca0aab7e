"""Tests of the gait-design layer: the design space, the fast-path objective's gradients, the
fast path against the simulator of record, the multi-start driver, and the impact-kinematics
proof that no realisable gait exists with the thesis's fixed configurations (docs/model.md §7)."""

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
from semiquad_jax.design.verify import verify_config
from semiquad_jax.gait import Gait, double_support_angle, load_gait
from semiquad_jax.hybrid import Status, simulate_reduced
from semiquad_jax.params import RobotParams

# Compiles dominate the run time of these tests: tests/conftest.py keeps a persistent cache.

DATA = Path(__file__).resolve().parents[1] / "semiquad_jax" / "data"


@pytest.mark.parametrize("impact_mode", ["rigid", "thesis"])
@pytest.mark.parametrize("degree", [2, 3, 4, 6])
@pytest.mark.parametrize("step", ["medium", 0.06])
def test_count_and_round_trip(degree, impact_mode, step):
    space = DesignSpace(degree, step, impact_mode)
    closing = 4 if impact_mode == "rigid" and degree >= 3 else 0  # P1's second column (hzd_closing)
    expected = 16 * degree - (17 if impact_mode == "rigid" else 13) - closing + (8 if step == 0.06 else 0)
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


@pytest.mark.parametrize("degree", [3, 5])
def test_closing_impact_invariance_rule(degree):
    """P1's second column from the impact geometry alone (closing_impact_direction) puts the
    rates after the closing impact — computed by the fast path from the actual pre-impact speed —
    on the phase-1 constraint, for random gaits; degree 2 refuses the rule."""
    space = DesignSpace(degree, "medium", "rigid")
    assert space.hzd_closing
    zs = jax.vmap(space.random_start)(jax.random.split(jax.random.PRNGKey(degree), 6))
    out = jax.device_get(jax.jit(jax.vmap(lambda z: space.cycle(space.to_gait(z))))(zs))
    rates = np.abs(out["thetadot_plus"][:, 1])
    residual = np.max(np.abs(out["invariance_residual"]), axis=1)
    moving = rates > 1e-3  # members whose phase 4 reaches the impact with a speed
    assert np.sum(moving) >= 3
    assert np.all(residual[moving] <= 1e-9 * np.maximum(1.0, rates[moving])), residual
    # Without the rule the same points are not invariant (the test can fail).
    plain = DesignSpace(degree, "medium", "rigid", hzd_closing=False)
    zp = jax.vmap(plain.random_start)(jax.random.split(jax.random.PRNGKey(degree), 6))
    off = jax.device_get(jax.jit(jax.vmap(lambda z: plain.cycle(plain.to_gait(z))))(zp))
    off_moving = np.abs(off["thetadot_plus"][:, 1]) > 1e-3
    assert np.sum(off_moving) >= 3
    assert np.min(np.max(np.abs(off["invariance_residual"][off_moving]), axis=1)) > 1e-3
    with pytest.raises(ValueError, match="hzd_closing"):
        DesignSpace(2, "medium", "rigid", hzd_closing=True)


def test_box_transform_never_leaves_bounds():
    space = DesignSpace(3, "medium")
    z = 1e3 * jax.random.normal(jax.random.PRNGKey(0), (space.count(),))
    x = np.asarray(space.to_physical(z))
    lo, hi = space.bounds()
    assert (
        np.all(np.isfinite(x)) and np.all(x >= lo - 1e-12) and np.all(x <= hi + 1e-12)
    )  # saturates, to rounding


def test_bad_arguments():
    with pytest.raises(ValueError, match="degree"):
        DesignSpace(1)
    with pytest.raises(ValueError, match="step"):
        DesignSpace(3, "huge")
    with pytest.raises(ValueError, match="impact"):
        DesignSpace(3, "medium", "soft")
    with pytest.raises(ValueError, match="kind"):
        make_objective(DesignSpace(3), "beauty")
    with pytest.raises(ValueError, match="`front` must be 4 finite"):
        DesignSpace(3, "medium", front=(0.1, 0.2))
    with pytest.raises(ValueError, match="`front` needs a named `step`"):
        DesignSpace(3, 0.05, front=(-1.5, -0.75, -0.75, -1.5))


def test_custom_front_configuration_space():
    """A space with another fixed front-impact configuration (the step continuation's stages):
    with the thesis's configurations it reproduces the published step lengths (thesis Table 2
    values in STEP_LENGTHS, 4 digits) and the named spaces' parameter boxes."""
    from semiquad_jax.design.space import STEP_CONFIGURATIONS, STEP_LENGTHS

    for name, front in STEP_CONFIGURATIONS.items():
        custom = DesignSpace(3, "medium", front=front)
        named = DesignSpace(3, name)
        assert custom.step_name == "custom" and custom.describe()["front"] == list(front)
        assert abs(custom.step_length - STEP_LENGTHS[name]) < 1e-4, name
        np.testing.assert_array_equal(custom.lower, named.lower)
        np.testing.assert_array_equal(custom.upper, named.upper)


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


# Degree 4 compiles its own objective (~25 s cold): with the slow tests; degree 2 checks the same code.
@pytest.mark.parametrize("degree", [2, pytest.param(4, marks=pytest.mark.slow)])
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


@pytest.mark.slow  # the simulator of record and the fast path compiled for one gait: ~40 s cold
def test_saved_gait_is_periodic_and_fast_path_agrees():
    """The saved rigid medium degree-3 gait: periodic to 1e-9 in the simulator of record, and the
    θ-domain fast path reproduces its phase times, θ̇0 and cost."""
    gait = load_gait(DATA / "rigid_medium_deg3.json")
    sol = simulate_reduced(gait, config=verify_config("rigid"))
    met = jax.device_get(metrics.gait_metrics(sol))
    assert int(met["status"]) == Status.OK
    assert np.max(np.abs(np.asarray(sol.periodicity_residual))) < 1e-9
    assert bool(met["feasible"])
    fast = jax.device_get(
        fast_cycle(gait, impact="rigid", hzd=gait.rules.hzd_invariance, c1=gait.rules.c1_at_stop)
    )
    np.testing.assert_allclose(fast["phase_times"], np.asarray(sol.phases.duration), rtol=0, atol=1e-8)
    np.testing.assert_allclose(float(fast["thetadot0"]), float(gait.thetadot0), rtol=1e-9)
    np.testing.assert_allclose(fast["points"], np.asarray(sol.phases.points), atol=1e-9)
    assert abs(float(fast["periodicity"])) < 1e-9 and abs(float(fast["stop_residual_3"])) < 1e-9
    mg = float(jnp.sum(RobotParams().mass)) * RobotParams().gravity
    cot = float(fast["work_positive"]) / (mg * float(fast["step_length"]))
    np.testing.assert_allclose(cot, float(met["cost_of_transport"]), rtol=2e-3)  # kinks of max(τq̇, 0)


@pytest.mark.slow  # the simulator of record compiled for batches of 2 and 1: ~60 s cold
def test_verify_corrects_a_nearly_periodic_member_alone():
    """verify() on the bundled gait three times, once with θ̇0 off by 2e-7 rad/s: that member (nearly
    periodic: residual −8e-6, the return map stretches by ~41) gets secant steps, simulated apart
    from the batch, and comes back periodic to 1e-9 at the gait's own θ̇0; its reported metrics are the simulator's at the θ̇0 reported (a direct
    call, another path); the exact member gets none and keeps its θ̇0."""
    from semiquad_jax.design.space import DesignSpace
    from semiquad_jax.design.verify import verify

    gait = load_gait(DATA / "rigid_medium_deg3.json")
    space = DesignSpace(3, "medium", "rigid")
    assert space.rules == gait.rules
    z = space.from_gait(gait)
    td = float(gait.thetadot0)
    met = verify(space, jnp.stack([z, z]), thetadot0=[td + 2e-7, td])
    assert met["secant_steps_used"][0] >= 1 and met["secant_steps_used"][1] == 0
    assert met["thetadot0"][1] == td
    assert met["thetadot0"][0] == pytest.approx(td, abs=1e-9)
    assert abs(float(met["periodicity_residual_thetadot"][0])) < 1e-9
    again = Gait(
        met["points"][0], met["thetadot0"][0], met["theta_e1"][0], met["theta_e3"][0], space.rules, ""
    )
    direct = jax.device_get(metrics.gait_metrics(simulate_reduced(again, config=verify_config("rigid"))))
    # A batch and a single run differ in rounding, and the adaptive steps carry that to ~2e-8 in
    # the energy integral (its integrand has kinks, max(τ q̇, 0)); T_tot is the sharp check.
    np.testing.assert_allclose(met["T_tot"][1], direct["T_tot"], rtol=1e-10)
    for key in ("cost_of_transport", "min_normal_force"):
        np.testing.assert_allclose(met[key][1], direct[key], rtol=1e-7, err_msg=key)
    # The residual itself is at the simulator's noise there (1.5e-11 in the batch, 1e-13 alone).
    assert abs(float(direct["periodicity_residual_thetadot"])) < 1e-9
    # In batches of one (`chunk`, every batch padded to it): the same steps, θ̇0 and cycle.
    one = verify(space, jnp.stack([z, z]), thetadot0=[td + 2e-7, td], chunk=1)
    assert list(one["secant_steps_used"]) == list(met["secant_steps_used"])
    np.testing.assert_allclose(one["thetadot0"], met["thetadot0"], rtol=0, atol=1e-10)
    np.testing.assert_allclose(one["T_tot"], met["T_tot"], rtol=1e-10)
    # The same batches shared between two worker processes: bitwise those of this process, in
    # the order of the members.
    two = verify(space, jnp.stack([z, z]), thetadot0=[td + 2e-7, td], chunk=1, workers=2)
    for key in one:
        np.testing.assert_array_equal(two[key], one[key], err_msg=key)


def test_verify_arguments_are_checked():
    from semiquad_jax.design.space import DesignSpace
    from semiquad_jax.design.verify import verify

    space = DesignSpace(3, "medium", "rigid")
    z = space.from_gait(load_gait(DATA / "rigid_medium_deg3.json"))
    with pytest.raises(ValueError, match="`chunk` must be >= 1 or None, got 0"):
        verify(space, z, chunk=0)
    with pytest.raises(ValueError, match="`workers` must be >= 1, got 0"):
        verify(space, z, chunk=1, workers=0)
    for chunk in (None, 4):  # no members: a clear error, not an IndexError from the batching
        with pytest.raises(ValueError, match="`zs` must hold at least one member, got none"):
            verify(space, jnp.zeros((0, z.shape[-1])), chunk=chunk)


@pytest.mark.slow  # the full model's hybrid simulation compiles ~30 s cold
def test_saved_gait_is_an_orbit_of_the_full_model():
    """Both impacts of the bundled rigid gait are HZD-invariant, so its reduced orbit is an exact
    orbit of the 10-state model under constraint-enforcing control: three full cycles from the
    nominal start return to it (all 10 states) to 1e-8, and the simulator's invariance residual
    of both impacts is at solver precision.  (A gait without the closing rule leaves the orbit at
    the first closing impact by its invariance residual, 0.4–10 rad/s in earlier designs.)"""
    from semiquad_jax.full import ConstraintPD, nominal_start, simulate_full

    gait = load_gait(DATA / "rigid_medium_deg3.json")
    config = verify_config("rigid")
    sol = simulate_reduced(gait, config=config)
    assert int(sol.status) == Status.OK
    assert float(jnp.max(jnp.abs(sol.invariance_residual))) < 1e-8
    x0 = nominal_start(sol)
    # The bare single-foot model: this gait's lifting foot starts into the floor (below), so the
    # full model's default lift-off contact would act at every cycle start and move it off the orbit.
    fs = jax.device_get(
        simulate_full(sol, x0, ConstraintPD(), config=config, cycles=3, lift_off_contact=False)
    )
    assert int(fs.status) == Status.OK and int(fs.cycles_completed) == 3
    for cycle in (1, 2):
        assert np.max(np.abs(fs.x_start[4 * cycle] - np.asarray(x0))) < 1e-8, cycle
    assert np.max(np.abs(fs.x_final - np.asarray(x0))) < 1e-8
    assert float(fs.max_abs_torque) <= RobotParams().torque_limit
    # The lifting foot's velocity at the nominal start is the impact map's trailing-foot velocity
    # after the closing impact (two independent paths), and with the thesis's hind-impact
    # configuration it points down (docs/model.md §7: no realisable gait there).
    vy = float(model.swing_foot_velocity(RobotParams(), x0[:5], x0[5:])[1])
    np.testing.assert_allclose(vy, float(sol.trailing_foot_velocity[1, 1]), rtol=1e-8, atol=1e-12)
    assert vy < 0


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
    space = DesignSpace(3, "medium", "rigid")
    z = space.from_gait(load_gait(DATA / "rigid_medium_deg3.json"))
    z = z + 1e-3 * jax.random.normal(jax.random.PRNGKey(2), z.shape)
    _, res = polish_periodicity(space, z[None], iterations=12)
    assert float(res[0]) < 1e-12


def test_warm_start_maps_the_relaxed_space_by_name():
    """The closing warm start runs without the rule and maps into the rule space by parameter
    name: every shared parameter keeps its physical value, P1's second column is dropped."""
    from semiquad_jax.design.penalty.warmstart import closing_warm_start, to_space

    rule = DesignSpace(3, "medium", "rigid")
    relaxed = DesignSpace(3, "medium", "rigid", hzd_closing=False)
    assert set(relaxed.names) - set(rule.names) == {f"P1[q{j},1]" for j in range(2, 6)}
    z = jax.vmap(relaxed.random_start)(jax.random.split(jax.random.PRNGKey(4), 3))
    mapped = to_space(relaxed, rule, z)
    x_rel, x_rule = (
        np.asarray(jax.vmap(relaxed.to_physical)(z)),
        np.asarray(jax.vmap(rule.to_physical)(mapped)),
    )
    for i, name in enumerate(rule.names):
        np.testing.assert_allclose(x_rule[:, i], x_rel[:, relaxed.names.index(name)], rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="lacks"):
        to_space(rule, relaxed, mapped)
    with pytest.raises(ValueError, match="hzd_closing"):
        closing_warm_start(relaxed, jax.random.split(jax.random.PRNGKey(0), 2))
    with pytest.raises(ValueError, match="schedule"):
        closing_warm_start(rule, jax.random.split(jax.random.PRNGKey(0), 2), schedule=())


@pytest.mark.parametrize("degree", [4, 5])
def test_elevated_seed_is_the_same_gait_at_higher_degree(degree):
    """The bundled degree-3 gait, elevated and packed as a seed of a degree-n space (closing rule
    included), is the same cycle on the fast path: θ̇0, phase times, positive work and the
    equality residuals agree to rounding, and no parameter was clipped by the boxes."""
    from semiquad_jax.design.penalty.multistart import seed_starts

    gait = load_gait(DATA / "rigid_medium_deg3.json")
    base = DesignSpace(3, "medium", "rigid")
    ref = jax.device_get(base.cycle(base.to_gait(base.from_gait(gait))))
    space = DesignSpace(degree, "medium", "rigid")
    z, info = seed_starts(space, [gait])
    assert info["count"] == 1 and info["degrees"] == [3] and info["max_clip"] < 1e-12
    got = jax.device_get(space.cycle(space.to_gait(z[0])))
    for key in ("thetadot0", "phase_times", "work_positive", "T_tot"):
        np.testing.assert_allclose(got[key], ref[key], rtol=1e-10, atol=1e-12)
    assert abs(float(got["periodicity"])) < 1e-9 and abs(float(got["stop_residual_3"])) < 1e-9
    with pytest.raises(ValueError, match="degree 5 > the space's 4"):
        seed_starts(DesignSpace(4, "medium", "rigid"), [gait.elevated(5)])


def test_published_gait_repacked_at_its_stops_is_the_same_cycle(thesis_gaits_file):
    """The thesis gait 2_velocity_small stops before its interval ends θe¹, θe³; re-written with
    the same curves ending at the stops (`stops_at_interval_ends`) it is the same cycle in the
    simulator of record, and packed into the thesis-mode design space its fast-path cycle is the
    simulator's (stop residual 0, T_tot and θ̇ after the cycle), which the gait as published is not."""
    from semiquad_jax.design.verify import stops_at_interval_ends

    gait = load_gait(thesis_gaits_file, "2_velocity_small")
    sol = simulate_reduced(gait, config=verify_config("thesis"))
    repacked, info = stops_at_interval_ends(gait, "thesis")
    ends = np.asarray(sol.phases.theta_end)[[0, 2]]
    np.testing.assert_allclose(info["stops"], ends, atol=1e-14)
    assert np.min(np.abs(ends - np.array([float(gait.theta_e1), float(gait.theta_e3)]))) > 0.05
    assert info["dT"] < 1e-10 and info["dthetadot"] < 1e-10
    space = DesignSpace(2, "small", "thesis", c1=False)
    for g, same in ((repacked, True), (gait, False)):
        fast = jax.device_get(space.cycle(space.to_gait(space.from_gait(g))))
        agree = (
            abs(float(fast["stop_residual_3"])) < 1e-9
            and abs(float(fast["T_tot"]) - float(sol.total_time)) < 1e-8
            and abs(float(fast["periodicity"]) - float(np.asarray(sol.periodicity_residual)[1])) < 1e-8
        )
        assert agree == same
    with pytest.raises(ValueError, match="fails in phase"):
        stops_at_interval_ends(gait, "rigid")  # the published gaits fall under the rigid impact


def test_phase_three_speed_profile_starts_from_its_stop():
    """Off the stop equality (r₃ ≠ 0) the fast path takes phase 3's speed profile from its rest
    end: θ̇² = 0 at θ*₃ and the mismatch at the phase start, where it is harmless.  Integrated
    forward from θ̇⁺ instead, r₃ sits at the stop, where θ̇² ≈ c w², and the cycle time's
    gradient grows by orders of magnitude (10³ on the thesis gait); here it stays that of the
    gait on the equality, whose cycle time the perturbation barely changes."""
    gait = load_gait(DATA / "rigid_medium_deg3.json")
    space = DesignSpace(3, "medium", "rigid")
    z = space.from_gait(gait)
    j = space.names.index("P3[q2,2]")
    cycle = jax.jit(lambda zz: space.cycle(space.to_gait(zz)))  # one compile, not op by op
    base = jax.device_get(cycle(z))
    for dz in (1e-3, -1e-3):
        zp = z.at[j].add(dz)
        f = jax.device_get(cycle(zp))
        assert abs(float(f["stop_residual_3"])) > 1e-5  # off the equality
        assert float(f["samples"]["y"][2, 0]) == 0.0
        # θ̇² at the phase start is S₃(θ*₃) = θ̇⁺²(1 − r₃), not the impact's θ̇⁺².
        rate_p, r3 = float(f["thetadot_plus"][0]), float(f["stop_residual_3"])
        np.testing.assert_allclose(f["samples"]["y"][2, -1], rate_p**2 * (1 - r3), rtol=1e-9)
        assert abs(float(f["T_tot"]) - float(base["T_tot"])) < 1e-3
    g = jax.jit(jax.grad(lambda zz: space.cycle(space.to_gait(zz))["T_tot"]))(z)
    assert float(jnp.max(jnp.abs(g))) < 20.0
