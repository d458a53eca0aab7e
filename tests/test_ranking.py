"""Gaits ranked by robustness (semiquad_jax.ranking): the order, the blocks, the bad input; the
controllers and closed loops are replaced by made-up blocks (they are tested in test_robustness)."""

import pytest

from semiquad_jax import cli, ranking


def _block(minus, plus, floor_minus=-0.005, floor_plus=0.005, fraction=0.5):
    return {
        "half_widths": {
            "thetadot": {"minus": minus, "plus": plus},
            "floor": {"minus": floor_minus, "plus": floor_plus},
        },
        "surviving_fraction": fraction,
        "law": "sdp_polished",
        "weights": [0.1, 1600.0, 8.0, 0.01],
    }


def test_rank_by_robustness_orders_by_basin_then_floor_then_cost(monkeypatch):
    blocks = {
        "a": _block(-0.1, 0.1),  # cheapest, narrow
        "b": _block(-0.3, 0.2),  # widest θ̇0 basin (smaller side 0.2)
        "c": _block(-0.2, 0.4, -0.01, 0.01),  # same θ̇0 smaller side as b, wider floor: first
        "d": {"error": "gait 'd': no controller"},
    }
    jobs_seen = []

    def fake_map(fn, jobs, workers):
        jobs_seen.extend(jobs)
        return [blocks[job[0]] for job in jobs]

    monkeypatch.setattr("semiquad_jax.design.parallel.map_in_workers", fake_map)
    records = [{"start": i, "cost": c} for i, c in enumerate([1.0, 1.1, 1.2, 1.3, 1.4])]
    out = ranking.rank_by_robustness(records, ["a", "b", "c", "d", "e"], "rigid", top=4, workers=2)
    assert [r["start"] for r in out] == [2, 1, 0, 3, 4]  # c, b, a, d (no controller: last of the top), e
    # One worker: the gaits one after another in this process, the same ranking.
    monkeypatch.setattr(ranking, "gait_robustness", lambda job: dict(blocks[job[0]], seconds=0.0))
    here = ranking.rank_by_robustness(records, ["a", "b", "c", "d", "e"], "rigid", top=4, workers=1)
    assert [r["start"] for r in here] == [2, 1, 0, 3, 4]
    assert "robustness" not in out[-1] and out[3]["robustness"]["error"]
    assert len(jobs_seen) == 4 and jobs_seen[0][1] == "rigid"
    dist = ranking.robustness_distribution(out)
    assert (
        dist["gaits"] == 3 and dist["thetadot_plus"]["max"] == 0.4 and dist["thetadot_minus"]["min"] == -0.3
    )
    table = ranking.ranked_table(out[:4])
    assert table[0]["start"] == 2 and table[0]["half_widths"]["floor"]["plus"] == 0.01 and "error" in table[3]


def test_rank_by_robustness_refuses_more_gaits_than_confirmed():
    records = [{"start": 0, "cost": 1.0}]
    with pytest.raises(ranking.RankingError, match="larger than the number of confirmed gaits"):
        ranking.rank_by_robustness(records, ["a"], "rigid", top=2)
    with pytest.raises(ValueError, match="`top` must be >= 1"):
        ranking.rank_by_robustness(records, ["a"], "rigid", top=0)


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--rank", "robustness", "--top", "0"], "--top must be in [1, --starts = 4], got 0"),
        (["--rank", "robustness", "--top", "5"], "--top must be in [1, --starts = 4], got 5"),
        (
            ["--rank", "robustness", "--solver", "penalty"],
            "--rank robustness works with the constrained search only",
        ),
        (["--rank-floor", "none"], "--rank-errors and --rank-floor need --rank robustness"),
        (
            ["--rank", "robustness", "--top", "2", "--rank-errors", "speed=0:1:3"],
            "--rank-errors: grid axis 'speed=0:1:3': unknown name 'speed'",
        ),
        (
            ["--rank", "robustness", "--top", "2", "--rank-floor", "0.01:-0.01:3"],
            "--rank-floor: grid axis floor: need LO <= HI",
        ),
    ],
)
def test_design_rank_flags_bad_input_is_one_line(tmp_path, capsys, extra, needle):
    argv = ["design", "--order", "3", "--step-length", "0.0636", "--free-configuration", "--realisable",
            "--starts", "4", "--out", str(tmp_path / "d"), *extra]  # fmt: skip
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_a_gait_whose_controller_breaks_is_an_error_row_and_a_resumed_ranking_reuses_controllers(
    monkeypatch, tmp_path
):
    """Any failure building one gait's controller or measuring it (here a NaN in numpy's linear
    algebra) is that gait's error block, not the end of the ranking; with `reuse` a controller
    file already there is loaded instead of built."""
    import numpy as np

    from semiquad_jax.control import controller as ctl
    from semiquad_jax.control import robustness as rb

    gait = type("G", (), {"name": "g"})()
    axes = rb.grid_axes({"thetadot": (-0.1, 0.1, 3)}, None)

    def broken(gait, impact):
        raise np.linalg.LinAlgError("Array must not contain infs or NaNs")

    monkeypatch.setattr(ctl, "build_controller", broken)
    block = ranking.gait_robustness((gait, "rigid", 2, str(tmp_path / "g"), axes))
    assert block["error"] == "LinAlgError: Array must not contain infs or NaNs"
    (tmp_path / "g").mkdir()
    (tmp_path / "g" / "controller.json").write_text("{}")
    data = {"default_law": "sdp", "weights_diagonal": [1, 2, 3, 4], "summary": {}}
    summary = {f"spectral_radius_{n}": 0.1 for n in ("sdp", "sdp_polished", "reference")}
    monkeypatch.setattr(ranking, "_reused_controller", lambda g, p: (summary, data, None, None, None))
    monkeypatch.setattr(ctl, "make_law", lambda *a: "law")
    fake = {"half_widths": {}, "surviving_fraction": 1.0, "verdict_counts": {}, "axes": {}, "cycles": 2}
    monkeypatch.setattr(rb, "measure", lambda *a: fake)
    block = ranking.gait_robustness((gait, "rigid", 2, str(tmp_path / "g"), axes, True))
    assert "error" not in block and block["law"] == "sdp"  # built again it would have raised
    assert "error" in ranking.gait_robustness((gait, "rigid", 2, str(tmp_path / "g"), axes, False))
