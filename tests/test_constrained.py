"""The constrained design path: the constraint rows against the simulator of record, the margins
of a gait (by hand, as saved, confirmed at the edge), the ``semiquad design`` margin flags (the
search itself replaced by a fake: its compiles dominate), the penalty path's default margins, and
the joint-speed rows.  The rows solvers are tested in test_solvers.py, test_interior.py and
test_elastic.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import semiquad_jax
from semiquad_jax import cli, metrics
from semiquad_jax.design.constrained import margins, search
from semiquad_jax.design.problem.constraints import (
    SOFT_SCALE,
    Margins,
    achieved_margins,
    make_constraints,
)
from semiquad_jax.design.space import DesignSpace
from semiquad_jax.design.verify import verify_config
from semiquad_jax.gait import PhaseCurve, load_gait
from semiquad_jax.hybrid import simulate_reduced
from semiquad_jax.params import RobotParams
from semiquad_jax.summary import refresh_gait_metadata

REALISABLE = Path(semiquad_jax.__file__).parent / "data" / "realisable_medium_deg3.json"


# ---------------------------------------------------------------------------- the design rows
@pytest.fixture(scope="module")
def realisable_gait():
    return load_gait(REALISABLE)


@pytest.fixture(scope="module")
def realisable_metrics(realisable_gait):
    """gait_metrics of the bundled gait by the simulator of record, as a batch of one (verify's)."""
    sol = simulate_reduced(realisable_gait, config=verify_config("rigid"))
    return {k: np.asarray(v)[None] for k, v in metrics.gait_metrics(sol).items()}


def _margins_by_hand(m: dict, params: RobotParams) -> dict:
    """The margins from gait_metrics values, written out: how far inside each constraint, in
    the units of the margin flags (a path independent of metrics.margins_from_metrics)."""
    assert np.all(m["impact_normal_impulse"] > 0)
    return dict(
        lift_off=float(np.min(m["trailing_foot_vy"])),
        friction_stance=float(params.friction) - float(m["max_friction_ratio"]),
        friction_impact=float(params.friction) - float(np.max(m["impact_friction_ratio"])),
        normal_force=float(m["min_normal_force"]),
        torque=1.0 - float(m["max_abs_torque"]) / float(params.torque_limit),
        clearance=float(m["swing_clearance"]),
        joint_height=float(m["min_joint_height"]),
    )


def test_bundled_realisable_gait_has_its_margins(realisable_metrics):
    """The simulator of record confirms the bundled gait realisable, with the margins its file
    records (to 1e-9) and at least the margins the file says it was designed for."""
    met = realisable_metrics
    meta = json.loads(REALISABLE.read_text())["metadata"]
    assert bool(met["realisable"][0]) and bool(met["feasible"][0])
    sim = margins.simulator_margins(met, 0)
    assert tuple(meta["margins"]) == metrics.MARGIN_KEYS
    for key, value in meta["margins"].items():
        assert sim[key] == pytest.approx(value, abs=1e-9), key
    ok, why = margins.confirmed(sim, Margins(**meta["margins_required"]), True)
    assert ok, why


def test_saved_margins_are_those_of_simulate_json(realisable_gait, realisable_metrics, tmp_path, capsys):
    """One convention: the margins of the bundled file, of a gait saved by the search
    (search.save_best with margins.simulator_margins) and of ``semiquad simulate --json`` agree with
    the margins written out by hand from the simulator's metrics (to 1e-9)."""
    params = RobotParams()
    met = realisable_metrics
    by_hand = _margins_by_hand({k: v[0] for k, v in met.items()}, params)
    assert by_hand["friction_stance"] > 0 and by_hand["lift_off"] > 0  # a realisable gait: inside

    assert cli.main(["simulate", str(REALISABLE), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)["margins"]

    space = DesignSpace(3, 0.0636, "rigid")
    gait = dict(points=np.asarray(realisable_gait.points).tolist(), thetadot0=float(realisable_gait.thetadot0),
                theta_e1=float(realisable_gait.theta_e1), theta_e3=float(realisable_gait.theta_e3))  # fmt: skip
    record = dict(confirmed=True, cost=1.0, start=0, metrics=dict(T_tot=float(met["T_tot"][0])),
                  margins=margins.simulator_margins(met, 0, params), gait=gait)  # fmt: skip
    saved = search.save_best(space, [record], tmp_path, 1, {})
    saved_file = json.loads(Path(saved[0]).read_text())
    np.testing.assert_array_equal(load_gait(saved[0]).points, realisable_gait.points)

    bundled = json.loads(REALISABLE.read_text())["metadata"]["margins"]
    for source in (printed, saved_file["metadata"]["margins"], bundled):
        assert tuple(source) == metrics.MARGIN_KEYS
        for key, value in by_hand.items():
            assert source[key] == pytest.approx(value, abs=1e-9), key


def test_refresh_gait_metadata_wants_one_gait(thesis_gaits_file):
    """A multi-gait file is refused with a ValueError naming the argument, before any simulation."""
    with pytest.raises(ValueError, match="`path` must be a one-gait file"):
        refresh_gait_metadata(thesis_gaits_file)


def test_confirmed_accepts_at_the_edge_and_rejects_below():
    """confirmed: every achieved margin ≥ the requested one (friction both stance and impact
    against the friction margin; joint height within its 1e-9 slack); the first one below, a
    missing one (None) or an unrealisable gait rejects; clearance is not checked."""
    req = Margins(lift_off=0.006, friction=0.05, normal_force=30.0, torque=0.04, joint_height=0.02)
    edge = dict(lift_off=0.006, friction_stance=0.05, friction_impact=0.05, normal_force=30.0, torque=0.04,
                clearance=-1.0, joint_height=0.02)  # fmt: skip
    assert margins.confirmed(edge, req, True) == (True, "")
    for key in margins.CONFIRMED_BY:
        below = dict(edge, **{key: np.nextafter(edge[key], -np.inf)})
        if key == "joint_height":
            assert margins.confirmed(below, req, True)[0]
            below[key] = edge[key] - 2 * margins.JOINT_HEIGHT_SLACK
        assert margins.confirmed(below, req, True) == (False, key), key
        assert margins.confirmed(dict(edge, **{key: None}), req, True) == (False, key), key
    assert not margins.confirmed(edge, req, False)[0]
    assert not margins.confirmed(None, req, True)[0]


@pytest.mark.slow  # compiles the fast path on 33 nodes and the simulator (minutes on 2 shared cores)
def test_constraint_rows_agree_with_the_simulator_of_record(realisable_gait):
    """At the fast path's nodes (θ, θ̇), the torques and stance forces of the rows equal those of
    ``metrics.phase_samples`` (the simulator's functions) to 1e-6; the impulses and trailing-foot
    velocity equal the simulator's at its impacts to 1e-6; the row values are the scaled margins."""
    space = DesignSpace(3, 0.0636, "rigid")
    params = RobotParams()
    # The margins the bundled gait was designed for, on the polish's 33 nodes.
    m = Margins(**json.loads(REALISABLE.read_text())["metadata"]["margins_required"])
    prob = make_constraints(space, "energy", True, m, params, nodes=33)
    x = jnp.asarray(space.gait_to_physical(realisable_gait))
    d = jax.jit(prob.evaluate)(x)
    fast = d["fast"]
    s = fast["samples"]
    sol = simulate_reduced(realisable_gait, params, verify_config("rigid"))
    ph = sol.phases
    curves = [PhaseCurve(ph.points[k], ph.theta_a[k], ph.theta_b[k]) for k in range(4)]
    direction = np.array([-1.0, -1.0, 1.0, 1.0])  # θ̇ sign per phase (PHASE_DIRECTION)
    for k in range(4):
        theta = s["theta"][k]
        thetadot = direction[k] * jnp.sqrt(jnp.maximum(s["y"][k], 0.0))
        ref = jax.vmap(lambda th, td, c=curves[k]: metrics.phase_samples(params, c, th, td))(theta, thetadot)
        np.testing.assert_allclose(s["torque"][k], ref["torque"], atol=1e-6)
        np.testing.assert_allclose(s["normal_force"][k], ref["normal_force"], atol=1e-6)
        np.testing.assert_allclose(s["tangential_force"][k], ref["tangential_force"], atol=1e-6)
    np.testing.assert_allclose(fast["impulse"], sol.impulse, atol=1e-6)
    np.testing.assert_allclose(fast["trailing_vy"], sol.trailing_foot_velocity[:, 1], atol=1e-6)
    mg = float(jnp.sum(params.mass)) * params.gravity
    soft = lambda v: SOFT_SCALE * np.arcsinh(np.asarray(v) / SOFT_SCALE)  # noqa: E731
    np.testing.assert_allclose(
        d["g"]["normal_force"], soft(((m.normal_force - s["normal_force"]) / mg).ravel()), atol=1e-12
    )
    np.testing.assert_allclose(
        d["g"]["lift_off"], soft((m.lift_off - fast["trailing_vy"]) / 0.01), atol=1e-12
    )
    # On a realisable gait with these margins every inequality row holds and the equalities vanish.
    assert float(jnp.max(prob.g(x))) <= 1e-6
    assert float(jnp.max(jnp.abs(prob.h(x)))) <= 1e-6
    # The margins the simulator reports on its dense grid agree with the nodes' within the
    # sampling error (the grid and the nodes differ; 1 N and 0.01 in the ratios).
    met = {k: np.asarray(v)[None] for k, v in metrics.gait_metrics(sol, params).items()}
    sim = margins.simulator_margins(met, 0, params)
    assert abs(sim["normal_force"] - float(jnp.min(s["normal_force"]))) <= 1.0
    assert abs(sim["lift_off"] - float(jnp.min(fast["trailing_vy"]))) <= 1e-6
    # The fast path's achieved margins follow the same convention (μ − ratio, 1 − |τ|/τ_max, …).
    fast_margins = achieved_margins(fast, params)
    assert tuple(fast_margins) == metrics.MARGIN_KEYS
    for key, bound in dict(lift_off=1e-6, friction_impact=1e-6, normal_force=1.0, friction_stance=0.01,
                           torque=0.01, joint_height=1e-3).items():  # fmt: skip
        assert abs(fast_margins[key] - sim[key]) <= bound, key


def _fake_search(monkeypatch, ach: dict) -> list:
    """The constrained search replaced by a fake that records its (space, margins, kwargs) and
    returns one result with the achieved margins `ach`; returns the list of calls."""
    monkeypatch.setattr(cli, "_enable_cache", lambda: None)
    calls = []

    def fake(space, kind, margins, **kwargs):
        calls.append((space, margins, kwargs))
        rec = dict(cost=1.0, metrics=dict(T_tot=0.4), margins=ach, start=0)
        return dict(space=space.describe(), margins=dict(margins.__dict__), counts=dict(starts=kwargs["starts"], realisable=1),
                    timings={}, results=[rec], failures=[dict(start=1, status="stalled", binding="lift_off")],
                    saved=[], devices=["cpu"], executor="local", command="x")  # fmt: skip

    monkeypatch.setattr(search, "constrained_design", fake)
    return calls


_ACHIEVED = dict(lift_off=0.02, friction_stance=0.5, friction_impact=0.4, normal_force=40.0, torque=0.1,
                 clearance=0.01, joint_height=0.05)  # fmt: skip


def _design_argv(out) -> list:
    return ["design", "--step-length", "0.0636", "--free-configuration", "--realisable", "--starts", "4",
            "--lift-off-margin", "0.01", "--friction-margin", "0.1", "--torque-margin", "0.05",
            "--normal-force-margin", "30", "--save", "7", "--out", str(out)]  # fmt: skip


def test_cli_margin_flags(tmp_path, monkeypatch, capsys):
    """The margin flags reach the constrained search as Margins; summary.json counts the confirmed
    gaits under counts.realisable and gives the spread of every achieved margin; a bad margin is a
    one-line error naming the flag."""
    ach = _ACHIEVED
    calls = _fake_search(monkeypatch, ach)
    out = tmp_path / "out"
    argv = _design_argv(out)
    assert cli.main(argv) == 0
    space, margins, kwargs = calls[-1]
    assert space.free_configuration and kwargs["save"] == 7
    assert (margins.lift_off, margins.friction, margins.torque, margins.normal_force) == (
        0.01,
        0.1,
        0.05,
        30.0,
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["counts"]["realisable"] == 1 and summary["solver"] == "constrained"
    assert set(summary["margins_achieved"]) == set(ach)
    assert summary["margins_achieved"]["normal_force"]["min"] == 40.0
    assert summary["failures"][0]["binding"] == "lift_off"
    capsys.readouterr()
    assert cli.main(argv[:-2] + ["--friction-margin", "0.9", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "--friction-margin" in err and len(err.splitlines()) == 1
    # The rows phase's hand-off reaches the search's settings from --settings; outside [0, 1] it
    # is refused, naming the field.
    settings = tmp_path / "settings.json"
    settings.write_text(json.dumps(dict(rows_handoff=0.1)))
    assert cli.main(argv + ["--settings", str(settings)]) == 0
    assert calls[-1][2]["settings"].rows_handoff == 0.1
    capsys.readouterr()
    settings.write_text(json.dumps(dict(rows_handoff=1.5)))
    assert cli.main(argv + ["--settings", str(settings)]) == 2
    assert capsys.readouterr().err.strip() == (
        f"semiquad design: error: --settings {settings}: `rows_handoff` must be in [0, 1], got 1.5"
    )
    # Without --torque-margin the design keeps the default path's room for a controller.
    from semiquad_jax.design.cli import DEFAULT_TORQUE_MARGIN

    no_torque = [a for a in argv if a not in ("--torque-margin", "0.05")]
    assert cli.main(no_torque) == 0
    assert calls[-1][1].torque == DEFAULT_TORQUE_MARGIN == 0.15


def test_cli_joint_speed_limit_and_torque_headroom(tmp_path, monkeypatch, capsys):
    """--joint-speed-limit reaches the search as Margins.joint_speed (none without it) and
    summary.json then gives the spread of the achieved joint_speed margin; a limit ≤ 0 or not
    finite is a one-line error naming the flag; --torque-headroom is --torque-margin."""
    calls = _fake_search(monkeypatch, dict(_ACHIEVED, joint_speed=2.5))
    out = tmp_path / "out"
    argv = _design_argv(out)
    assert cli.main(argv) == 0
    assert calls[-1][1].joint_speed is None
    assert "joint_speed" not in json.loads((out / "summary.json").read_text())["margins_achieved"]
    assert cli.main(argv + ["--joint-speed-limit", "30"]) == 0
    assert calls[-1][1].joint_speed == 30.0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["margins_achieved"]["joint_speed"]["min"] == 2.5
    capsys.readouterr()
    for bad in ("0", "-3", "nan", "inf"):
        assert cli.main(argv + ["--joint-speed-limit", bad]) == 2
        err = capsys.readouterr().err.strip()
        assert (
            err.startswith("semiquad design: error: --joint-speed-limit: ") and len(err.splitlines()) == 1
        ), err
    headroom = [a if a != "--torque-margin" else "--torque-headroom" for a in argv]
    assert cli.main(headroom) == 0
    assert calls[-1][1].torque == 0.05
    assert cli.main(headroom[:-2] + ["--torque-headroom", "0.95", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "--torque-headroom" in err and len(err.splitlines()) == 1


def test_penalty_search_defaults_leave_room_for_a_controller(tmp_path, monkeypatch):
    """The thesis-configuration search without margin flags (the default path: design, control,
    closed loop at ±0.1 rad/s) imposes the 15 % torque margin and 5 mm of swing-foot clearance;
    a flag given overrides its default."""
    from semiquad_jax.design import cli as design_cli
    from semiquad_jax.design.penalty import multistart

    monkeypatch.setattr(cli, "_enable_cache", lambda: None)
    seen = []

    def fake(space, kind, **kwargs):
        seen.append(kwargs["weights"])
        raise multistart.CheckpointError("stopped by the test")

    monkeypatch.setattr(multistart, "design", fake)
    out = str(tmp_path / "out")
    assert cli.main(["design", "--order", "3", "--step", "medium", "--out", out]) == 2
    assert seen[-1].torque_margin == design_cli.DEFAULT_TORQUE_MARGIN == 0.15
    assert seen[-1].clearance_margin == design_cli.DEFAULT_PENALTY_CLEARANCE == 0.005
    assert cli.main(["design", "--step", "medium", "--clearance-margin", "0.001", "--out", out]) == 2
    assert seen[-1].clearance_margin == 0.001 and seen[-1].torque_margin == 0.15
    assert seen[-1].joint_speed_limit is None
    assert cli.main(["design", "--step", "medium", "--joint-speed-limit", "25", "--out", out]) == 2
    assert seen[-1].joint_speed_limit == 25.0


def test_penalty_joint_speed_term_is_the_rows_hinge(joint_speed_case):
    """The penalty search's soft joint-speed margin: `joint_speed` × Σ max(row, 0)² of the same
    rows (before the constrained path's asinh), positive on a gait over the limit, zero under a
    limit above every speed, absent without one."""
    from semiquad_jax.design.problem.objective import ObjectiveWeights, make_objective

    space, x, _, d, limit, speeds = joint_speed_case
    z = space.from_physical(x)
    rows = SOFT_SCALE * np.sinh(np.asarray(d["g"]["joint_speed"]) / SOFT_SCALE)
    w = ObjectiveWeights(joint_speed_limit=limit)
    _, terms = make_objective(space, "energy", True, weights=w, nodes=JOINT_SPEED_NODES)
    pen = float(jax.jit(terms)(z)["penalty_joint_speed"])
    assert pen > 0
    assert pen == pytest.approx(w.joint_speed * float(np.sum(np.maximum(rows, 0.0) ** 2)), rel=1e-9)
    _, high = make_objective(space, "energy", True, weights=ObjectiveWeights(joint_speed_limit=1.01 * float(np.max(speeds))),
                             nodes=JOINT_SPEED_NODES)  # fmt: skip
    assert float(jax.jit(high)(z)["penalty_joint_speed"]) == 0.0
    _, plain = make_objective(space, "energy", True, nodes=JOINT_SPEED_NODES)
    assert "penalty_joint_speed" not in jax.eval_shape(plain, z)


# ---------------------------------------------------------------------------- joint-speed limit
JOINT_SPEED_NODES = 9  # few nodes: a cheap compile; w = 0 and w = 1 are nodes at any count


@pytest.fixture(scope="module")
def joint_speed_case(realisable_gait, realisable_metrics):
    """The bundled gait's rows with a joint-speed limit 10 % below its fastest actuated joint
    (q5 before an impact): (space, x, problem, evaluation, limit, the simulator's speeds)."""
    space = DesignSpace(3, 0.0636, "rigid")
    speeds = np.asarray(realisable_metrics["max_joint_speed"][0])
    limit = 0.9 * float(np.max(speeds[1:]))
    prob = make_constraints(space, "energy", True, Margins(joint_speed=limit), nodes=JOINT_SPEED_NODES)
    x = jnp.asarray(space.gait_to_physical(realisable_gait))
    return space, x, prob, jax.jit(prob.evaluate)(x), limit, speeds


def test_joint_speed_rows_bound_the_actuated_speeds(joint_speed_case, realisable_gait):
    """The joint-speed rows are (q̇_i²/L² − 1)/2 of q2..q5 at every node, q̇ by the simulator's
    own functions (metrics.phase_samples at the nodes' θ, ±√Y): positive exactly where a joint is
    faster than the limit, so a gait whose q5 runs 11 % over it violates them, at the node of the
    simulator's largest speed (a phase end: before an impact); without a limit there are no
    such rows."""
    space, x, prob, d, limit, speeds = joint_speed_case
    params = RobotParams()
    rows = np.asarray(d["g"]["joint_speed"])
    n = JOINT_SPEED_NODES
    assert prob.g_names.count("joint_speed") == rows.size == 4 * n * 4
    s = d["fast"]["samples"]
    sol = simulate_reduced(realisable_gait, params, verify_config("rigid"))
    ph = sol.phases
    direction = np.array([-1.0, -1.0, 1.0, 1.0])  # θ̇ sign per phase (PHASE_DIRECTION)
    qdot = []
    for k in range(4):
        curve = PhaseCurve(ph.points[k], ph.theta_a[k], ph.theta_b[k])
        thetadot = direction[k] * jnp.sqrt(jnp.maximum(s["y"][k], 0.0))
        ref = jax.vmap(lambda th, td, c=curve: metrics.phase_samples(params, c, th, td))(
            s["theta"][k], thetadot
        )
        qdot.append(np.asarray(ref["qdot"])[:, 1:])
    qdot = np.stack(qdot)  # (4 phases, nodes, q2..q5)
    soft = lambda v: SOFT_SCALE * np.arcsinh(np.asarray(v) / SOFT_SCALE)  # noqa: E731
    np.testing.assert_allclose(rows, soft(0.5 * (qdot**2 / limit**2 - 1.0)).ravel(), atol=1e-9)
    assert np.array_equal(rows > 0, (np.abs(qdot) > limit).ravel())
    # The fastest node is the simulator's fastest instant (a phase end), to the fast path's
    # accuracy on 9 nodes (2e-4 here), and its row is clearly violated.
    assert float(np.max(np.abs(qdot))) == pytest.approx(float(np.max(speeds[1:])), rel=1e-3)
    assert float(np.max(rows)) > 0.1
    # The flat rows the solvers see carry them under their name.
    g = np.asarray(prob.g(x))
    at = np.array([name == "joint_speed" for name in prob.g_names])
    np.testing.assert_allclose(g[at], rows, rtol=0, atol=1e-12)
    none = make_constraints(space, "energy", True, Margins(), nodes=JOINT_SPEED_NODES)
    assert "joint_speed" not in none.g_names and len(none.g_names) == len(prob.g_names) - rows.size


def test_joint_speed_rows_jacobian_matches_finite_differences(joint_speed_case):
    """The joint-speed rows' forward-mode Jacobian (the solvers' exact Jacobians, through the
    fast path's per-phase local Jacobians) against central differences with Richardson
    extrapolation, along a random direction in the design parameters."""
    space, x, prob, _, _, _ = joint_speed_case
    at = np.array([name == "joint_speed" for name in prob.g_names])
    rows = jax.jit(lambda x: prob.g(x)[at])
    jac = np.asarray(jax.jit(jax.jacfwd(lambda x: prob.g(x)[at]))(x))
    direction = np.array(jax.random.normal(jax.random.PRNGKey(4), x.shape))
    direction[0] = 0.0  # x[0] = θ̇0 is derived by the fast path: no row depends on it
    direction /= np.linalg.norm(direction)

    def central(h):
        return (np.asarray(rows(x + h * direction)) - np.asarray(rows(x - h * direction))) / (2 * h)

    h = 1e-4
    fd = (4 * central(h / 2) - central(h)) / 3
    analytic = jac @ direction
    scale = np.max(np.abs(analytic))
    assert scale > 1e-2  # the rows move with the design
    np.testing.assert_allclose(analytic, fd, atol=1e-6 * scale)


def test_joint_speed_limit_confirmed_by_the_simulator(realisable_metrics):
    """The simulator of record checks the same rule: the joint_speed margin is the limit minus
    the largest q2..q5 speed on its grid (θ, the passive ankle, left out), confirmed at ≥ 0,
    rejected (`rejected_by` joint_speed) below; without a limit no such margin, none asked; the
    imposed limit is the requested one lowered by the allowance."""
    speeds = np.asarray(realisable_metrics["max_joint_speed"][0])
    fastest = float(np.max(speeds[1:]))
    assert speeds[0] < fastest  # θ̇ is not the largest here, so leaving it out is visible below
    meta = json.loads(REALISABLE.read_text())["metadata"]
    required = Margins(**meta["margins_required"])
    assert "joint_speed" not in margins.simulator_margins(realisable_metrics, 0)
    for limit, ok in ((fastest, True), (1.5 * fastest, True), (np.nextafter(fastest, 0.0), False)):
        ach = margins.simulator_margins(realisable_metrics, 0, joint_speed=limit)
        assert ach["joint_speed"] == pytest.approx(limit - fastest, abs=1e-12)
        req = Margins(**{**meta["margins_required"], "joint_speed": limit})
        assert margins.confirmed(ach, req, True) == ((True, "") if ok else (False, "joint_speed"))
    # A margins dict measured without the limit cannot confirm a request with one.
    no_limit = margins.simulator_margins(realisable_metrics, 0)
    assert margins.confirmed(no_limit, required, True) == (True, "")
    assert margins.confirmed(no_limit, Margins(joint_speed=1e3), True) == (False, "joint_speed")
    imposed = margins.tightened(Margins(joint_speed=40.0))
    assert (
        imposed.joint_speed == pytest.approx(40.0 * (1 - margins.JOINT_SPEED_ALLOWANCE))
        and imposed.joint_speed < 40.0
    )
    assert margins.tightened(Margins()).joint_speed is None
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="margin `joint_speed` must be a finite number > 0"):
            Margins(joint_speed=bad)
