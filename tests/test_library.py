"""The gait library (semiquad_jax.library): the batched distance against the one-gait transverse
coordinates, the exactness of the padding, the data format and its bad input, the supervisor's rule.

The orbits are the two bundled rigid gaits.  The library tests need controller files; building real
ones takes minutes, so :func:`write_controller` writes the part of a controller file the library
reads (the orbit's tables as the transverse model, the weights, the gait) with zero A, B, jumps and
gains.  The slow test at the end builds a real controller and checks that its tables agree with the
cheap ones.
"""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import semiquad_jax as sq
from semiquad_jax import full, reduced
from semiquad_jax.bezier import elevate
from semiquad_jax.cli import main
from semiquad_jax.control.closed_loop import transverse_error
from semiquad_jax.control.controller import FORMAT as CONTROLLER_FORMAT
from semiquad_jax.control.controller import TM_FIELDS
from semiquad_jax.control.transverse import TransverseModel, hermite_speed, nominal_state
from semiquad_jax.hybrid import SimConfig, simulate_reduced
from semiquad_jax.library import distance as dist
from semiquad_jax.library import supervisor as sup
from semiquad_jax.library.store import INDEX, LibraryError, add_entry, load_library

GAITS = ("realisable_medium_deg3", "rigid_medium_deg3")
SAMPLES = 17
Q_DIAG = np.array([10.0] + [100.0] * 4 + [1.0] * 4)


@pytest.fixture(scope="module")
def orbits():
    """{name: (gait, reduced solution with a SAMPLES-point grid, OrbitTable)} of the bundled gaits."""
    config = SimConfig.for_impact("rigid", grid=SAMPLES, rtol=1e-11, atol=1e-11)
    out = {}
    for name in GAITS:
        gait = sq.load_gait(f"bundled:{name}")
        sol = simulate_reduced(gait, config=config)
        assert int(sol.status) == 0
        out[name] = (gait, sol, dist.orbit_table(sol))
    return out


def transverse_model(sol, table) -> TransverseModel:
    """A TransverseModel with the orbit's tables (what transverse_error reads), the linearisation zero."""
    ph = sol.phases
    n = table.samples
    return TransverseModel(
        t=ph.t_grid, theta=table.theta, thetadot=ph.thetadot_grid, y_slope=table.y_slope,
        a=jnp.zeros((4, n, 9, 9)), b=jnp.zeros((4, n, 9, 4)), duration=ph.duration,
        theta_start=ph.theta_start, thetadot_start=ph.thetadot_start, points=ph.points,
        theta_a=ph.theta_a, theta_b=ph.theta_b, jumps=jnp.zeros((4, 9, 9)), transitions=jnp.zeros((4, 9, 9)),
    )  # fmt: skip


def write_controller(path, gait, sol, table, impact="rigid", q_diag=Q_DIAG, **extra):
    """A controller directory with the fields the library reads (module docstring)."""
    tm = transverse_model(sol, table)
    data = {
        "format": CONTROLLER_FORMAT,
        "id": gait.name,
        "impact": impact,
        "thetadot0": float(gait.thetadot0),
        "gait": gait.to_dict(),
        "weights": {"q": np.diag(q_diag).tolist(), "r": (0.01 * np.eye(4)).tolist()},
        "transverse_model": {f: np.asarray(getattr(tm, f)).tolist() for f in TM_FIELDS},
        "gains": {"sdp": np.zeros((4, table.samples, 4, 9)).tolist()},
        **extra,
    }
    path.mkdir(parents=True, exist_ok=True)
    (path / "controller.json").write_text(json.dumps(data))
    return path


def random_states(sol, k, count, scale, seed):
    """Full states near phase k of the orbit: orbit samples plus random errors of size `scale`."""
    rng = np.random.default_rng(seed)
    ph = sol.phases
    idx = rng.integers(0, SAMPLES, count)
    xs = []
    for i in idx:
        x = np.asarray(nominal_state(ph.curve(k), ph.theta_grid[k, i], ph.thetadot_grid[k, i]))
        xs.append(x + scale * rng.standard_normal(10))
    return xs


# ----------------------------------------------------------------------------- distance
def test_padding_leaves_the_hermite_table_unchanged(orbits):
    _, _, t = orbits[GAITS[0]]
    for k in range(4):
        th, y, s = (np.asarray(a[k]) for a in (t.theta, t.y_nodes, t.y_slope))
        pth, py, ps = dist.pad_table(th, y, s, SAMPLES + 7)
        assert pth.shape == (SAMPLES + 7,)
        lo, hi = min(th[0], th[-1]), max(th[0], th[-1])
        width = hi - lo
        probe = np.linspace(lo - 0.5 * width, hi + 0.5 * width, 301)  # inside, on the pads and beyond
        a = np.asarray(jax.vmap(lambda v, th=th, y=y, s=s: hermite_speed(th, y, s, v))(probe))
        b = np.asarray(jax.vmap(lambda v, th=pth, y=py, s=ps: hermite_speed(th, y, s, v))(probe))
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12 * np.abs(y).max())
        assert not np.allclose(pth[SAMPLES:], th[-1])  # the pads are new nodes, not repeats


def test_own_nominal_state_is_at_distance_zero(orbits):
    stack = dist.stack_orbits([orbits[n][2] for n in GAITS], Q_DIAG, GAITS)
    for g, name in enumerate(GAITS):
        _, sol, table = orbits[name]
        ph = sol.phases
        for k in range(4):
            for i in (0, 5, SAMPLES - 2):  # at nodes: x⊥ = 0 to rounding
                x = nominal_state(ph.curve(k), ph.theta_grid[k, i], ph.thetadot_grid[k, i])
                xp, d = dist.distances(stack, x, k)
                assert float(d[g]) < 1e-9 * np.sqrt(Q_DIAG[0]) * float(table.y_nodes[k].max())
            # between nodes, on the exact orbit (Y* by quadrature of the integral of motion): the
            # Hermite table's interpolation error only (at 17 samples a phase at most 1.3e-3 of
            # max Y* on these gaits, where the nodes, uniform in time, are far apart in θ), none in y, ẏ
            th = 0.5 * (ph.theta_grid[k, 3] + ph.theta_grid[k, 4])
            y_exact = reduced.speed_profile(
                sq.RobotParams(), ph.curve(k), ph.theta_start[k], ph.thetadot_start[k], th
            )[0]
            x = nominal_state(ph.curve(k), th, jnp.sqrt(y_exact))
            xp, d = dist.distances(stack, x, k)
            assert abs(float(xp[g, 0])) < 2e-3 * float(table.y_nodes[k].max())
            assert float(jnp.max(jnp.abs(xp[g, 1:]))) < 1e-12
            assert float(d[1 - g]) > 30 * float(d[g])  # the other gait's orbit is elsewhere


def test_vmapped_distance_equals_transverse_error_one_gait_at_a_time(orbits):
    stack = dist.stack_orbits([orbits[n][2] for n in GAITS], Q_DIAG, GAITS)
    models = [transverse_model(orbits[n][1], orbits[n][2]) for n in GAITS]
    q = np.diag(Q_DIAG)
    for k in range(4):
        for x in random_states(orbits[GAITS[k % 2]][1], k, 3, 0.05, seed=k):
            xp, d = dist.distances(stack, x, k)
            for g, tm in enumerate(models):
                ref = np.asarray(transverse_error(tm, jnp.asarray(x), k))
                np.testing.assert_allclose(np.asarray(xp[g]), ref, rtol=1e-12, atol=1e-12)
                assert float(d[g]) == pytest.approx(float(np.sqrt(ref @ q @ ref)), rel=1e-12)
            assert np.abs(np.asarray(xp)).max() > 1e-3  # the states are off the orbits


def test_mixed_degrees_and_table_lengths_stack_exactly(orbits):
    """A gait elevated to degree 5 and a table cut to 9 nodes, stacked with the others: each gait's
    x⊥ is what it is alone."""
    (_, sol_a, ta), (_, _, tb) = orbits[GAITS[0]], orbits[GAITS[1]]
    elevated = dataclasses.replace(tb, points=elevate(tb.points, 5))
    # a table of every other node: another length, the same orbit
    short = dataclasses.replace(
        ta, theta=ta.theta[:, ::2], y_nodes=ta.y_nodes[:, ::2], y_slope=ta.y_slope[:, ::2]
    )
    mixed = dist.stack_orbits([short, elevated], Q_DIAG)
    assert mixed.orbits.points.shape == (2, 4, 4, 6) and mixed.orbits.theta.shape == (2, 4, SAMPLES)
    alone = [dist.stack_orbits([t], Q_DIAG) for t in (short, tb)]
    for k in range(4):
        for x in random_states(sol_a, k, 2, 0.03, seed=10 + k):
            xp, d = dist.distances(mixed, x, k)
            for g, s in enumerate(alone):
                xa, da = dist.distances(s, x, k)
                np.testing.assert_allclose(np.asarray(xp[g]), np.asarray(xa[0]), rtol=1e-11, atol=1e-11)
                assert float(d[g]) == pytest.approx(float(da[0]), rel=1e-11)


def test_distances_over_a_batch_of_states_and_weights(orbits):
    stack = dist.stack_orbits([orbits[n][2] for n in GAITS], Q_DIAG, GAITS)
    xs = jnp.stack(random_states(orbits[GAITS[0]][1], 2, 4, 0.02, seed=3))
    xp, d = jax.vmap(lambda x: dist.distances(stack, x, 2))(xs)
    loop = [dist.distances(stack, x, 2) for x in xs]
    np.testing.assert_allclose(np.asarray(d), np.stack([np.asarray(v[1]) for v in loop]), rtol=1e-13)
    w = dist.check_weights(np.ones(9), 2)
    _, d1 = dist.distances(stack, xs[0], 2, w)
    np.testing.assert_allclose(np.asarray(d1), np.linalg.norm(np.asarray(xp[0]), axis=-1), rtol=1e-12)


@pytest.mark.parametrize(
    ("weights", "needle"),
    [
        (np.ones(8), "must have shape"),
        (np.full(9, np.nan), "finite"),
        (np.triu(np.ones((9, 9))), "symmetric"),
        (-np.eye(9), "positive semidefinite"),
    ],
)
def test_bad_weights(weights, needle):
    with pytest.raises(ValueError, match=needle):
        dist.check_weights(weights, 3)


def test_stack_bad_input(orbits):
    with pytest.raises(ValueError, match="empty"):
        dist.stack_orbits([])
    with pytest.raises(ValueError, match="`ids`"):
        dist.stack_orbits([orbits[GAITS[0]][2]], ids=["a", "b"])


# ----------------------------------------------------------------------------- the library on disk
@pytest.fixture(scope="module")
def controllers(orbits, tmp_path_factory):
    root = tmp_path_factory.mktemp("controllers")
    return {n: write_controller(root / n, *orbits[n]) for n in GAITS}


@pytest.fixture(scope="module")
def library(controllers, tmp_path_factory):
    lib = tmp_path_factory.mktemp("lib") / "LIB"
    for n in GAITS:
        add_entry(lib, f"bundled:{n}", controllers[n])
    return lib


def test_add_indexes_the_gaits_metrics(library):
    index = json.loads((library / INDEX).read_text())
    assert index["impact"] == "rigid" and len(index["entries"]) == 2
    for rec in index["entries"]:
        meta = json.loads(sq.gait.bundled_gait_files()[rec["id"]].read_text())["metadata"]["metrics"]
        for key in ("T_tot", "speed", "step_length", "cost_of_transport"):
            assert rec[key] == pytest.approx(meta[key], rel=1e-6), key
        assert (library / rec["gait"]).is_file() and (
            library / rec["controller"] / "controller.json"
        ).is_file()
        assert rec["degree"] == 3 and rec["samples"] == SAMPLES and rec["basin"] is None


def test_load_library_and_its_distances(library, orbits):
    lib = sq.load_library(library)
    assert lib.ids == list(GAITS) and not lib.broken
    assert float(lib[GAITS[1]].gait.thetadot0) == pytest.approx(float(orbits[GAITS[1]][0].thetadot0))
    np.testing.assert_allclose(lib[GAITS[0]].weights, np.diag(Q_DIAG))
    x = random_states(orbits[GAITS[1]][1], 1, 1, 0.02, seed=5)[0]
    got = lib.distances(x, 1)
    direct = dist.distances(dist.stack_orbits([orbits[n][2] for n in GAITS], Q_DIAG), x, 1)[1]
    for g, n in enumerate(GAITS):
        assert got[n][1] == pytest.approx(float(direct[g]), rel=1e-12)


def test_a_broken_entry_blocks_no_other(library, tmp_path):
    import shutil

    lib_dir = tmp_path / "LIB"
    shutil.copytree(library, lib_dir)
    (lib_dir / "gaits" / f"{GAITS[0]}.json").unlink()
    lib = load_library(lib_dir)
    assert [e.id for e in lib.broken] == [GAITS[0]] and "gait file missing" in lib.broken[0].error
    assert lib.stack().ids == (GAITS[1],)
    with pytest.raises(LibraryError, match="broken"):
        lib.stack(ids=[GAITS[0]])
    # a controller that is no longer a controller file: found when it is read
    (lib_dir / "controllers" / GAITS[1] / "controller.json").write_text("{}")
    lib = load_library(lib_dir)
    assert [e.id for e in lib.check()] == list(GAITS) and "not a controller file" in lib[GAITS[1]].error
    with pytest.raises(LibraryError, match="no usable gait"):
        lib.stack()


def test_show_lists_broken_entries(library, tmp_path, capsys):
    import shutil

    lib_dir = tmp_path / "LIB"
    shutil.copytree(library, lib_dir)
    (lib_dir / "controllers" / GAITS[1] / "controller.json").unlink()
    plot = tmp_path / "lib.png"
    assert main(["library", "show", str(lib_dir), "--json", "--plot", str(plot)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [r["status"] for r in out["entries"]] == ["ok", "broken"]
    assert "controller file missing" in out["entries"][1]["error"]
    assert plot.stat().st_size > 1000
    assert main(["library", "show", str(lib_dir)]) == 0
    text = capsys.readouterr().out
    assert f"{GAITS[1]}" in text and "broken: controller file missing" in text and "0.0636" in text


def test_robustness_block_goes_into_the_index(orbits, controllers, tmp_path, capsys):
    block = {
        "id": GAITS[0],
        "law": "sdp",
        "cycles": 10,
        "surviving_fraction": 0.6,
        "half_widths": {
            "thetadot": {"minus": -0.15, "plus": 0.2, "minus_bounded": True, "plus_bounded": True},
            "floor": {"minus": -0.005, "plus": 0.01, "minus_bounded": True, "plus_bounded": False},
        },
    }
    rob = tmp_path / "rob.json"
    rob.write_text(json.dumps(block))
    lib = tmp_path / "LIB"
    args = ["library", "add", str(lib), f"bundled:{GAITS[0]}", "--controller", str(controllers[GAITS[0]])]
    assert main([*args, "--robustness", str(rob), "--id", "with_basin", "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["basin"]["half_widths"]["thetadot"]["plus"] == 0.2 and rec["basin_source"] == "file"
    assert main(["library", "show", str(lib)]) == 0
    text = capsys.readouterr().out
    assert "-0.15…+0.2" in text and "-5…≥+10" in text  # the floor's upper side reached the grid's end
    # a block of another gait is refused
    rob.write_text(json.dumps({**block, "id": "other"}))
    assert main([*args, "--robustness", str(rob), "--id", "x"]) == 2
    assert "measured gait 'other'" in capsys.readouterr().err


def _one_line_error(capsys, argv, needle):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and needle in err, err


def test_add_bad_input(orbits, controllers, library, tmp_path, capsys):
    lib = tmp_path / "LIB"
    gait, sol, table = orbits[GAITS[0]]
    ctrl = str(controllers[GAITS[0]])
    add = ["library", "add", str(lib), f"bundled:{GAITS[0]}", "--controller"]
    _one_line_error(capsys, [*add, str(tmp_path / "nothing")], "cannot read controller")
    _one_line_error(
        capsys,
        ["library", "add", str(lib), f"bundled:{GAITS[1]}", "--controller", ctrl],
        "is not the gait of",
    )
    _one_line_error(capsys, [*add, ctrl, "--id", "../x"], "--id '../x'")
    assert main([*add, ctrl]) == 0
    capsys.readouterr()
    _one_line_error(capsys, [*add, ctrl], "already has an entry")
    thesis = write_controller(tmp_path / "thesis", gait, sol, table, impact="thesis")
    _one_line_error(
        capsys, [*add, str(thesis), "--id", "t"], "impact mode 'thesis' differs from the library's 'rigid'"
    )
    heavy = sq.RobotParams(mass=(0.5, 3.21, 6.618, 3.21, 0.40))
    from semiquad_jax.library.store import params_record

    other = write_controller(tmp_path / "other", gait, sol, table, robot_params=params_record(heavy))
    _one_line_error(capsys, [*add, str(other), "--id", "o"], "different robot parameters")
    # a corrupt index: one line, and the index is left as it was
    (lib / INDEX).write_text("{not json")
    _one_line_error(capsys, [*add, ctrl, "--id", "y"], "is not valid JSON")
    assert (lib / INDEX).read_text() == "{not json"
    _one_line_error(capsys, ["library", "show", str(lib)], "is not valid JSON")
    (lib / INDEX).write_text(json.dumps({**json.loads((library / INDEX).read_text()), "entries": []}))
    _one_line_error(capsys, ["library", "show", str(lib)], "holds no gaits")
    _one_line_error(capsys, ["library", "show", str(tmp_path / "none")], "no library index")


def test_index_entry_of_another_robot_is_broken(library, tmp_path):
    import shutil

    lib_dir = tmp_path / "LIB"
    shutil.copytree(library, lib_dir)
    index = json.loads((lib_dir / INDEX).read_text())
    index["entries"][0]["robot_params_hash"] = "0" * 16
    index["entries"][1]["impact"] = "thesis"
    (lib_dir / INDEX).write_text(json.dumps(index))
    lib = load_library(lib_dir)
    assert "robot parameters" in lib[0].error and "impact mode 'thesis'" in lib[1].error
    index["robot_params"]["gravity"] = 1.0
    (lib_dir / INDEX).write_text(json.dumps(index))
    with pytest.raises(LibraryError, match="does not match"):
        load_library(lib_dir)


# ----------------------------------------------------------------------------- the supervisor's rule
def test_basin_errors_are_the_measured_axes_at_the_nominal_start(orbits):
    stack = dist.stack_orbits([orbits[n][2] for n in GAITS], Q_DIAG, GAITS)
    _, sol, _ = orbits[GAITS[0]]
    x = full.perturb_state(full.nominal_start(sol), {"thetadot": 0.1, "dq3": -0.2})
    e = np.asarray(sup.basin_errors(stack, x, 0))
    expected = np.zeros(9)
    expected[sup.AXIS_COMPONENT["thetadot"]], expected[sup.AXIS_COMPONENT["dq3"]] = 0.1, -0.2
    np.testing.assert_allclose(e[0], expected, atol=1e-9)
    # the other gait: its own orbit point at this θ, not the perturbation
    assert np.abs(e[1] - expected).max() > 1e-2
    # in phase 3 (θ̇ < 0), on the orbit at a node: zero error, the orbit's rate taken with its sign
    ph = sol.phases
    x3 = nominal_state(ph.curve(2), ph.theta_grid[2, 6], ph.thetadot_grid[2, 6])
    assert float(ph.thetadot_grid[2, 6]) < 0
    np.testing.assert_allclose(np.asarray(sup.basin_errors(stack, x3, 2))[0], 0.0, atol=1e-9)
    lower, upper, known = sup.basin_bounds(
        [
            {
                "half_widths": {
                    "thetadot": {"minus": -0.15, "plus": 0.12},
                    "floor": {"minus": -0.01, "plus": 0.01},
                }
            },
            None,
        ]
    )
    j = sup.AXIS_COMPONENT["thetadot"]
    assert known.tolist() == [True, False] and upper[0, j] == 0.12 and lower[0, j] == -0.15
    assert np.isinf(upper[0, 0]) and np.isinf(lower[1, j])
    assert sup.inside_basins(e, lower, upper, known).tolist() == [True, False]
    assert sup.inside_basins(e, lower, upper, known, margin=0.2).tolist() == [False, False]  # 0.1 > 0.8·0.12


@pytest.mark.parametrize(
    ("d", "inside", "current", "expected"),
    [
        ([1.0, 0.5, 2.0], [True, True, False], 0, (0, 0)),  # own basin: stay though another is nearer
        ([1.0, 0.5, 0.7], [False, False, True], 0, (2, 1)),  # another basin: switch to it
        ([1.0, 0.5, 0.4], [False, True, True], 0, (2, 1)),  # the nearest of the holding basins
        ([1.0, 0.5, 2.0], [False, False, False], 0, (1, 2)),  # no basin: the nearest, beyond hysteresis
        ([0.3, 0.5, 2.0], [False, False, False], 0, (0, 3)),  # no basin: already the nearest
        ([1.0, 0.85, 2.0], [False, False, False], 0, (0, 4)),  # nearer, but within 20 %
        ([np.nan, 0.85, 2.0], [False, False, False], 0, (1, 2)),  # a non-finite distance is infinitely far
    ],
)
def test_decide(d, inside, current, expected):
    got = sup.decide(jnp.asarray(d), jnp.asarray(inside), current)
    assert (int(got[0]), int(got[1])) == expected
    jitted = jax.jit(sup.decide)(jnp.asarray(d), jnp.asarray(inside), current, 0.2)
    assert (int(jitted[0]), int(jitted[1])) == expected


def test_hysteresis_stops_chattering():
    """Two orbits whose distances alternate by ±5 %: no switch with 20 % hysteresis, every time without."""
    current_h, current_0, switches_h, switches_0 = 0, 0, 0, 0
    for i in range(10):
        d = jnp.asarray([1.0 + 0.05 * (-1) ** i, 1.0 - 0.05 * (-1) ** i])
        none = jnp.zeros(2, bool)
        nxt_h, _ = sup.decide(d, none, current_h, 0.2)
        nxt_0, _ = sup.decide(d, none, current_0, 0.0)
        switches_h += int(nxt_h) != current_h
        switches_0 += int(nxt_0) != current_0
        current_h, current_0 = int(nxt_h), int(nxt_0)
    assert switches_h == 0 and switches_0 >= 9
    with pytest.raises(ValueError, match="hysteresis"):
        sup.decide(jnp.ones(2), jnp.zeros(2, bool), 0, 1.0)


def test_supervise_hands_a_state_to_the_gait_whose_basin_holds_it(orbits):
    stack = dist.stack_orbits([orbits[n][2] for n in GAITS], Q_DIAG, GAITS)
    basins = [{"half_widths": {"thetadot": {"minus": -0.2, "plus": 0.2}}}] * 2
    lower, upper, known = sup.basin_bounds(basins)
    _, sol, _ = orbits[GAITS[0]]
    x = full.perturb_state(full.nominal_start(sol), {"thetadot": 0.1})
    choice, reason, d, inside = sup.supervise(stack, x, 0, 0, lower, upper, known)
    assert (int(choice), int(reason)) == (0, 0) and inside.tolist() == [True, False]
    choice, reason, *_ = sup.supervise(stack, x, 0, 1, lower, upper, known)
    assert (int(choice), int(reason)) == (0, 1)
    x_far = full.perturb_state(full.nominal_start(sol), {"thetadot": 0.3})
    choice, reason, d, inside = sup.supervise(stack, x_far, 0, 1, lower, upper, known)
    assert not bool(inside.any()) and int(choice) == 0 and int(reason) == 2 and float(d[0]) < float(d[1])


# ----------------------------------------------------------------------------- a real controller
@pytest.mark.slow
def test_real_controller_tables_agree_with_the_orbit_table(orbits, tmp_path):
    """The transverse model of `semiquad control` (linearise_orbit) holds the same tables as
    orbit_table of the reduced cycle, and a library built from it gives the same distances."""
    from semiquad_jax.control.controller import build_controller
    from semiquad_jax.control.riccati import Weights

    gait = sq.load_gait(f"bundled:{GAITS[0]}")
    # Given weights: the tables do not depend on them, and the weight selection is not under test.
    summary, data, tm, _, _ = build_controller(
        gait, "rigid", samples=9, sdp_functions=6, polish_sweeps=1, weights=Weights()
    )
    ctrl = tmp_path / "C"
    ctrl.mkdir()
    (ctrl / "controller.json").write_text(json.dumps(data))
    polished = dataclasses.replace(gait, thetadot0=jnp.asarray(data["thetadot0"]))
    sol = simulate_reduced(polished, config=SimConfig.for_impact("rigid", grid=9, rtol=1e-12, atol=1e-12))
    cheap, real = dist.orbit_table(sol), dist.table_from_model(tm)
    for f, tol in (("theta", 1e-8), ("y_nodes", 1e-8), ("y_slope", 1e-7), ("points", 1e-8)):
        a, b = np.asarray(getattr(cheap, f)), np.asarray(getattr(real, f))
        assert np.abs(a - b).max() < tol * np.abs(b).max(), f
    add_entry(tmp_path / "LIB", f"bundled:{GAITS[0]}", ctrl)
    lib = load_library(tmp_path / "LIB")
    x = random_states(sol, 3, 1, 0.02, seed=7)[0]
    xp, d = lib.distances(x, 3)[GAITS[0]]
    np.testing.assert_allclose(
        xp, np.asarray(transverse_error(tm, jnp.asarray(x), 3)), rtol=1e-12, atol=1e-12
    )
