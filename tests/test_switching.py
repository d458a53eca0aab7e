"""The switching simulation (library.switching): a library of one gait is the single-gait closed
loop bit for bit; a switch hands the run to the other gait's law exactly (the run after a switch at
the start is that gait's own run); the speed rule; `closedloop --library` and its bad input.

The gaits and their (zero-gain) controller files are test_library's: the two bundled rigid gaits,
their transverse models on SAMPLES points a phase.  A zero gain makes the law the feedback
linearising torque that keeps the constraints with v = 0, a real law of the full model.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from test_library import GAITS, orbits, write_controller  # noqa: F401  (orbits: a fixture)

from semiquad_jax import full
from semiquad_jax.cli import main
from semiquad_jax.control.controller import load_controller, make_law
from semiquad_jax.hybrid import SimConfig
from semiquad_jax.library import distance as dist
from semiquad_jax.library import supervisor as sup
from semiquad_jax.library import switching as swm
from semiquad_jax.library.store import LibraryError, add_entry, load_library

CONFIG = SimConfig.for_impact("rigid", grid=16)
CYCLES = 2


@pytest.fixture(scope="module")
def laws(orbits, tmp_path_factory):  # noqa: F811
    """{name: (controller dir, law)} with the zero-gain controllers of test_library."""
    root = tmp_path_factory.mktemp("ctrl")
    out = {}
    for name in GAITS:
        ctrl = write_controller(root / name, *orbits[name])
        data, tm, gains = load_controller(ctrl)
        out[name] = (ctrl, make_law("default", tm, gains, data))
    return out


def fields_equal(a: full.FullSolution, b: full.FullSolution) -> list[str]:
    """The FullSolution fields that differ (bitwise, NaN equal to NaN)."""
    return [
        k
        for k in vars(a)
        if not np.array_equal(np.asarray(vars(a)[k]), np.asarray(vars(b)[k]), equal_nan=True)
    ]


@pytest.mark.parametrize("law_name", ["zero_gain", "pd"])
def test_one_gait_library_is_the_single_gait_run_bit_for_bit(orbits, laws, law_name):  # noqa: F811
    gait, sol, table = orbits[GAITS[0]]
    if law_name == "pd":  # a perturbed start over a floor bump (the zero gain walks only the orbit)
        law, errors, floor = full.ConstraintPD(), {"thetadot": 0.02}, full.bump_floor(0.001, CYCLES)
    else:
        law, errors, floor = laws[GAITS[0]][1], {}, None
    x0 = full.perturb_state(full.nominal_start(sol), errors)
    single = full.simulate_full(sol, x0, law, config=CONFIG, cycles=CYCLES, floor=floor)
    stack = dist.stack_orbits([table])
    sw = swm.simulate_switching(
        [sol], [law], stack, x0, config=CONFIG, cycles=CYCLES, floor=floor, decide="phase"
    )
    assert fields_equal(single, sw.run) == []
    assert int(single.status) == 0  # a run that went through every phase, impacts included
    assert np.all(np.asarray(sw.gait) == 0) and np.all(np.asarray(sw.decided))
    assert int(sw.start_gait) == 0


@pytest.fixture(scope="module")
def pair(orbits, laws):  # noqa: F811
    """(sols, laws, stack, basins holding every state for gait 1 only); gait 0 under its zero-gain
    law, gait 1 under the constraint PD (two different laws)."""
    sols = [orbits[n][1] for n in GAITS]
    stack = dist.stack_orbits([orbits[n][2] for n in GAITS])
    lower = np.full((2, 9), -np.inf)
    upper = np.full((2, 9), np.inf)
    known = np.array([False, True])
    return sols, [laws[GAITS[0]][1], full.ConstraintPD()], stack, (lower, upper, known)


def test_switch_at_the_start_runs_the_other_gaits_law(pair):
    sols, law_list, stack, basins = pair
    x0 = full.nominal_start(sols[0])
    sw = swm.simulate_switching(sols, law_list, stack, x0, 0, basins, config=CONFIG, cycles=1)
    assert int(sw.start_gait) == 1 and sup.REASONS[int(sw.start_reason)].startswith("inside another")
    assert np.all(np.asarray(sw.gait) == 1)
    alone = full.simulate_full(sols[1], x0, law_list[1], config=CONFIG, cycles=1)
    assert fields_equal(alone, sw.run) == []


def test_switch_at_the_first_impact(pair):
    sols, law_list, stack, basins = pair
    x0 = full.nominal_start(sols[0])
    sw = swm.simulate_switching(
        sols, law_list, stack, x0, 0, basins, config=CONFIG, cycles=1, decide_at_start=False
    )
    assert np.asarray(sw.gait).tolist() == [0, 0, 1, 1]
    assert np.asarray(sw.decided).tolist()[:2] == [False, True]
    assert int(np.asarray(sw.reason)[1]) == 1 and int(np.asarray(sw.choice)[1]) == 1
    alone = full.simulate_full(sols[0], x0, law_list[0], config=CONFIG, cycles=1)
    # Up to the switch the run is gait 0's own.
    for key in ("x_start", "x_end", "duration", "u_grid"):
        a, b = np.asarray(getattr(alone, key))[:2], np.asarray(getattr(sw.run, key))[:2]
        assert np.array_equal(a, b), key
    # The distances logged at the impact are those of the post-impact state in phase 3.
    x_imp = np.asarray(sw.run.x_start)[2]
    _, d = dist.distances(stack, x_imp, 2)
    np.testing.assert_allclose(np.asarray(sw.distance)[1], np.asarray(d), rtol=1e-13)


def test_speed_command_is_the_next_phases_cycle(pair):
    """Speeds (gait 0 slow, gait 1 fast) and every basin holding every state: the start and the
    mid-cycle impact follow cycle 1's command (gait 0), the closing impact cycle 2's (gait 1)."""
    sols, law_list, stack, (lower, upper, _) = pair
    x0 = full.nominal_start(sols[0])
    sw = swm.simulate_switching(
        sols, law_list, stack, x0, 1, (lower, upper, np.array([True, True])), config=CONFIG,
        cycles=2, speeds=[0.05, 0.08], commands=[0.05, 0.08],
    )  # fmt: skip
    assert (int(sw.start_gait), int(sw.start_reason)) == (0, 5)
    assert np.asarray(sw.gait).tolist()[:4] == [0, 0, 0, 0]
    assert np.asarray(sw.choice).tolist()[1] == 0 and np.asarray(sw.choice).tolist()[3] == 1
    assert np.asarray(sw.reason).tolist()[3] == 5 and sup.REASONS[5].startswith("commanded speed")


def test_speed_decision():
    d = jnp.array([1.0, 2.0, 3.0])
    speeds = jnp.array([0.05, 0.07, 0.09])
    inside = jnp.array([True, False, True])
    g, r = swm.speed_decision(d, inside, speeds, 0.075, 0)
    assert (int(g), int(r)) == (2, 5)  # 0.09 is nearer 0.075 than 0.05 among the held gaits
    g, r = swm.speed_decision(d, inside, speeds, 0.06, 2)
    assert (int(g), int(r)) == (0, 5)
    g, r = swm.speed_decision(d, jnp.zeros(3, bool), speeds, 0.09, 1)
    assert (int(g), int(r)) == (0, 2)  # none held: the nearest orbit, beyond the hysteresis


def test_parse_speed_schedule():
    np.testing.assert_array_equal(swm.parse_speed_schedule("0:0.05,2:0.07", 4), [0.05, 0.05, 0.07, 0.07])
    for text, needle in (
        ("1:0.05", "cycle 0"),
        ("0:0.05,0:0.06", "increase"),
        ("0:0.05,9:0.06", "below --cycles"),
        ("0:fast", "CYCLE:SPEED"),
        ("0:0.2", "outside the library's range"),
    ):
        with pytest.raises(ValueError, match=needle):
            swm.parse_speed_schedule(text, 4, (0.05, 0.08))


def test_simulate_switching_bad_input(pair):
    sols, law_list, stack, basins = pair
    x0 = full.nominal_start(sols[0])
    for kw, needle in (
        ({"start": 2}, "`start`"),
        ({"decide": "always"}, "`decide`"),
        ({"hysteresis": 1.0}, "`hysteresis`"),
        ({"speeds": [0.1, 0.2]}, "go together"),
        ({"speeds": [0.1], "commands": [0.1]}, "`speeds` must have shape"),
    ):
        with pytest.raises(ValueError, match=needle):
            swm.simulate_switching(sols, law_list, stack, x0, **kw)
    with pytest.raises(ValueError, match="same gaits"):
        swm.simulate_switching(sols, law_list[:1], stack, x0)


@pytest.fixture(scope="module")
def one_gait_library(laws, tmp_path_factory):
    lib = tmp_path_factory.mktemp("lib1") / "LIB"
    add_entry(lib, f"bundled:{GAITS[0]}", laws[GAITS[0]][0])
    return lib


def test_closedloop_library_of_one_gait_is_the_single_closedloop(one_gait_library, laws, capsys):
    args = ["--error", "thetadot=0", "--cycles", "2", "--json"]
    assert main(["closedloop", f"bundled:{GAITS[0]}", "--controller", str(laws[GAITS[0]][0]), *args]) == 0
    single = json.loads(capsys.readouterr().out)
    assert main(["closedloop", "--library", str(one_gait_library), *args]) == 0
    lib = json.loads(capsys.readouterr().out)
    assert lib["library_size"] == 1 and lib["switches"] == []
    assert lib["gaits_used"] == [[GAITS[0]], [GAITS[0]]]
    for key in ("survived", "cycles_completed", "max_abs_torque", "status"):
        assert lib[key] == single[key], key
    assert lib["final_transverse_error"] == single["final_transverse_error"]
    assert len(lib["per_cycle"]) == 2 and lib["per_cycle"][0]["speed"] > 0


def _one_line_error(capsys, argv, needle):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and needle in err, err


def test_closedloop_library_bad_input(one_gait_library, laws, tmp_path, capsys):
    lib = str(one_gait_library)
    _one_line_error(capsys, ["closedloop", "--library", lib, "bundled:x", "--cycles", "1"], "replaces GAIT")
    _one_line_error(
        capsys, ["closedloop", "--library", lib, "--start", "nope", "--cycles", "1"], "--start 'nope'"
    )
    _one_line_error(
        capsys,
        ["closedloop", "--library", lib, "--speed-schedule", "0:5", "--cycles", "1"],
        "outside the library's range",
    )
    _one_line_error(
        capsys, ["closedloop", "--library", lib, "--hysteresis", "1", "--cycles", "1"], "--hysteresis"
    )
    _one_line_error(capsys, ["closedloop", "--start", "x", "--cycles", "1"], "--start needs --library")
    _one_line_error(capsys, ["closedloop", "--cycles", "1"], "GAIT and --controller CTRL are required")
    _one_line_error(
        capsys, ["closedloop", "--library", str(tmp_path / "none"), "--cycles", "1"], "no library index"
    )
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "library.json").write_text(
        json.dumps({**json.loads((one_gait_library / "library.json").read_text()), "entries": []})
    )
    _one_line_error(
        capsys, ["closedloop", "--library", str(tmp_path / "empty"), "--cycles", "1"], "empty library"
    )
    (tmp_path / "corrupt").mkdir()
    (tmp_path / "corrupt" / "library.json").write_text("{not json")
    _one_line_error(
        capsys, ["closedloop", "--library", str(tmp_path / "corrupt"), "--cycles", "1"], "not valid JSON"
    )
    with pytest.raises(LibraryError, match="--start"):
        swm.run_library(load_library(lib), start="nope", cycles=1)


# ----------------------------------------------------------------------------- library build
def test_design_argv_passes_the_margins_through():
    from semiquad_jax.library.build import design_argv

    argv = design_argv(0.0636, "OUT", 2, 16, margins={"lift_off_margin": 0.01, "torque_headroom": None})
    joined = " ".join(argv)
    assert "--step-length 0.0636" in joined and "--rank robustness --top 2 --save 2" in joined
    assert "--lift-off-margin 0.01" in joined and "--torque-headroom" not in joined
    with pytest.raises(ValueError, match="unknown margin"):
        design_argv(0.05, "OUT", 1, 4, margins={"slack": 1.0})


def test_design_argv_passes_the_ranking_grid_to_the_design_parser():
    """--rank-errors / --rank-floor of `library build` reach `semiquad design`'s parser as given,
    a negative floor range included (it is read as a range, not as a flag)."""
    from semiquad_jax.cli import _join_negative_ranges, build_parser
    from semiquad_jax.library.build import design_argv

    argv = design_argv(0.03, "OUT", 2, 8, rank_errors=["thetadot=-0.8:0.8:17"], rank_floor="-0.005:0.005:3")
    args = build_parser().parse_args(_join_negative_ranges(argv))
    assert args.rank_errors == ["thetadot=-0.8:0.8:17"] and args.rank_floor == "-0.005:0.005:3"
    plain = build_parser().parse_args(design_argv(0.03, "OUT", 2, 8))
    assert plain.rank_errors is None and plain.rank_floor is None


def test_build_adds_each_ranked_gait_and_a_failed_search_blocks_no_other(laws, monkeypatch, tmp_path, capsys):
    """The search itself is `semiquad design`'s (tested there); here `main` is replaced by one that
    writes what a ranked search writes (summary.json's saved gaits, OUT/controllers/NAME) for one
    step length and fails for the other."""
    import semiquad_jax.cli as cli
    from semiquad_jax.gait import load_gait, save_gait
    from semiquad_jax.library.build import build_library

    calls = []

    def fake_main(argv):
        calls.append(argv)
        print('{"counts": "the design command prints its result line on stdout"}')
        out = Path(argv[argv.index("--out") + 1])
        if argv[argv.index("--step-length") + 1] == "0.09":
            return 2
        out.mkdir(parents=True)
        name = GAITS[0]
        save_gait(load_gait(f"bundled:{name}"), out / f"{name}.json")
        shutil.copytree(laws[name][0], out / "controllers" / name)
        # a second saved gait whose controller the ranking could not build: its block says why
        save_gait(
            load_gait(f"bundled:{GAITS[1]}"),
            out / "unranked.json",
            {"robustness": {"error": "LinAlgError: NaN"}},
        )
        saved = [str(out / f"{name}.json"), str(out / "unranked.json")]
        (out / "summary.json").write_text(json.dumps({"saved": saved}))
        return 0

    monkeypatch.setattr(cli, "main", fake_main)
    res = build_library(tmp_path / "LIB", [0.0636, 0.09], per_step=1, starts=4, log=lambda m: None)
    assert (
        capsys.readouterr().out == ""
    )  # `library build --json` prints one object: the search's lines go to stderr
    assert [c[c.index("--step-length") + 1] for c in calls] == ["0.0636", "0.09"]
    assert res["added"] == [f"d0.0636_deg3_{GAITS[0].rsplit('_', 1)[-1]}"]
    assert len(res["failed"]) == 2 and res["failed"][1]["step_length"] == 0.09
    assert res["failed"][0]["gait"].endswith("unranked.json")
    assert res["failed"][0]["error"] == "the ranking built no controller: LinAlgError: NaN"
    lib = load_library(tmp_path / "LIB")
    assert lib.ids == res["added"] and lib[0].check()
    for bad, needle in (([], "at least one"), ([0.5], "not in"), ([0.05, -1], "not in")):
        with pytest.raises(ValueError, match=needle):
            build_library(tmp_path / "X", bad, per_step=1, starts=4)


def test_a_measured_grid_point_is_inside_its_basin():
    """The half-width 0.4999999999999999 of a grid whose point 0.5 survived holds an error of 0.5
    (GRID_ROUNDING), not one of 0.5 + 1e-6."""
    upper = np.zeros((1, 9))
    upper[0, sup.AXIS_COMPONENT["thetadot"]] = np.linspace(-0.6, 0.6, 25)[22]  # 0.4999999999999999
    lower = -upper
    e = np.zeros((2, 1, 9))
    e[0, 0, sup.AXIS_COMPONENT["thetadot"]] = 0.5
    e[1, 0, sup.AXIS_COMPONENT["thetadot"]] = 0.5 + 1e-6
    known = np.array([True])
    assert [bool(sup.inside_basins(x, lower, upper, known)[0]) for x in e] == [True, False]


# ----------------------------------------------------------------------------- the look-ahead
class _Shoving:
    """A law that drives every joint at the torque limit: the robot falls in its first phase."""

    uses_nominal_state = False

    def __call__(self, params, k, curve, t, q, qdot, z):
        return jnp.full(4, 40.0)


@pytest.fixture(scope="module")
def lookahead_runner(orbits, laws):  # noqa: F811
    """A runner (library_runner's keys) of gait 0's orbit twice: under a law that falls ("shove")
    and under its zero-gain law, which keeps the orbit from the nominal start ("keep"); and a
    runner of "shove" alone."""
    sol, table = orbits[GAITS[0]][1], orbits[GAITS[0]][2]
    _, tm, _ = load_controller(laws[GAITS[0]][0])
    both = {
        "ids": ["shove", "keep"],
        "sols": [sol, sol],
        "laws": [_Shoving(), laws[GAITS[0]][1]],
        "stack": dist.stack_orbits([table, table]),
        "models": [tm, tm],
        "speeds": np.array([0.05, 0.07]),
        "impact": "rigid",
    }
    alone = {
        "ids": ["shove"],
        "sols": [sol],
        "laws": [_Shoving()],
        "stack": dist.stack_orbits([table]),
        "models": [tm],
    }
    return both, alone


def test_lookahead_keeps_a_current_gait_that_survives(lookahead_runner):
    runner = lookahead_runner[0]
    x0 = full.nominal_start(runner["sols"][0])
    g, why, records = swm.predict_start(runner, x0, 1, horizon=1, config=CONFIG)
    assert (g, why) == (1, swm.PREDICT_REASONS[0])
    assert [r["id"] for r in records] == ["keep"] and records[0]["survived"]
    assert records[0]["transverse_error"] < 1e-3  # one cycle on the orbit it started on


def test_lookahead_hands_a_falling_gait_to_the_survivor(lookahead_runner):
    """The current gait falls in the look-ahead: every gait is run, the current one first, and the
    survivor is chosen; where none survives the current gait is kept."""
    runner, alone = lookahead_runner
    x0 = full.nominal_start(runner["sols"][0])
    g, why, records = swm.predict_start(runner, x0, 0, horizon=1, config=CONFIG)
    assert (g, why) == (1, swm.PREDICT_REASONS[1])
    assert [r["id"] for r in records] == ["shove", "keep"]
    assert not records[0]["survived"] and records[0]["failed_phase"] == 1
    assert records[0]["transverse_error"] is None and records[1]["survived"]
    g, why, records = swm.predict_start(alone, x0, 0, horizon=1, config=CONFIG)
    assert (g, why) == (0, swm.PREDICT_REASONS[2]) and len(records) == 1
    with pytest.raises(ValueError, match="horizon"):
        swm.predict_start(runner, x0, 0, horizon=0, config=CONFIG)


def test_closedloop_and_mujoco_library_predict(one_gait_library, laws, capsys):
    """`--decide predict` of a one-gait library keeps its gait (the nominal start survives); the
    MuJoCo walk of the look-ahead's gait is that gait's own walk from the same state."""
    from semiquad_jax.engine.run import mujoco_walk
    from semiquad_jax.engine.walk import WalkSettings
    from semiquad_jax.library.walk import mujoco_library_walk

    lib = str(one_gait_library)
    argv = ["closedloop", "--library", lib, "--decide", "predict", "--lookahead-cycles", "1", "--cycles", "1"]
    assert main([*argv, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["survived"] and out["switches"] == [] and out["decide"] == "predict"
    assert out["start_decision"]["reason"] == swm.PREDICT_REASONS[0]
    assert [r["id"] for r in out["start_decision"]["lookahead"]] == [GAITS[0]]

    settings = WalkSettings(steps=1)
    errors = {"thetadot": 0.05}
    result, summary = mujoco_library_walk(lib, None, errors, settings=settings, lookahead=1)
    assert summary["library"]["gait"] == GAITS[0] and summary["errors"] == errors
    ctrl = load_controller(laws[GAITS[0]][0])
    alone, alone_summary = mujoco_walk(
        load_library(lib)[0].gait, "default", ctrl, errors=errors, settings=settings
    )
    assert result.steps_walked == alone.steps_walked and result.sim_time == alone.sim_time
    assert summary["steps"] == alone_summary["steps"]


def test_mujoco_library_bad_input(one_gait_library, capsys):
    lib = str(one_gait_library)
    _one_line_error(capsys, ["mujoco", "--start", "x"], "--start needs --library")
    _one_line_error(capsys, ["mujoco"], "GAIT is required")
    _one_line_error(capsys, ["mujoco", "bundled:x", "--library", lib], "replaces GAIT")
    _one_line_error(capsys, ["mujoco", "--library", lib, "--start", "nope"], "--start 'nope'")
    _one_line_error(capsys, ["mujoco", "--library", lib, "--lookahead-cycles", "0"], "--lookahead-cycles")
    _one_line_error(capsys, ["mujoco", "--library", lib, "--video", "w.gif"], "--video")
    _one_line_error(capsys, ["mujoco", "--library", lib, "--impact", "thesis"], "--impact")
    _one_line_error(
        capsys,
        ["closedloop", "--library", lib, "--lookahead-cycles", "2", "--cycles", "1"],
        "needs --decide predict",
    )


def test_speed_schedule_by_lookahead_skips_a_gait_that_falls(lookahead_runner):
    """Commands at the falling gait's speed: each cycle tries it first (nearest the command), sees
    it fall in the look-ahead, and walks the cycle on the survivor; the run is the survivor's."""
    runner = lookahead_runner[0]
    x0 = full.nominal_start(runner["sols"][0])
    out = swm.predict_schedule(runner, x0, 0, [0.05, 0.05], horizon=1, config=CONFIG)
    assert out["survived"] and out["cycles_completed"] == 2
    assert out["switches"] == [
        {
            "phase": 0,
            "from": "shove",
            "to": "keep",
            "reason": "commanded speed: the nearest gait that survives the look-ahead",
        }
    ]
    assert [r["lookahead"][0]["id"] for r in out["per_cycle"]] == ["shove", "shove"]
    assert all(not r["lookahead"][0]["survived"] and r["lookahead"][1]["survived"] for r in out["per_cycle"])
    assert [r["commanded_speed"] for r in out["per_cycle"]] == [0.05, 0.05]
    keep = full.simulate_full(runner["sols"][1], x0, runner["laws"][1], config=CONFIG, cycles=1)
    np.testing.assert_allclose(
        out["per_cycle"][0]["duration"], float(np.asarray(keep.duration).sum()), rtol=1e-12
    )
