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
