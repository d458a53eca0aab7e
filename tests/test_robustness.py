"""The batched robustness measurement (control.robustness): its grid, half-widths, verdicts and
bad input; the batched runs against the one-at-a-time closed loop (slow: builds a controller)."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from semiquad_jax import cli, full
from semiquad_jax.control import closed_loop as cl
from semiquad_jax.control import robustness as rb
from semiquad_jax.hybrid import SimConfig
from semiquad_jax.params import RobotParams


def test_parse_axis_reads_name_and_range():
    assert rb.parse_axis("thetadot=-0.4:0.4:17") == ("thetadot", -0.4, 0.4, 17)
    assert rb.parse_axis("-0.01:0.01:9", "floor") == ("floor", -0.01, 0.01, 9)
    assert rb.parse_axis("q2=0:0:1") == ("q2", 0.0, 0.0, 1)


@pytest.mark.parametrize(
    "spec, needle",
    [
        ("speed=-1:1:3", "unknown name 'speed'"),
        ("thetadot=-1:1", "expected LO:HI:N"),
        ("thetadot", "expected NAME=LO:HI:N"),
        ("thetadot=a:1:3", "must be numbers"),
        ("thetadot=-1:1:0", "must be >= 1, got 0"),
        ("thetadot=-1:1:-4", "must be >= 1, got -4"),
        ("thetadot=1:-1:3", "need LO <= HI"),
        ("thetadot=-1:1:1", "LO = HI for one point"),
        ("thetadot=-inf:1:3", "must be finite"),
        ("floor=-0.2:0.2:3", "below 0.1 m"),
    ],
)
def test_parse_axis_rejects_bad_specs_naming_them(spec, needle):
    with pytest.raises(ValueError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        rb.parse_axis(spec)


def test_default_grid_is_thetadot_by_floor():
    axes = rb.grid_axes()
    assert [a.name for a in axes] == ["thetadot", "floor"]
    assert len(axes[0].values) == 17 and len(axes[1].values) == 9
    assert axes[0].values[8] == 0.0 and axes[1].values[4] == 0.0  # zero on both axes
    assert axes[1].values[0] == pytest.approx(-0.01) and axes[0].values[-1] == pytest.approx(0.4)


def test_grid_rejects_no_axis_and_too_many_points():
    with pytest.raises(ValueError, match="at least one axis"):
        rb.grid_axes({}, None)
    with pytest.raises(ValueError, match="at most"):
        rb.grid_axes({"thetadot": (-1, 1, 100), "theta": (-1, 1, 100)}, None)


def _axes(*specs):
    return [rb.GridAxis(name, np.asarray(values, dtype=float)) for name, values in specs]


def test_half_widths_walk_out_from_the_centre():
    axes = _axes(("thetadot", [-0.2, -0.1, 0.0, 0.1, 0.2]))
    hw = rb.half_widths(axes, np.array([False, True, True, True, False]))
    assert hw["thetadot"] == {"plus": 0.1, "plus_bounded": True, "minus": -0.1, "minus_bounded": True}
    # A hole beyond the first failure does not extend the basin; the grid's end is "unbounded".
    hw = rb.half_widths(axes, np.array([True, False, True, True, True]))
    assert hw["thetadot"] == {"plus": 0.2, "plus_bounded": False, "minus": 0.0, "minus_bounded": True}
    hw = rb.half_widths(axes, np.array([True, True, False, True, True]))
    assert hw["thetadot"]["plus"] == 0.0 and hw["thetadot"]["minus"] == 0.0


def test_half_widths_of_a_2d_grid_hold_the_other_axis_at_zero():
    axes = _axes(("thetadot", [-0.1, 0.0, 0.1]), ("floor", [-0.01, 0.0, 0.01]))
    alive = np.array([[False, True, True], [True, True, False], [True, True, True]])
    hw = rb.half_widths(axes, alive)
    # θ̇ line at floor 0: all three survive; floor line at θ̇ 0: −0.01, 0 survive, +0.01 falls.
    assert hw["thetadot"]["minus"] == -0.1 and hw["thetadot"]["plus"] == 0.1
    assert not hw["thetadot"]["plus_bounded"]
    assert hw["floor"] == {"plus": 0.0, "plus_bounded": True, "minus": -0.01, "minus_bounded": False}


def _fake_run(q, phases=4, samples=3, status=0, failed_phase=0):
    """A FullSolution whose every sample is configuration `q` at rest with zero torque."""
    x = jnp.concatenate([jnp.asarray(q, dtype=float), jnp.zeros(5)])
    grid = jnp.broadcast_to(x, (phases, samples, 10))
    zeros = jnp.zeros(phases)
    return full.FullSolution(
        status=jnp.asarray(status),
        failed_phase=jnp.asarray(failed_phase),
        cycles_completed=jnp.asarray(phases // 4),
        duration=zeros,
        x_start=grid[:, 0],
        x_end=grid[:, -1],
        phase_status=jnp.zeros(phases, dtype=int),
        t_grid=jnp.zeros((phases, samples)),
        x_grid=grid,
        u_grid=jnp.zeros((phases, samples, 4)),
        max_abs_torque=jnp.asarray(0.0),
        x_final=x,
        contact_impulses=jnp.zeros((phases, 2)),
    )


def test_verdict_names_a_hip_on_the_floor_and_keeps_the_thesis_mode_verdict():
    params = RobotParams()
    lying = jnp.array([0.05, 0.0, 0.0, 0.0, 0.0])  # the chain almost flat along the floor
    assert float(jnp.min(full.model.joint_positions(params, lying)[1:5, 1])) > 0  # just above it
    down = jnp.array([-0.05, 0.0, 0.0, 0.0, 0.0])  # the same, tilted below
    code, phase = cl.verdict(params, SimConfig.for_impact("rigid"), _fake_run(down))
    assert cl.VERDICTS[int(code)] == "knee_or_hip_on_floor" and int(phase) == 1
    code, phase = cl.verdict(params, SimConfig.for_impact("thesis"), _fake_run(down))
    assert cl.VERDICTS[int(code)] == "survived" and int(phase) == 0


def test_verdict_at_rest_upright_survives_and_a_simulator_failure_is_named():
    params = RobotParams()
    # Standing still: q1 = π/2 (stance shank vertical), the rest straight up: the weight on the foot.
    upright = jnp.array([jnp.pi / 2, 0.0, 0.0, 0.0, 0.0])
    code, phase = cl.verdict(params, SimConfig.for_impact("rigid"), _fake_run(upright))
    assert cl.VERDICTS[int(code)] == "survived" and int(phase) == 0
    run = _fake_run(upright, status=int(full.Status.NO_IMPACT), failed_phase=2)
    code, phase = cl.verdict(params, SimConfig.for_impact("rigid"), run)
    assert cl.VERDICTS[int(code)] == "no_impact" and int(phase) == 2


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--errors", "speed=0:1:3"], "--errors: grid axis 'speed=0:1:3': unknown name 'speed'"),
        (
            ["--errors", "thetadot=-0.1:0.1:0"],
            "--errors: grid axis thetadot: the number of points must be >= 1",
        ),
        (["--floor", "0.01:-0.01:3"], "--floor: grid axis floor: need LO <= HI"),
        (["--cycles", "0"], "--cycles must be >= 1, got 0"),
        ([], "--law default needs --controller CTRL"),
    ],
)
def test_robustness_bad_input_is_one_line(capsys, extra, needle):
    argv = ["robustness", "bundled_gait_unused.json", *extra]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1


@pytest.fixture(scope="module")
def rigid_start():
    """The bundled realisable gait's phase-1 constraint and its nominal start state."""
    from pathlib import Path

    from semiquad_jax.gait import load_gait
    from semiquad_jax.hybrid import simulate_reduced

    path = Path(__file__).resolve().parents[1] / "semiquad_jax" / "data" / "realisable_medium_deg3.json"
    params = RobotParams()
    sol = simulate_reduced(load_gait(path), params, SimConfig.for_impact("rigid", grid=0))
    assert int(sol.status) == 0
    x = full.nominal_start(sol)
    return params, sol.phases.curve(0), x[:5], x[5:]


def _stance_margins(params, q, qdot, u, mu, n_min):
    qdd = full.model.forward_dynamics(params, q, qdot, u)
    f_t, f_n = full.model.stance_foot_force(params, q, qdot, qdd)
    return np.array([f_n - n_min, mu * f_n - abs(f_t), params.torque_limit - float(jnp.max(jnp.abs(u)))])


def test_contact_aware_feedback_keeps_the_stance_foot_planted(rigid_start):
    """A feedback that would pull the stance foot off the floor or out of the friction cone is
    scaled back to the constraint's edge; a small one passes unchanged."""
    from semiquad_jax.control.transverse import feedback_linearising_torque

    params, curve, q, qdot = rigid_start
    mu, n_min = 0.6, 5.0
    z = jnp.zeros((4, 3))
    law = cl.TransverseFeedback(z, z, z, z, jnp.zeros((4, 3, 4, 9)), (mu, n_min))
    for v in (jnp.array([400.0, -400.0, 400.0, -400.0]), jnp.array([-300.0, 300.0, 300.0, -300.0])):
        plain = feedback_linearising_torque(params, curve, q, qdot, v)
        assert np.min(_stance_margins(params, q, qdot, plain, mu, n_min)) < 0  # the test bites
        u = law._contact_aware(params, curve, q, qdot, v)
        m = _stance_margins(params, q, qdot, u, mu, n_min)
        assert np.min(m) > -1e-7 and np.min(m) < 1e-6  # on the edge of the binding constraint
        u0 = feedback_linearising_torque(params, curve, q, qdot, jnp.zeros(4))
        s = float(jnp.linalg.norm(u - u0) / jnp.linalg.norm(plain - u0))
        assert 0 < s < 1 and np.allclose(u - u0, s * (plain - u0), atol=1e-9)  # along the feedback
    small = jnp.array([1e-3, -1e-3, 2e-3, 0.0])
    np.testing.assert_allclose(
        law._contact_aware(params, curve, q, qdot, small),
        feedback_linearising_torque(params, curve, q, qdot, small),
        rtol=0,
        atol=1e-12,
    )


def test_contact_aware_feedback_is_the_two_evaluation_form(rigid_start):
    """The law evaluates M, h, N and ℛ once and scales the affine parts; the same torques as the
    direct form (both torques by feedback_linearising_torque, both accelerations by
    forward_dynamics) on states and feedbacks where the scaling binds and where it does not."""
    from semiquad_jax.control.transverse import feedback_linearising_torque

    params, curve, q, qdot = rigid_start
    mu, n_min = 0.6, 5.0

    def direct(q, qdot, v):
        u0 = feedback_linearising_torque(params, curve, q, qdot, jnp.zeros(4))
        u1 = feedback_linearising_torque(params, curve, q, qdot, v)

        def margins(u):
            qdd = full.model.forward_dynamics(params, q, qdot, u)
            f_t, f_n = full.model.stance_foot_force(params, q, qdot, qdd)
            lim = params.torque_limit
            return jnp.concatenate(
                [jnp.stack([f_n - n_min, mu * f_n - f_t, mu * f_n + f_t]), lim - u, lim + u]
            )

        c0, c1 = margins(u0), margins(u1)
        binding = (c0 >= 0) & (c1 < 0)
        s = jnp.clip(jnp.min(jnp.where(binding, c0 / jnp.where(binding, c0 - c1, 1.0), 1.0)), 0.0, 1.0)
        return u0 + s * (u1 - u0), s

    z = jnp.zeros((4, 3))
    law = cl.TransverseFeedback(z, z, z, z, jnp.zeros((4, 3, 4, 9)), (mu, n_min))
    rng = np.random.default_rng(3)
    scales = []
    for i in range(12):
        dq, dqd = rng.normal(scale=0.02, size=5), rng.normal(scale=0.1, size=5)
        v = jnp.asarray(rng.normal(scale=300.0 if i % 2 else 0.3, size=4))
        expected, s = direct(q + dq, qdot + dqd, v)
        got = law._contact_aware(params, curve, q + dq, qdot + dqd, v)
        np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9 * float(jnp.max(jnp.abs(expected))))
        scales.append(float(s))
    assert min(scales) < 1.0 and max(scales) == 1.0  # both cases occur


@pytest.mark.slow
def test_measure_gains_is_measure_of_each_gain(rigid_start):
    """Each of 3 gains measured on one grid gives each point the verdict, phase and final error of
    its closed loop run alone (closed_loop.run_cycles, no batch), and `measure` of that gain's law
    gives the same basin."""
    from pathlib import Path

    from semiquad_jax.control import riccati as ric
    from semiquad_jax.control.transverse import linearise_orbit
    from semiquad_jax.gait import load_gait
    from semiquad_jax.hybrid import simulate_reduced

    params = RobotParams()
    path = Path(__file__).resolve().parents[1] / "semiquad_jax" / "data" / "realisable_medium_deg3.json"
    sol = simulate_reduced(load_gait(path), params, SimConfig.for_impact("rigid", grid=0))
    tm = linearise_orbit(sol, params, SimConfig.for_impact("rigid", grid=0), samples=9)
    lqr = ric.pointwise_lqr(tm)
    gains = [lqr, 0.5 * lqr, np.zeros_like(lqr)]
    axes = _axes(("thetadot", [-0.1, 0.1]))
    config = SimConfig.for_impact("rigid", grid=16)
    limits = (0.6, 5.0)
    batched = rb.measure_gains(sol, tm, gains, axes, 2, params, config, limits)
    assert len(batched) == 3
    for gain, got in zip(gains, batched, strict=True):
        law = cl.feedback_law(tm, gain, limits)
        for p in got["points"]:
            alone = cl.run_cycles(sol, tm, law, params, config, {"thetadot": p["thetadot"]}, cycles=2)
            assert (p["survived"], p["verdict"]) == (alone["survived"], alone["verdict"])
            assert p["failed_phase"] == (alone["verdict_phase"] or None)
            if p["survived"]:
                assert p["final_error"] == pytest.approx(alone["final_error"], rel=1e-6, abs=1e-9)
        single = rb.measure(sol, tm, law, axes, 2, params, config)
        for key in ("half_widths", "surviving_fraction", "verdict_counts"):
            assert single[key] == got[key], key
    verdicts = {p["verdict"] for r in batched for p in r["points"]}
    assert len(verdicts) > 2  # the lanes end differently: a mix-up of lanes would show


def test_verdict_leaves_the_double_support_instants_out_of_the_stance_checks():
    """At a lift phase's first instant and a swing phase's touchdown both feet are on the floor: a
    stance force below zero there alone is no fall; the same force at any other sample is."""
    params = RobotParams()
    tilted = jnp.array([1.2, 0.0, 0.0, 0.0, 0.0])  # a straight chain leaning forward, at rest
    # A torque that pulls the stance foot off the floor (found, not assumed: the largest unloading).
    candidates = [s * 400.0 * jnp.eye(4)[j] for j in range(4) for s in (1.0, -1.0)]
    forces = [float(cl._stance_checks(params, tilted, jnp.zeros(5), u)[0]) for u in candidates]
    pull = candidates[int(np.argmin(forces))]
    assert min(forces) < 0
    run = _fake_run(tilted)
    code, _ = cl.verdict(params, SimConfig.for_impact("rigid"), run)
    assert cl.VERDICTS[int(code)] == "survived"  # zero torque: the foot stays loaded, no slip
    cases = [(0, 0, "survived"), (2, 0, "survived"), (1, 2, "survived"), (3, 2, "survived")]
    cases += [(0, 1, "stance_lost"), (1, 0, "stance_lost"), (0, 2, "stance_lost"), (3, 1, "stance_lost")]
    for phase, sample, expected in cases:
        u = run.u_grid.at[phase, sample].set(pull)
        code, at = cl.verdict(params, SimConfig.for_impact("rigid"), eqx.tree_at(lambda r: r.u_grid, run, u))
        assert cl.VERDICTS[int(code)] == expected, (phase, sample)
        assert int(at) == (0 if expected == "survived" else phase + 1)


def _radii(sdp, polished, reference=0.1):
    return {
        "spectral_radius_sdp": sdp,
        "spectral_radius_sdp_polished": polished,
        "spectral_radius_reference": reference,
    }


@pytest.mark.parametrize(
    "sdp, polished, expected",
    [(0.105, 0.1, "sdp"), (0.5, 0.10001, "sdp_polished"), (0.5, 0.2, "reference"), (0.0999, 0.5, "sdp")],
)
def test_default_law_is_the_first_gain_close_to_the_riccati_reference(sdp, polished, expected):
    from semiquad_jax.control.controller import DEFAULT_LAW_TOLERANCE, choose_default_law

    law, reason = choose_default_law(_radii(sdp, polished))
    assert law == expected and reason.startswith(expected)
    assert DEFAULT_LAW_TOLERANCE == 1e-2  # the bound; the cases above straddle it


def test_make_law_resolves_default_and_the_contact_limits_of_the_file():
    from semiquad_jax.control.controller import ControllerError, _diagonal, make_law, resolve_law_name
    from semiquad_jax.control.selection import diagonal_weights

    z = jnp.zeros((4, 3))
    tm = type("TM", (), dict(t=z, theta=z, thetadot=z, y_slope=z, samples=3))()
    gains = {"sdp": np.zeros((4, 3, 4, 9)), "reference": np.ones((4, 3, 4, 9))}
    data = {"default_law": "reference", "stance_limits": [0.6, 5.0]}
    law = make_law("default", tm, gains, data)
    assert law.stance_limits == (0.6, 5.0) and float(law.gain[0, 0, 0, 0]) == 1.0
    assert make_law("sdp", tm, gains, data, contact_aware=False).stance_limits is None
    assert make_law("default", tm, gains, {}).stance_limits is None  # an older file: sdp, plain
    assert isinstance(make_law("default", tm, gains, None), full.ConstraintPD)
    assert resolve_law_name("default", {}) == "sdp" and resolve_law_name("lqr", data) == "lqr"
    with pytest.raises(ControllerError, match="has no 'lqr' gain"):
        make_law("lqr", tm, gains, data)
    assert _diagonal(diagonal_weights(0.1, 1600.0, 8.0, 0.01)) == [0.1, 1600.0, 8.0, 0.01]


def test_select_weights_keeps_the_widest_basin_and_the_first_of_a_tie(monkeypatch):
    """The choice logic on made-up basins (the closed loops themselves are measured elsewhere):
    the θ̇0 half-width's smaller side decides, then the floor's, then the surviving fraction."""
    from semiquad_jax.control import selection

    basins = {  # q_y of each candidate → (θ̇0 minus, plus, floor minus, plus, surviving)
        1600.0: (-0.2, 0.1, -0.005, 0.005, 0.5),
        400.0: (-0.05, 0.3, -0.005, 0.005, 0.9),  # wider on one side only: the smaller side counts
        100.0: (-0.2, 0.1, -0.005, 0.005, 0.6),  # ties stiff on both axes, more survivors: wins
    }

    class Reference:
        def __init__(self, weights):
            self.gain, self.sweeps = float(weights.q[1, 1]), 1

    def fake_measure_gains(sol, tm, gains, axes, cycles, params, config, stance_limits):
        out = []
        for gain in gains:
            lo, hi, flo, fhi, frac = basins[gain]
            hw = {"thetadot": {"minus": lo, "plus": hi}, "floor": {"minus": flo, "plus": fhi}}
            out.append(
                {"half_widths": hw, "surviving_fraction": frac, "verdict_counts": {}, "points": [0] * 9}
            )
        return out

    monkeypatch.setattr(selection, "periodic_riccati", lambda p, tm, a, b, weights: Reference(weights))
    monkeypatch.setattr(selection, "measure_gains", fake_measure_gains)
    monkeypatch.setattr(selection, "feedback_law", lambda tm, gain, limits=None: gain)
    sol = type("Sol", (), {"phases": type("Ph", (), {"theta_end": 0, "thetadot_end": 0})()})()
    cands = {
        "stiff": (0.1, 1600.0, 8.0, 0.01),
        "medium": (1.0, 400.0, 4.0, 0.01),
        "soft": (0.1, 100.0, 1.0, 0.01),
    }
    r = selection.select_weights(None, None, sol, None, candidates=cands, mujoco_steps=0)
    assert r["chosen"] == "soft" and r["weights"] == [0.1, 100.0, 1.0, 0.01]
    assert {n: ref.gain for n, ref in r["references"].items()} == {
        "stiff": 1600.0,
        "medium": 400.0,
        "soft": 100.0,
    }
    assert set(r["candidates"]) == set(cands) and r["candidates"]["medium"]["surviving_fraction"] == 0.9
    # Then each is walked in MuJoCo in the order of its basin (soft, stiff, medium): the first that
    # walks within 5 % of its speed is kept.
    walks = {100.0: (True, 0.12), 1600.0: (False, None), 400.0: (True, -0.02)}

    def fake_check(sol, law, params, steps):
        ok, speed = walks[law]
        return {
            "survived": ok,
            "steps_walked": steps if ok else 3,
            "speed_error": speed,
            "failure": None,
            "seconds": 0.0,
        }

    monkeypatch.setattr(selection, "mujoco_check", fake_check)
    r = selection.select_weights(None, None, sol, None, candidates=cands)
    assert r["chosen"] == "medium" and "soft, stiff, ranked before it by basin, do not" in r["reason"]
    assert [n for n in cands if "mujoco" in r["candidates"][n]] == list(cands)  # all three walked
    walks[100.0] = (True, 0.04)
    r = selection.select_weights(None, None, sol, None, candidates=cands)
    assert r["chosen"] == "soft" and "mujoco" not in r["candidates"]["stiff"]  # the first walks: done
    walks[100.0] = walks[400.0] = (False, None)
    r = selection.select_weights(None, None, sol, None, candidates=cands)
    assert r["chosen"] == "soft" and "no candidate walks" in r["reason"]
    monkeypatch.setattr(selection, "mujoco_check", lambda *a: None)
    assert "not installed" in selection.select_weights(None, None, sol, None, candidates=cands)["reason"]
    basins[100.0] = basins[1600.0]  # an exact tie: the earlier candidate
    r = selection.select_weights(None, None, sol, None, candidates=cands, mujoco_steps=0)
    assert r["chosen"] == "stiff"
    with pytest.raises(ValueError, match="`candidates` is empty"):
        selection.select_weights(None, None, sol, None, candidates={})


def test_estimated_slide_follows_the_analytic_slide():
    """A foot pushed beyond the cone by a constant excess F for T1, then held by spare friction F2:
    it slides ½ (F/m) T1² while pushed and v1² m / (2 F2) while it stops (v1 = F T1 / m); the
    samples outside single support add nothing."""
    m, f, f2, t1 = 2.5, 30.0, 12.0, 0.004
    t = jnp.linspace(0.0, 0.05, 5001)[None, :]
    excess = jnp.where(t < t1, f, -f2)
    v1 = f * t1 / m
    want = 0.5 * f / m * t1**2 + v1**2 * m / (2 * f2)
    single = jnp.ones_like(t, dtype=bool)
    got = float(cl.estimated_slide(t, excess, jnp.full_like(t, m), single)[0])
    assert abs(got - want) < 1e-3 * want, (got, want)
    assert float(cl.estimated_slide(t, excess, jnp.full_like(t, m), ~single)[0]) == 0.0


def test_a_sustained_friction_demand_slips_and_a_short_one_does_not():
    """The verdict's slip is a slide of MAX_SLIDE: a torque whose stance reaction leaves the cone
    for a whole phase slides the foot away (slipped); the same torque at one sample is a blip."""
    params = RobotParams()
    upright = jnp.array([jnp.pi / 2, 0.0, 0.0, 0.0, 0.0])
    candidates = [s * 40.0 * jnp.eye(4)[j] for j in range(4) for s in (1.0, -1.0)]
    demand = [cl._stance_checks(params, upright, jnp.zeros(5), u) for u in candidates]
    pushes = [u for u, d in zip(candidates, demand, strict=True) if d[1] > 0 and d[0] > 0]
    assert pushes  # found, not assumed: a torque whose reaction needs more than μ F_n
    times = jnp.tile(jnp.linspace(0, 0.25, 48), (4, 1))
    base = eqx.tree_at(lambda r: r.t_grid, _fake_run(upright, samples=48), times)
    whole = eqx.tree_at(lambda r: r.u_grid, base, base.u_grid.at[1].set(pushes[0]))
    code, at, slide = cl.verdict_and_slide(params, SimConfig.for_impact("rigid"), whole)
    assert cl.VERDICTS[int(code)] == "slipped" and int(at) == 2 and float(slide) > cl.MAX_SLIDE
    # A moderate demand (20–40 N beyond μ F_n) for one sample (5 ms): a slide of about a millimetre.
    mild = next(
        s * pushes[0]
        for s in np.linspace(0.3, 1.0, 36)
        if float(_excess(params, upright, s * pushes[0])) > 20
    )
    assert float(_excess(params, upright, mild)) < 40
    blip = eqx.tree_at(lambda r: r.u_grid, base, base.u_grid.at[1, 20].set(mild))
    code, at, slide = cl.verdict_and_slide(params, SimConfig.for_impact("rigid"), blip)
    assert cl.VERDICTS[int(code)] == "survived" and 1e-4 < float(slide) < 3e-3, float(slide)
    longer = eqx.tree_at(lambda r: r.u_grid, base, base.u_grid.at[1, 10:40].set(mild))
    code, at, slide = cl.verdict_and_slide(params, SimConfig.for_impact("rigid"), longer)
    assert cl.VERDICTS[int(code)] == "slipped" and int(at) == 2, float(slide)


def _excess(params, q, u):
    return cl._stance_checks(params, q, jnp.zeros(5), u)[1]


def test_a_floor_range_below_zero_is_a_value_not_an_option():
    """`--floor -0.01:0.01:9` (argparse would read the range as an unknown option) and the `=`
    form parse alike; a plain negative bump stays a number."""
    joined = cli._join_negative_ranges(
        ["robustness", "G", "--floor", "-0.01:0.01:9", "--rank-floor", "-5e-3:0:2"]
    )
    assert joined == ["robustness", "G", "--floor=-0.01:0.01:9", "--rank-floor=-5e-3:0:2"]
    assert cli._join_negative_ranges(["closedloop", "--floor", "-0.005"]) == [
        "closedloop",
        "--floor",
        "-0.005",
    ]
