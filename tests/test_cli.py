"""The `semiquad simulate` command: JSON keys, readable summary, one-line errors with exit code 2."""

import json

import pytest

from semiquad_jax import cli

REQUIRED_KEYS = {
    "status",
    "failed_phase",
    "T_tot",
    "phase_times",
    "periodicity_residual",
    "max_abs_torque",
    "min_clearance",
    "step_length",
    "speed",
    "froude",
    "cost_of_transport",
    "torque_squared_per_distance",
    "thetadot_after_impacts",
}


def test_simulate_json_thesis_mode(thesis_gaits_file, capsys):
    rc = cli.main(
        ["simulate", str(thesis_gaits_file), "--id", "2_velocity_small", "--impact", "thesis", "--json"]
    )
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert REQUIRED_KEYS <= set(out)
    assert out["status"] == "ok" and out["failed_phase"] is None
    assert abs(out["T_tot"] - 0.7433) / 0.7433 < 0.02  # published cycle time
    assert set(out["periodicity_residual"]) == {"theta", "thetadot"}
    assert abs(out["step_length"] - 0.0211) < 5e-4  # the thesis's small step
    assert out["speed"] == pytest.approx(out["step_length"] / out["T_tot"])


def test_simulate_json_reports_max_joint_speed_per_joint(thesis_gaits_file, capsys):
    """`max_joint_speed` is a dict by coordinate (θ, q2..q5) of positive speeds [rad/s], θ's at
    least the |θ̇| right after the impacts (grid samples, the phases' first); the text summary
    prints them."""
    argv = ["simulate", str(thesis_gaits_file), "--id", "2_velocity_small", "--impact", "thesis"]
    assert cli.main(argv + ["--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    speeds = out["max_joint_speed"]
    assert list(speeds) == ["theta", "q2", "q3", "q4", "q5"]
    assert all(v > 0 for v in speeds.values())
    assert speeds["theta"] >= max(abs(v) for v in out["thetadot_after_impacts"]) - 1e-12
    assert cli.main(argv) == 0
    line = next(ln for ln in capsys.readouterr().out.splitlines() if "max joint speed" in ln)
    assert f"q5 {speeds['q5']:.2f}" in line and line.endswith("rad/s")


def test_simulate_json_rigid_mode_reports_failure(thesis_gaits_file, capsys):
    rc = cli.main(["simulate", str(thesis_gaits_file), "--id", "2_velocity_small", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["status"] != "ok"
    assert out["failed_phase"] in (1, 2, 3, 4)
    assert "phase" in out["message"]
    assert out["cost_of_transport"] is None  # no gait, no cost: null, never NaN
    assert out["max_joint_speed"] is None


def test_simulate_readable_summary(thesis_gaits_file, capsys):
    assert (
        cli.main(["simulate", str(thesis_gaits_file), "--id", "2_velocity_small", "--impact", "thesis"]) == 0
    )
    text = capsys.readouterr().out
    assert "cycle completed" in text and "N m" in text


def test_simulate_readable_summary_of_a_failing_gait(thesis_gaits_file, capsys):
    """A failing gait's text summary names the phase and leaves unknown metrics blank."""
    assert cli.main(["simulate", str(thesis_gaits_file), "--id", "2_velocity_small"]) == 0
    text = capsys.readouterr().out
    assert "failed in phase 3" in text and "— N m" in text


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["simulate", "/nonexistent/gait.json"], "not found"),
        (["simulate", "{shared}", "--id", "no_such_gait"], "no gait with id"),
    ],
)
def test_simulate_bad_input_exit_code_2(thesis_gaits_file, capsys, argv, needle):
    argv = [a.replace("{shared}", str(thesis_gaits_file)) for a in argv]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1


def test_simulate_short_names_of_shipped_gaits(thesis_gaits_file, capsys):
    """``thesis:ID`` and ``bundled:NAME --id ID`` run the same gait as the file and --id."""
    outs = []
    for argv in (
        [str(thesis_gaits_file), "--id", "2_velocity_small"],
        ["thesis:2_velocity_small"],
        ["bundled:thesis_gaits", "--id", "2_velocity_small"],
    ):
        assert cli.main(["simulate", *argv, "--impact", "thesis", "--json"]) == 0
        outs.append(json.loads(capsys.readouterr().out))
    assert outs[0]["id"] == "2_velocity_small" and outs[0]["status"] == "ok"
    assert outs[1] == outs[0] and outs[2] == outs[0]


@pytest.mark.parametrize(
    "argv, needle",
    [
        (
            ["simulate", "thesis:no_such_gait"],
            "no thesis gait with id 'no_such_gait'; ids: ['2_energy_long', ",
        ),
        (["simulate", "bundled:no_such_file"], "no bundled gait file 'no_such_file'; names: ["),
        (
            ["control", "thesis:no_such_gait", "--out", "{tmp}"],
            "no thesis gait with id 'no_such_gait'; ids: ",
        ),
    ],
)
def test_short_name_errors_exit_code_2(tmp_path, capsys, argv, needle):
    """An unknown short name is a one-line error listing what there is, in every command."""
    argv = [a.replace("{tmp}", str(tmp_path / "ctrl")) for a in argv]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1
    assert "2_velocity_small" in err or "rigid_medium_deg3" in err


def test_simulate_invalid_json_file(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert cli.main(["simulate", str(bad)]) == 2
    assert "not valid JSON" in capsys.readouterr().err


@pytest.mark.parametrize(
    "settings, needle",
    [
        (dict(cost_iterations=-1), "`cost_iterations` must be >= 0, got -1"),
        (dict(feasibility_iterations=-2), "`feasibility_iterations` must be >= 0, got -2"),
        (dict(draws=0), "`draws` must be >= 1, got 0"),
        (dict(rows_solvers=["elastic", "newton"]), "`rows_solvers` must be distinct names among"),
        (dict(drawz=3), "unknown field 'drawz'; the fields are draws, "),
    ],
)
def test_design_search_settings_out_of_range_exit_code_2(tmp_path, capsys, settings, needle):
    """The constrained search's settings (--settings FILE.json) are checked before anything is
    built or compiled; the one-line error names the field."""
    path = tmp_path / "settings.json"
    path.write_text(json.dumps(settings))
    argv = ["design", "--order", "3", "--step-length", "0.0636", "--free-configuration", "--realisable",
            "--starts", "2", "--out", str(tmp_path / "out"), "--settings", str(path)]  # fmt: skip
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1
