"""`semiquad control` and `semiquad closedloop` on the thesis gait 2_velocity_small (thesis impact)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from semiquad_jax import cli

GAIT = "thesis:2_velocity_small"  # the published gait, shipped with the package


def _json(capsys, argv):
    capsys.readouterr()
    assert cli.main(argv) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def controller(tmp_path_factory):
    return tmp_path_factory.mktemp("ctrl") / "CTRL"


@pytest.mark.slow  # the whole `semiquad control` (linearisation, Riccati, SDP): ~70 s cold
def test_control_writes_controller(controller, capsys):
    out = _json(
        capsys,
        [
            "control",
            GAIT,
            "--impact",
            "thesis",
            "--out",
            str(controller),
            "--json",
        ],
    )
    assert (controller / "controller.json").is_file() and (controller / "summary.txt").is_file()
    assert out["spectral_radius_open_loop"] > 1.0
    assert out["spectral_radius_reference"] < 1.0
    assert out["spectral_radius_sdp"] < 1.0
    assert out["sdp_solve_seconds"] > 0 and out["sdp_variables"] > 0 and out["sdp_cones"] > 0
    for key in ("spectral_radius_lqr", "spectral_radius_constant", "spectral_radius_sdp_polished"):
        assert key in out
    # The targets: raw SDP within 1e-2 of the reference, polished (2 sweeps) within 1e-3.
    assert out["sdp_polish_sweeps"] == 2
    assert abs(out["spectral_radius_sdp"] - out["spectral_radius_reference"]) < 1e-2
    assert abs(out["spectral_radius_sdp_polished"] - out["spectral_radius_reference"]) < 1e-3
    data = json.loads((controller / "controller.json").read_text())
    assert set(data["gains"]) >= {"sdp", "reference", "lqr", "constant"}


@pytest.mark.slow  # needs the controller of the test above
def test_closedloop_reduces_transverse_error(controller, capsys):
    assert (controller / "controller.json").is_file(), "control did not write the controller"
    out = _json(
        capsys,
        [
            "closedloop",
            GAIT,
            "--controller",
            str(controller),
            "--law",
            "sdp",
            "--error",
            "thetadot=0.1",
            "--cycles",
            "3",
            "--json",
        ],
    )
    assert out["survived"] and out["cycles_completed"] == 3
    assert out["final_transverse_error"] < out["initial_transverse_error"]
    assert out["max_abs_torque"] <= 40.0 + 1e-9
    assert np.isfinite(out["initial_swing_foot_vy"])


@pytest.mark.parametrize("bad", ["foo=0.1", "thetadot=abc", "thetadot"])
def test_closedloop_rejects_bad_error(controller, capsys, bad):
    code = cli.main(["closedloop", GAIT, "--controller", str(controller), "--error", bad, "--cycles", "1"])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("semiquad closedloop: error:") and len(err.splitlines()) == 1


@pytest.mark.parametrize(
    "weights, needle",
    [
        (["0", "100", "1", "0.01"], "Q_I"),
        (["10", "100", "1", "nan"], "R"),
        (["10", "-1", "1", "0.01"], "Q_Y"),
    ],
)
def test_control_rejects_bad_weights(tmp_path, capsys, weights, needle):
    argv = ["control", GAIT, "--out", str(tmp_path / "c")]
    assert cli.main([*argv, "--weights", *weights]) == 2
    assert f"--weights {needle}" in capsys.readouterr().err


def test_weights_flag_builds_the_cost_matrices():
    from semiquad_jax.control.cli import parse_weights
    from semiquad_jax.control.riccati import Weights

    default, parsed = Weights(), parse_weights([10, 100, 1, 0.01])
    for a, b in zip(default, parsed, strict=True):
        np.testing.assert_array_equal(a, b)
    w = parse_weights([0.1, 400, 2, 0.02])
    np.testing.assert_array_equal(np.diag(w.q), [0.1] + [400.0] * 4 + [2.0] * 4)
    np.testing.assert_array_equal(w.r, 0.02 * np.eye(4))
