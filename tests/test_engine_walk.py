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
from semiquad_jax.engine.run import prepare  # noqa: E402
from semiquad_jax.engine.walk import nominal_cycle  # noqa: E402

DATA = Path(sq.__file__).parent / "data"
RIGID = DATA / "rigid_medium_deg3.json"


# (gait, μ, bound on |Δt| [s], on max |Δq| [rad], on ‖Δx‖), measured values in the docstring.
FIRST_IMPACT = [
    pytest.param(RIGID, 2.0, 2e-3, 1.5e-3, 0.5, id="bundled-mu2"),
    pytest.param(DATA / "realisable_medium_deg3.json", 0.7, 1e-3, 8e-3, 1.8, id="realisable-mu0.7"),
]


@pytest.mark.parametrize("path, mu, dt_bound, dq_bound, dx_bound", FIRST_IMPACT)
def test_first_impact_matches_the_toolkits_full_model(path, mu, dt_bound, dq_bound, dx_bound):
    """Constraint PD from the nominal start to the first (front-foot) impact, in MuJoCo and in the
    toolkit's 10-state model (pinned stance foot, rigid floor).  The toolkit's full model under the
    constraint PD started on the orbit stays on it (tests/test_full.py; both gaits are HZD-invariant,
    so the nominal orbit is its exact solution), so its pre-impact state is the nominal one, taken
    here from the reduced solution without compiling the full simulator.  Measured (5 physics steps
    per law call): bundled gait at μ = 2 (at μ = 0.7 it needs friction ratios up to 0.98 and slides
    11 mm, the point of the MuJoCo study, not of this test): impact 0.7 ms late, configuration within
    6e-4 rad, ‖Δx‖ = 0.24; realisable gait at μ = 0.7: impact 0.07 ms late, configuration within
    3.9e-3 rad, ‖Δx‖ = 0.92 (rates within 0.76 rad/s: the compliant contact and a 1.1 mm slip).
    The bounds are about twice these."""
    if not Path(path).exists():
        pytest.skip(f"{Path(path).name} is not bundled")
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
    code = cli.main(["mujoco", str(RIGID), "--law", "pd", "--steps", "1", "--json"])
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
    instead of jumping by the unloaded links' spin (0.35 rad/s on the realisable gait)."""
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
    assert normal[free] == 0.0 and jump[free] > 0.2
    assert normal[pressed] > 50.0 and jump[pressed] < 0.05


@pytest.mark.parametrize(
    "kwargs, message",
    [({"initial_sink": -1e-3}, "initial_sink"), ({"law_switch": "late"}, "law_switch")],
)
def test_walk_settings_reject_bad_values(kwargs, message):
    with pytest.raises(ValueError, match=message):
        WalkSettings(**kwargs)


@pytest.mark.slow
def test_sdp_walks_with_the_pd_outside_single_support(tmp_path, capsys):
    """The SDP law of a controller with q_I = 0.1 walks 3 steps in MuJoCo when the constraint PD
    takes over outside single support (the default) and falls within them when the SDP law acts
    throughout (`--support same`): its integral-of-motion feedback chatters at the torque limit
    while the landed foot and the trailing foot share the floor."""
    gait = str(DATA / "realisable_medium_deg3.json")
    ctrl = tmp_path / "ctrl"
    argv = ["control", gait, "--out", str(ctrl), "--weights", "0.1", "100", "1", "0.01", "--json"]
    assert cli.main(argv) == 0
    capsys.readouterr()
    runs = {}
    for support in ("pd", "same"):
        argv = ["mujoco", gait, "--controller", str(ctrl), "--law", "sdp", "--steps", "3"]
        assert cli.main([*argv, "--support", support, "--json"]) == 0
        runs[support] = json.loads(capsys.readouterr().out)
    assert runs["pd"]["survived"] and runs["pd"]["steps_walked"] == 3
    assert runs["pd"]["support_law"] == "pd" and runs["same"]["support_law"] == "sdp"
    assert not runs["same"]["survived"]
