"""Gait files as users bring them (issue 11): curves written over wider intervals than their
motion, files with a broken entry, the thesis's floor tolerance, and the multi-gait table.

Every gait here is built from the published ones (``semiquad_jax/data/thesis_gaits.json``), simulated in thesis
mode with the simulator of record (:func:`semiquad_jax.summary.verification_config`).
"""

from __future__ import annotations

import dataclasses
import json

import jax.numpy as jnp
import numpy as np
import pytest

from semiquad_jax import cli
from semiquad_jax.bezier import reparametrise
from semiquad_jax.gait import Gait, load_gait, save_gait
from semiquad_jax.hybrid import SimConfig, Status, simulate_reduced
from semiquad_jax.metrics import trajectory
from semiquad_jax.summary import simulate_summary, verification_config

GAIT = "2_velocity_small"


def widened(gait: Gait, config, theta_e1: float, theta_e3: float) -> Gait:
    """The same gait with P1 and P3 re-written over [θ0, θe¹] and [θ⁺, θe³] (the same
    polynomials, :func:`reparametrise`); the run-time columns are replaced by their effective
    values first, as the re-written columns depend on them."""
    sol = simulate_reduced(gait, config=config)
    assert int(sol.status) == Status.OK
    ph = sol.phases
    points = np.array(ph.points)
    for k, end in ((0, theta_e1), (2, theta_e3)):
        a, b = float(ph.theta_a[k]), float(ph.theta_b[k])
        points[k] = np.asarray(reparametrise(points[k], 0.0, (end - a) / (b - a)))
    return Gait.create(points, float(gait.thetadot0), theta_e1, theta_e3, gait.rules, gait.name + "_wide")


def test_curves_over_wider_intervals_give_the_same_cycle(tmp_path, thesis_gaits):
    """θe¹ > π and θe³ < 0 (outside the old (0, π) check): the lift phases still stop where
    θ̇ = 0, so the cycle is the same; the file round trip keeps it."""
    config = verification_config("thesis")
    gait = thesis_gaits[GAIT]
    wide = widened(gait, config, np.pi + 0.3, -0.2)
    path = tmp_path / "wide.json"
    save_gait(wide, path)
    back = load_gait(path)
    assert float(back.theta_e1) > np.pi and float(back.theta_e3) < 0
    ref = simulate_reduced(gait, config=config)
    new = simulate_reduced(back, config=config)
    assert int(new.status) == Status.OK
    assert abs(float(new.total_time) - float(ref.total_time)) < 1e-10
    np.testing.assert_allclose(new.phases.duration, ref.phases.duration, rtol=0, atol=1e-10)
    assert abs(float(new.thetadot_final) - float(ref.thetadot_final)) < 1e-9
    # The stops are where they were, far inside the new interval ends.
    np.testing.assert_allclose(
        np.asarray(new.phases.theta_end)[[0, 2]], np.asarray(ref.phases.theta_end)[[0, 2]], atol=1e-10
    )


def test_motion_leaving_the_bounds_is_reported_with_where(thesis_gaits):
    """The physical check is at run time: θ leaving SimConfig.theta_bounds is FELL, in the phase
    where it happened, with the angle."""
    gait = thesis_gaits[GAIT]
    config = verification_config("thesis")
    top = float(simulate_reduced(gait, config=config).phases.theta_end[0])  # phase-1 stop
    tight = SimConfig.thesis(rtol=1e-12, atol=1e-12, theta_bounds=(0.0, top - 0.05))
    sol = simulate_reduced(gait, config=tight)
    assert int(sol.status) == Status.FELL and int(sol.failed_phase) == 1
    assert abs(float(sol.phases.theta_end[0]) - (top - 0.05)) < 1e-8


def test_a_broken_entry_blocks_none_of_the_others(tmp_path, thesis_gaits_file, capsys):
    data = json.loads(thesis_gaits_file.read_text())
    broken = next(e for e in data["gaits"] if e["id"] == "2_velocity_long")
    broken["theta_e1"] = 42.0
    path = tmp_path / "gaits.json"
    path.write_text(json.dumps(data))

    assert cli.main(["simulate", str(path), "--id", GAIT, "--impact", "thesis", "--json"]) == 0
    one = json.loads(capsys.readouterr().out)
    assert one["id"] == GAIT and one["status"] == "ok"

    assert cli.main(["simulate", str(path), "--id", "2_velocity_long", "--impact", "thesis"]) == 2
    err = capsys.readouterr().err
    assert "2_velocity_long" in err and "`theta_e1`" in err

    assert cli.main(["simulate", str(path), "--impact", "thesis", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["id"] for r in rows] == [e["id"] for e in data["gaits"]]
    by_id = {r["id"]: r for r in rows}
    assert (
        by_id["2_velocity_long"]["status"] == "invalid" and "theta_e1" in by_id["2_velocity_long"]["message"]
    )
    assert all(r["status"] == "ok" for i, r in by_id.items() if i != "2_velocity_long")
    assert by_id[GAIT]["T_tot"] == one["T_tot"]  # the same simulation as with --id

    assert cli.main(["simulate", str(path), "--impact", "thesis"]) == 0
    table = capsys.readouterr().out.splitlines()
    assert len(table) == 1 + len(rows)  # header + one line per gait
    assert "invalid" in next(line for line in table if line.startswith("2_velocity_long"))


def dipping_gait(thesis_gaits) -> Gait:
    """The published gait with the middle column of P2's second joint (q3) lowered by 0.05 rad: its
    swing foot then dips ≈ 4.3 mm below the floor before an impact."""
    gait = thesis_gaits[GAIT]
    points = np.array(gait.points)
    points[1, 1, 1] -= 0.05
    return dataclasses.replace(gait, points=jnp.asarray(points), name="dipping")


def test_thesis_floor_tolerance(thesis_gaits, tmp_path, capsys):
    """Inside ε (thesis default 1 cm) the cycle completes and reports the dip as a negative
    min_clearance with a warning line; with ε = 1 mm it fails in the phase of the dip."""
    gait = dipping_gait(thesis_gaits)
    inside = simulate_summary(gait, "thesis")
    assert inside["status"] == "ok" and inside["floor_tolerance"] == 0.01
    assert -0.01 < inside["min_clearance"] < -0.003
    assert inside["feasible"] is False  # a dip is tolerated, not feasible

    path = tmp_path / "dip.json"
    save_gait(gait, path)
    assert cli.main(["simulate", str(path), "--impact", "thesis"]) == 0
    text = capsys.readouterr().out
    assert "warning: the swing foot dips" in text and "floor tolerance 10 mm" in text

    assert (
        cli.main(["simulate", str(path), "--impact", "thesis", "--floor-tolerance", "0.001", "--json"]) == 0
    )
    outside = json.loads(capsys.readouterr().out)
    sol = simulate_reduced(gait, config=verification_config("thesis"))
    heights = np.asarray(trajectory(sol)["foot_height"])[:, 1:-1]
    deepest = int(np.argmin(heights.min(axis=1))) + 1
    assert outside["status"] == "foot_through_floor" and outside["failed_phase"] == deepest
    assert outside["margins"] is None


def test_floor_tolerance_arguments():
    with pytest.raises(ValueError, match="`floor_tolerance`.*numerical"):
        SimConfig(floor_tolerance=1e-4)
    with pytest.raises(ValueError, match=r"`floor_tolerance` must be in \(0, 0.1\]"):
        SimConfig.thesis(floor_tolerance=0.0)
    assert SimConfig().floor_tolerance <= 1e-6
    assert SimConfig.thesis().floor_tolerance == 0.01
