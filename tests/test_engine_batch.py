"""Many MuJoCo walks in worker processes (engine/batch.py): the same walks as one at a time, in the
order of the cases, a fall reported as such, malformed cases refused before any walk."""

from pathlib import Path

import pytest

pytest.importorskip("mujoco")

import semiquad_jax as sq  # noqa: E402
from semiquad_jax.engine.batch import check_case, walk_batch  # noqa: E402
from semiquad_jax.engine.walk import WalkSettings  # noqa: E402

DATA = Path(sq.__file__).parent / "data"


def test_two_cheap_cases_in_two_workers_are_the_walks_of_one_process(capsys):
    """Constraint PD for one gait cycle: the nominal start walks it, a start 2 rad/s too fast
    falls in phase 1 (and ends first); two workers give what one process gives, in the cases'
    order, with one progress line per walk."""
    gait = sq.load_gait(DATA / "realisable_medium_deg3.json")
    cases = [{}, {"thetadot": 2.0, "floor": 0.002}]
    settings = WalkSettings(steps=1)
    parallel = walk_batch(gait, None, cases, workers=2, law="pd", settings=settings)
    lines = capsys.readouterr().err.strip().splitlines()
    serial = walk_batch(gait, None, cases, workers=1, law="pd", settings=settings, progress=None)
    assert len(lines) == 2 and all(line.startswith("mujoco [") for line in lines)
    assert [r["case"] for r in parallel] == cases
    assert parallel[0]["error"] is None and parallel[0]["survived"] and parallel[0]["steps_walked"] == 1
    assert parallel[1]["errors"] == {"thetadot": 2.0} and parallel[1]["floor"] == 0.002
    assert parallel[1]["error"] is None and not parallel[1]["survived"] and parallel[1]["failed_phase"] == 1
    assert parallel[1]["failure"].startswith("fell")
    for a, b in zip(parallel, serial, strict=True):
        for key in ("survived", "steps_walked", "failure", "failed_phase", "sim_time_s", "peak_torque"):
            assert a[key] == b[key], key


@pytest.mark.parametrize(
    "case, message",
    [
        ({"omega": 0.1}, "not allowed"),
        ({"thetadot": float("nan")}, "finite"),
        ({"thetadot": "fast"}, "number"),
        ({"floor": 0.2}, "floor"),
        ([("thetadot", 0.1)], "dict"),
    ],
)
def test_malformed_cases_are_refused_with_one_line(case, message):
    with pytest.raises(ValueError, match=message):
        check_case(case)
    gait = sq.load_gait(DATA / "realisable_medium_deg3.json")
    with pytest.raises(ValueError, match=message):
        walk_batch(gait, None, [{}, case], law="pd")


def test_a_gain_law_without_a_controller_is_refused_before_any_walk():
    gait = sq.load_gait(DATA / "realisable_medium_deg3.json")
    with pytest.raises(ValueError, match="needs a controller"):
        walk_batch(gait, None, [{}], law="sdp")


def test_walk_grid_holds_the_full_models_verdicts_against_the_walks():
    """walk_grid walks the points of a robustness result and counts where the two models agree:
    a full-model verdict that the walk contradicts is a disagreement, listed with both sides, and
    `max_points` walks an even subset."""
    from semiquad_jax.engine.batch import walk_grid

    gait = sq.load_gait(DATA / "realisable_medium_deg3.json")
    # The points as control.robustness.measure writes them; the nominal start walks one cycle
    # under the PD and the 2 rad/s one falls (the test above), so the full model's "survived" at
    # +2 is the one that disagrees.
    result = {
        "axes": {"thetadot": [0.0, 2.0]},
        "points": [
            {"thetadot": 0.0, "survived": True, "verdict": "survived", "failed_phase": None},
            {"thetadot": 2.0, "survived": True, "verdict": "survived", "failed_phase": None},
        ],
    }
    out = walk_grid(gait, None, result, steps=1, workers=1, law="pd", progress=None)
    assert [p["case"] for p in out["points"]] == [{"thetadot": 0.0}, {"thetadot": 2.0}]
    assert [p["mujoco_survived"] for p in out["points"]] == [True, False]
    assert out["agreement"] == 0.5 and [p["index"] for p in out["disagreements"]] == [1]
    assert out["disagreements"][0]["failure"].startswith("fell")
    one = walk_grid(gait, None, result, steps=1, workers=1, law="pd", max_points=1, progress=None)
    assert len(one["points"]) == 1
    with pytest.raises(ValueError, match="max_points"):
        walk_grid(gait, None, result, law="pd", max_points=0)
