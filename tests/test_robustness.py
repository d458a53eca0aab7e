"""The batched robustness measurement (control.robustness): its grid, half-widths, verdicts and
bad input; the batched runs against the one-at-a-time closed loop (slow: builds a controller)."""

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
        ([], "--law sdp needs --controller CTRL"),
    ],
)
def test_robustness_bad_input_is_one_line(capsys, extra, needle):
    argv = ["robustness", "bundled_gait_unused.json", *extra]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1
