"""A toolkit law driving MuJoCo (issue 13, items 2–3): one controlled step against the toolkit's
full model, and the CLI on a tiny budget."""

import json
from pathlib import Path

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

import semiquad_jax as sq  # noqa: E402
from semiquad_jax import cli  # noqa: E402
from semiquad_jax.engine import WalkSettings, walk  # noqa: E402
from semiquad_jax.engine.mjcf import ContactSettings  # noqa: E402
from semiquad_jax.engine.run import prepare  # noqa: E402
from semiquad_jax.engine.walk import nominal_cycle  # noqa: E402

DATA = Path(sq.__file__).parent / "data"
RIGID = DATA / "rigid_medium_deg3.json"


# (gait, μ, bound on |Δt| [s], on max |Δq| [rad], on ‖Δx‖), measured values in the docstring.
FIRST_IMPACT = [
    pytest.param(RIGID, 2.0, 2e-3, 1.5e-3, 1.2, id="bundled-mu2"),
    pytest.param(DATA / "realisable_medium_deg3.json", 0.7, 1e-3, 3e-3, 0.5, id="realisable-mu0.7"),
]


@pytest.mark.parametrize("path, mu, dt_bound, dq_bound, dx_bound", FIRST_IMPACT)
def test_first_impact_matches_the_toolkits_full_model(path, mu, dt_bound, dq_bound, dx_bound):
    """Constraint PD from the nominal start to the first (front-foot) impact, in MuJoCo and in the
    toolkit's 10-state model (pinned stance foot, rigid floor).  The toolkit's full model under the
    constraint PD started on the orbit stays on it (tests/test_full.py; both gaits are HZD-invariant,
    so the nominal orbit is its exact solution), so its pre-impact state is the nominal one, taken
    here from the reduced solution without compiling the full simulator.  Measured (the default
    contact, 5 physics steps per law call): bundled gait at μ = 2 (at μ = 0.7 it needs friction
    ratios up to 0.98 and slides 11 mm, the point of the MuJoCo study, not of this test): impact
    0.98 ms late, configuration within 6.1e-4 rad, ‖Δx‖ = 0.56 (rates within 0.45 rad/s);
    realisable gait at μ = 0.7: impact 0.08 ms early, configuration within 1.3e-3 rad, ‖Δx‖ = 0.23
    (rates within 0.2 rad/s; slips 0.36 and 0.29 mm).  The bounds are about twice these."""
    sol, law = prepare(sq.load_gait(path), "pd")
    _, pre_impact, _, _ = nominal_cycle(sol, sq.RobotParams())
    x_ref = pre_impact[0]
    t_ref = float(sol.phases.duration[0] + sol.phases.duration[1])
    res = walk(sol, law, settings=WalkSettings(steps=1, stop_after_impacts=1), friction=mu)
    assert res.survived and len(res.impacts) == 1
    impact = res.impacts[0]
    x = np.asarray(impact["state"])
    assert impact["foot"] == "front"
    assert abs(impact["t"] - t_ref) < dt_bound
    assert np.max(np.abs(x[:5] - x_ref[:5])) < dq_bound
    assert np.linalg.norm(x - x_ref) < dx_bound
    assert res.peak_torque <= 40.0


def test_cli_mjcf_writes_a_model_mujoco_loads(tmp_path, capsys):
    out = tmp_path / "semiquad.xml"
    assert cli.main(["mjcf", "--out", str(out)]) == 0
    m = mujoco.MjModel.from_xml_path(str(out))
    assert (m.nq, m.nv, m.nu) == (7, 7, 4)
    assert mujoco.mj_getTotalmass(m) == pytest.approx(13.838)


def test_cli_mujoco_one_step_json(capsys):
    gait = DATA / "realisable_medium_deg3.json"
    code = cli.main(["mujoco", str(gait), "--law", "pd", "--steps", "1", "--json"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    for key in (
        "survived",
        "steps_walked",
        "mean_speed",
        "nominal_speed",
        "step_length_error_mm",
        "max_slip_mm",
        "max_friction_ratio",
        "min_normal_force",
        "peak_torque",
        "steps",
    ):
        assert key in out
    assert out["survived"] and out["steps_walked"] == 1 and len(out["steps"]) == 1
    step = out["steps"][0]
    assert [imp["foot"] for imp in step["impacts"]] == ["front", "hind"]
    assert step["period"] == pytest.approx(out["nominal_period"], rel=0.05)
    assert out["peak_torque"] <= 40.0 + 1e-12


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--law", "sdp"], "needs a controller"),
        (["--law", "pd", "--mu", "-1"], "mu"),
        (["--law", "pd", "--floor", "0.5"], "floor"),
        (["--law", "pd", "--steps", "0"], "steps"),
    ],
)
def test_cli_mujoco_bad_input(argv, message, capsys):
    assert cli.main(["mujoco", str(RIGID), *argv]) == 2
    assert message in capsys.readouterr().err


def test_initial_sink_gives_contact_from_the_first_physics_step():
    """The nominal start has both feet exactly on the floor, where MuJoCo's contact does not act
    yet: with no sink the first physics step is a free fall (no normal force on the stance foot),
    with the default 20 µm both feet carry the robot from the first step, and θ̇ keeps its value
    instead of jumping by the unloaded links' spin (0.18 rad/s in the 0.05 ms step on the
    realisable gait, 0.35 rad/s in a 0.1 ms one)."""
    from semiquad_jax import full
    from semiquad_jax.engine.contact import foot_forces
    from semiquad_jax.engine.mapping import mujoco_state, mujoco_torque, toolkit_state
    from semiquad_jax.engine.mjcf import LEGS, build_model

    params = sq.RobotParams()
    sol, _ = prepare(sq.load_gait(DATA / "realisable_medium_deg3.json"), "pd")
    x0 = np.asarray(full.nominal_start(sol))
    z0 = np.array([x0[0], x0[5]])
    u0 = np.asarray(full.NominalTorque()(params, 0, sol.phases.curve(0), 0.0, x0[:5], x0[5:], z0))
    normal, jump = {}, {}
    for sink in (0.0, WalkSettings().initial_sink):
        m = build_model(params)
        d = mujoco.MjData(m)
        d.qpos[:], d.qvel[:] = mujoco_state(params, x0[:5], x0[5:], "hind", 0.0)
        d.qpos[1] -= sink
        d.ctrl[:] = mujoco_torque(u0, "hind")
        mujoco.mj_step(m, d)
        feet = {leg: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{leg}_foot") for leg in LEGS}
        normal[sink] = foot_forces(mujoco, m, d, feet, np.zeros(6)).normal["hind"]
        jump[sink] = abs(toolkit_state(d.qpos, d.qvel, "hind")[1][0] - x0[5])
    free, pressed = normal
    assert normal[free] == 0.0 and jump[free] > 0.1
    assert normal[pressed] > 50.0 and jump[pressed] < 0.05


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"initial_sink": -1e-3}, "initial_sink"),
        ({"law_switch": "late"}, "law_switch"),
        ({"max_slip": 0.0}, "max_slip"),
        ({"law_backend": "c"}, "law_backend"),
    ],
)
def test_walk_settings_reject_bad_values(kwargs, message):
    with pytest.raises(ValueError, match=message):
        WalkSettings(**kwargs)


def test_landing_foot_does_not_bounce_with_the_default_contact():
    """With the contact of docs/model.md §13 (solref (0.002, 1), r = 1.5 mm, dt = 1e-4 s) the front
    foot bounces off the floor at its landing (on for ~8 ms, then off for ~11 ms, under any law:
    here the constraint PD), and every step came out 5–10 mm long; with the defaults (solref
    (0.0003, 2), r = 0.5 mm, dt = 5e-5 s) it lands once and stays."""
    sol, law = prepare(sq.load_gait(DATA / "realisable_medium_deg3.json"), "pd")
    old = ContactSettings(timestep=1e-4, solref=(0.002, 1.0), foot_radius=0.0015)
    front = {}
    for name, contact in (("old", old), ("default", ContactSettings())):
        settings = WalkSettings(steps=1, stop_after_impacts=2)
        res = walk(sol, law, contact=contact, settings=settings)
        assert len(res.impacts) == 2, res.failure
        front[name] = [s for s in res.stances if s["leg"] == "front" and s["t_on"] > 0.1]
    assert len(front["old"]) >= 2 and front["old"][0]["t_off"] - front["old"][0]["t_on"] < 0.03
    assert len(front["default"]) == 1


@pytest.mark.slow
def test_sdp_walks_within_the_must_show_bounds(tmp_path, capsys):
    """The SDP law of a controller with q_I = 0.1 and the PD's output stiffness (q_y = 1600,
    q_ẏ = 8) walks 3 steps in MuJoCo at μ = 0.7, each step within 2 mm of the toolkit's step length
    and 5 % of its period, slip below 1 mm a stance (20 steps: README "MuJoCo")."""
    gait = str(DATA / "realisable_medium_deg3.json")
    ctrl = tmp_path / "ctrl"
    argv = ["control", gait, "--out", str(ctrl), "--weights", "0.1", "1600", "8", "0.01", "--json"]
    assert cli.main(argv) == 0
    capsys.readouterr()
    argv = ["mujoco", gait, "--controller", str(ctrl), "--law", "sdp", "--steps", "3", "--json"]
    assert cli.main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["survived"] and out["steps_walked"] == 3 and out["support_law"] == "sdp"
    for step in out["steps"]:
        assert abs(step["step_length"] - out["nominal_step_length"]) < 2e-3
        assert step["period"] == pytest.approx(out["nominal_period"], rel=0.05)
    assert out["max_slip_mm"] < 1.0


def test_a_non_finite_torque_ends_the_walk_with_a_clear_failure():
    import equinox as eqx
    import jax.numpy as jnp

    class Broken(eqx.Module):
        def __call__(self, params, k, curve, t, q, qdot, z):
            return jnp.where(t > 0.01, jnp.nan, 0.0) * jnp.ones(4)

    sol, _ = prepare(sq.load_gait(DATA / "realisable_medium_deg3.json"), "pd")
    res = walk(sol, Broken(), settings=WalkSettings(steps=1))
    assert not res.survived and "non-finite torque in phase 1" in res.failure


def test_mujoco_cli_accepts_every_gain_of_a_controller():
    """`--law sdp_polished` (the SDP's H polished by Riccati sweeps) is a choice of both CLIs."""
    from semiquad_jax.control.controller import GAIN_LAWS, LAWS
    from semiquad_jax.engine.run import LAWS as MUJOCO_LAWS

    assert set(GAIN_LAWS) <= set(LAWS) and set(MUJOCO_LAWS) == set(LAWS)


def test_quiet_periods_and_their_replay_reproduce_the_step_by_step_loop():
    """A control period stepped at once (``mj_step`` with ``nstep``) and replayed step by step
    where it holds an event gives the events of the loop that looks after every physics step
    (`every_step`): the same impacts at the same times and states, the same stances."""
    sol, law = prepare(sq.load_gait(DATA / "realisable_medium_deg3.json"), "pd")
    runs = [
        walk(sol, law, settings=WalkSettings(steps=1, stop_after_impacts=2, every_step=every))
        for every in (False, True)
    ]
    fast, slow = runs
    assert len(fast.impacts) == len(slow.impacts) == 2
    for a, b in zip(fast.impacts, slow.impacts, strict=True):
        assert a["t"] == b["t"] and a["foot"] == b["foot"]
        np.testing.assert_array_equal(a["state"], b["state"])
    assert [(s["leg"], s["t_on"], s["t_off"]) for s in fast.stances] == [
        (s["leg"], s["t_on"], s["t_off"]) for s in slow.stances
    ]


def test_a_stance_foot_sliding_past_the_limit_fails_the_walk_as_slipped():
    """On a floor of μ = 0.1 the constraint PD's stance foot slides away (the realisable gait needs
    friction ratios up to 0.7): the walk ends as slipped, past the limit, in the first stance; at
    μ = 0.7 the same walk slides below a millimetre and walks its cycle."""
    sol, law = prepare(sq.load_gait(DATA / "realisable_medium_deg3.json"), "pd")
    settings = WalkSettings(steps=1, max_slip=0.005)
    res = walk(sol, law, settings=settings, friction=0.1)
    assert not res.survived and res.failure.startswith("slipped: the hind foot slid"), res.failure
    assert res.failed_phase in (1, 2)
    assert max(s["slip_mm"] for s in res.stances if s["leg"] == "hind") > 5.0
    grip = walk(sol, law, settings=settings, friction=0.7)
    assert grip.survived and grip.summary()["max_slip_mm"] < 1.0
