"""Bezier virtual constraints (bezier.py) and gaits as data (gait.py): identities, files, validation."""

from __future__ import annotations

import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import semiquad_jax as sq
from semiquad_jax.bezier import bernstein, bezier, elevate, reparametrise
from semiquad_jax.gait import (
    THESIS_GAITS_FILE,
    ColumnRules,
    Gait,
    PhaseCurve,
    bundled_gait_files,
    double_support_angle,
    load_entries,
    load_gait,
    load_gaits,
    save_gait,
)
from semiquad_jax.params import RobotParams

DEGREES = [2, 3, 4, 6]


def random_curve(rng, degree, decreasing=False):
    points = rng.normal(size=(4, degree + 1))
    theta_a = rng.uniform(0.5, 2.5)
    width = rng.uniform(0.2, 1.0) * (-1.0 if decreasing else 1.0)
    return jnp.asarray(points), theta_a, theta_a + width


def de_casteljau(points, s):
    """Independent evaluation of a Bezier curve (valid for any s, also outside [0, 1])."""
    p = np.array(points, dtype=float)
    while p.shape[-1] > 1:
        p = (1.0 - s) * p[..., :-1] + s * p[..., 1:]
    return p[..., 0]


# ------------------------------------------------------------------------------------------ Bezier


@pytest.mark.parametrize("degree", DEGREES)
@pytest.mark.parametrize("decreasing", [False, True], ids=["increasing", "decreasing"])
def test_bezier_end_point_identities(degree, decreasing):
    rng = np.random.default_rng(100 + degree + 10 * decreasing)
    points, ta, tb = random_curve(rng, degree, decreasing)
    p = np.asarray(points)
    width = tb - ta
    value_a, first_a, second_a = bezier(points, ta, tb, ta)
    value_b, first_b, second_b = bezier(points, ta, tb, tb)
    np.testing.assert_allclose(value_a, p[:, 0], rtol=0, atol=1e-14)
    np.testing.assert_allclose(value_b, p[:, -1], rtol=0, atol=1e-13)
    n = degree
    np.testing.assert_allclose(first_a, n * (p[:, 1] - p[:, 0]) / width, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(first_b, n * (p[:, -1] - p[:, -2]) / width, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(
        second_a, n * (n - 1) * (p[:, 2] - 2 * p[:, 1] + p[:, 0]) / width**2, rtol=1e-12, atol=1e-11
    )
    np.testing.assert_allclose(
        second_b, n * (n - 1) * (p[:, -1] - 2 * p[:, -2] + p[:, -3]) / width**2, rtol=1e-12, atol=1e-11
    )


@pytest.mark.parametrize("degree", DEGREES)
def test_bezier_matches_de_casteljau_inside_and_beyond_the_interval(degree):
    rng = np.random.default_rng(200 + degree)
    points, ta, tb = random_curve(rng, degree)
    for s in (-0.3, 0.0, 0.17, 0.5, 0.93, 1.0, 1.4):
        value, _, _ = bezier(points, ta, tb, ta + s * (tb - ta))
        np.testing.assert_allclose(value, de_casteljau(points, s), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("degree", DEGREES)
def test_bernstein_partition_of_unity(degree):
    for s in np.linspace(-0.5, 1.5, 9):
        b = np.asarray(bernstein(degree, jnp.asarray(s)))
        assert b.shape == (degree + 1,)
        assert b.sum() == pytest.approx(1.0, abs=1e-12)
        expected = [math.comb(degree, i) * (1 - s) ** (degree - i) * s**i for i in range(degree + 1)]
        np.testing.assert_allclose(b, expected, rtol=1e-13, atol=1e-14)


@pytest.mark.parametrize("degree", DEGREES)
@pytest.mark.parametrize("decreasing", [False, True], ids=["increasing", "decreasing"])
def test_bezier_derivatives_match_finite_differences(degree, decreasing):
    rng = np.random.default_rng(300 + degree + 10 * decreasing)
    points, ta, tb = random_curve(rng, degree, decreasing)
    h = 1e-5
    for s in (-0.2, 0.0, 0.3, 0.8, 1.0, 1.2):
        theta = ta + s * (tb - ta)
        _, first, second = bezier(points, ta, tb, theta)
        v_plus, d_plus, _ = bezier(points, ta, tb, theta + h)
        v_minus, d_minus, _ = bezier(points, ta, tb, theta - h)
        np.testing.assert_allclose(first, (v_plus - v_minus) / (2 * h), rtol=1e-7, atol=1e-7)
        np.testing.assert_allclose(second, (d_plus - d_minus) / (2 * h), rtol=1e-7, atol=1e-6)
        # and against automatic differentiation of the value
        auto = jax.jacfwd(lambda t: bezier(points, ta, tb, t)[0])(jnp.asarray(theta))
        np.testing.assert_allclose(first, auto, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("degree, target", [(2, 3), (3, 5), (4, 4)])
def test_degree_elevation_keeps_the_curve(degree, target):
    """Elevated control points give the same value and θ-derivatives everywhere (also beyond the
    interval), keep the end points, and each new point lies in the convex hull of the old ones."""
    pts = jax.random.normal(jax.random.PRNGKey(degree), (4, degree + 1))
    up = elevate(pts, target)
    assert up.shape == (4, target + 1)
    np.testing.assert_array_equal(up[:, [0, -1]], pts[:, [0, -1]])
    for theta in (-0.3, 0.2, 0.77, 1.1, 1.6):
        for a, b in zip(bezier(pts, 1.1, 0.2, theta), bezier(up, 1.1, 0.2, theta), strict=True):
            np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12)
    assert np.all(up.min(-1) >= pts.min(-1) - 1e-15) and np.all(up.max(-1) <= pts.max(-1) + 1e-15)
    with pytest.raises(ValueError, match="degree"):
        elevate(up, target - 1)


@pytest.mark.parametrize("degree, u0, u1", [(2, 0.0, 0.8), (3, 0.0, 1.3), (5, -0.2, 0.6), (4, 1.0, 0.0)])
def test_reparametrise_keeps_the_polynomial(degree, u0, u1):
    """A curve over [θa, θb] re-written over the sub- or extrapolated interval [θ(u0), θ(u1)] is
    the same polynomial (value and both θ-derivatives, inside and outside the new interval);
    over [0, 1] it is the identity and the new end points are the old curve's values."""
    pts = jax.random.normal(jax.random.PRNGKey(10 + degree), (4, degree + 1))
    new = reparametrise(pts, u0, u1)
    assert new.shape == pts.shape
    for ta, tb in ((0.4, 1.6), (1.6, 0.4)):  # increasing θ, and decreasing as in phases 3 and 4
        na, nb = ta + u0 * (tb - ta), ta + u1 * (tb - ta)
        for theta in (0.1, 0.5, 1.0, 1.9):
            for a, b in zip(bezier(pts, ta, tb, theta), bezier(new, na, nb, theta), strict=True):
                np.testing.assert_allclose(b, a, rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(new[:, 0], bezier(pts, ta, tb, na)[0], atol=1e-13)
        np.testing.assert_allclose(new[:, -1], bezier(pts, ta, tb, nb)[0], atol=1e-13)
    np.testing.assert_allclose(reparametrise(pts, 0.0, 1.0), pts, atol=1e-15)


def test_phase_curve_full_configuration():
    rng = np.random.default_rng(400)
    points, ta, tb = random_curve(rng, 3)
    curve = PhaseCurve(points, jnp.asarray(ta), jnp.asarray(tb))
    theta = 0.5 * (ta + tb)
    q, dq, ddq = curve.full(theta)
    phi, dphi, ddphi = curve(theta)
    np.testing.assert_allclose(q, np.concatenate([[theta], phi]), atol=0)
    np.testing.assert_allclose(dq, np.concatenate([[1.0], dphi]), atol=0)
    np.testing.assert_allclose(ddq, np.concatenate([[0.0], ddphi]), atol=0)


# ------------------------------------------------------------------------------------------- gaits


def test_thesis_file_loads_five_gaits(thesis_gaits_file, thesis_entries):
    gaits = load_gaits(thesis_gaits_file)
    assert len(gaits) == 5
    assert len({g.name for g in gaits}) == 5
    params = RobotParams()
    for g in gaits:
        entry = thesis_entries[g.name]
        assert g.degree == entry["order"]
        for k in range(4):
            np.testing.assert_array_equal(g.points[k], np.asarray(entry[f"P{k + 1}"]))
        assert float(g.thetadot0) == entry["thetadot0"]
        assert float(g.theta_e1) == entry["theta_e1"]
        assert float(g.theta_e3) == entry["theta_e3"]
        assert g.rules == ColumnRules(continuity=True, c1_at_stop=False, hzd_invariance=False)
        # all published gaits start from the double-support configuration of docs/model.md §2/§7
        assert float(double_support_angle(params, g.points[0, :, 0])) == pytest.approx(2.2, abs=1e-12)


def test_load_gait_by_id(thesis_gaits_file):
    gait = load_gait(thesis_gaits_file, "2_velocity_medium")
    assert gait.name == "2_velocity_medium"
    assert load_gait(thesis_gaits_file).name == load_gaits(thesis_gaits_file)[0].name


def test_load_gait_unknown_id(thesis_gaits_file):
    with pytest.raises(ValueError, match="no_such_gait"):
        load_gait(thesis_gaits_file, "no_such_gait")


def test_thesis_gaits_ship_with_the_package(thesis_entries):
    """`sq.thesis_gaits()` / `sq.thesis_gait(ID)`: every published entry of the shipped file, by id,
    each the gait its raw entry parses to; the file names its source."""
    assert THESIS_GAITS_FILE.parent == Path(sq.__file__).resolve().parent / "data"
    source = json.loads(THESIS_GAITS_FILE.read_text())["source"]
    assert "Creation and Control of Gaits for the SemiQuad Robot" in source and "NTNU" in source
    gaits = sq.thesis_gaits()
    assert list(gaits) == list(thesis_entries) and len(gaits) == 5
    for gid, entry in thesis_entries.items():
        expected = Gait.from_dict(entry).to_dict()
        assert gaits[gid].to_dict() == expected
        assert sq.thesis_gait(gid).to_dict() == expected
        assert load_gait(f"thesis:{gid}").to_dict() == expected
        assert [g.to_dict() for g in load_gaits(f"thesis:{gid}")] == [expected]
        assert [i for i, _ in load_entries(f"thesis:{gid}")] == [gid]


def test_thesis_gait_unknown_id_lists_the_ids(thesis_entries):
    for call in (lambda: sq.thesis_gait("no_such_gait"), lambda: load_gaits("thesis:no_such_gait")):
        with pytest.raises(ValueError, match="no thesis gait with id 'no_such_gait'") as info:
            call()
        assert all(repr(gid) in str(info.value) for gid in thesis_entries)
    with pytest.raises(ValueError, match="no gait with id '2_velocity_long' in thesis:2_velocity_small"):
        load_gait("thesis:2_velocity_small", "2_velocity_long")


def test_bundled_gaits_by_name():
    """``bundled:NAME`` is the file data/NAME.json; an unknown name lists the names."""
    files = bundled_gait_files()
    assert {"thesis_gaits", "realisable_medium_deg3", "rigid_medium_deg3"} <= set(files)
    for name, path in files.items():
        assert path == THESIS_GAITS_FILE.parent / f"{name}.json"
        assert [g.to_dict() for g in load_gaits(f"bundled:{name}")] == [g.to_dict() for g in load_gaits(path)]
    with pytest.raises(ValueError, match="no bundled gait file 'nope'; names: .*'rigid_medium_deg3'"):
        load_gait("bundled:nope")


def test_load_gaits_bad_files(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        load_gaits(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_gaits(bad)
    incomplete = tmp_path / "incomplete.json"
    incomplete.write_text(json.dumps({"P1": [], "P2": [], "P3": [], "P4": []}))
    with pytest.raises(ValueError, match="thetadot0"):
        load_gaits(incomplete)


def random_gait(seed: int, degree: int = 3) -> Gait:
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(4, 4, degree + 1))
    return Gait.create(
        points,
        thetadot0=rng.uniform(1, 6),
        theta_e1=rng.uniform(2, 3),
        theta_e3=rng.uniform(0.2, 1),
        rules=ColumnRules(continuity=True, c1_at_stop=True, hzd_invariance=True),
        name="random_gait",
    )


@pytest.mark.parametrize("degree", [2, 3, 5])
def test_save_load_round_trip_is_exact(tmp_path, degree):
    gait = random_gait(500 + degree, degree)
    path = tmp_path / "sub" / "gait.json"
    save_gait(gait, path, metadata={"note": "round trip"})
    back = load_gait(path)
    np.testing.assert_array_equal(back.points, gait.points)
    for field in ("thetadot0", "theta_e1", "theta_e3"):
        assert float(getattr(back, field)) == float(getattr(gait, field))
    assert back.rules == gait.rules
    assert back.name == gait.name
    assert back.degree == degree
    assert json.loads(path.read_text())["metadata"] == {"note": "round trip"}


def test_thesis_gaits_round_trip_through_own_format(tmp_path, thesis_gaits):
    for name, gait in thesis_gaits.items():
        path = tmp_path / f"{name}.json"
        save_gait(gait, path)
        back = load_gait(path, name)
        np.testing.assert_array_equal(back.points, gait.points)
        assert float(back.thetadot0) == float(gait.thetadot0)
        assert back.rules == gait.rules


def _good_args():
    return dict(points=np.zeros((4, 4, 3)), thetadot0=4.0, theta_e1=2.7, theta_e3=0.5)


@pytest.mark.parametrize(
    "change, pattern",
    [
        (dict(points=np.zeros((4, 4, 2))), r"`points`.*degree|degree.*`points`"),  # degree 1 < 2
        (dict(points=np.zeros((4, 4))), r"`points`.*shape"),
        (dict(points=np.zeros((3, 4, 3))), r"`points`.*shape"),
        (dict(points=np.zeros((4, 5, 3))), r"`points`.*shape"),
        (dict(points=np.full((4, 4, 3), np.nan)), r"`points`.*non-finite"),
        (dict(points=np.full((4, 4, 3), np.inf)), r"`points`.*non-finite"),
        (dict(theta_e1=3.0 * np.pi), r"`theta_e1`.*\(-6.28319, 9.42478\)"),
        (dict(theta_e1=-7.0), r"`theta_e1`"),
        (dict(theta_e1=np.nan), r"`theta_e1`"),
        (dict(theta_e3=-2.0 * np.pi), r"`theta_e3`"),
        (dict(thetadot0=-1.0), r"`thetadot0`"),
        (dict(thetadot0=np.inf), r"`thetadot0`"),
        (dict(thetadot0=np.nan), r"`thetadot0`"),
    ],
    ids=[
        "degree1",
        "points2d",
        "3phases",
        "5joints",
        "nan_points",
        "inf_points",
        "theta_e1_3pi",
        "theta_e1_below_minus_2pi",
        "theta_e1_nan",
        "theta_e3_minus_2pi",
        "thetadot0_negative",
        "thetadot0_inf",
        "thetadot0_nan",
    ],
)
def test_gait_create_rejects_bad_input(change, pattern):
    args = _good_args() | change
    with pytest.raises(ValueError, match=pattern):
        Gait.create(**args)


def test_gait_create_accepts_good_input():
    gait = Gait.create(**_good_args())
    assert gait.degree == 2
    assert gait.points.dtype == jnp.float64


def test_interval_ends_beyond_the_motion_are_accepted():
    """θe¹ up to 4.5 rad (the thesis's Appendix A: 3.15–4.44) and θe³ < 0 are shape parameters;
    the physical check is the simulator's (θ bounds at run time)."""
    gait = Gait.create(**(_good_args() | dict(theta_e1=4.44, theta_e3=-0.3)))
    assert float(gait.theta_e1) == 4.44 and float(gait.theta_e3) == -0.3


def _entries_with_one_broken(thesis_gaits_file, broken_id, change):
    data = json.loads(thesis_gaits_file.read_text())
    for entry in data["gaits"]:
        if entry["id"] == broken_id:
            entry.update(change)
    return data


def test_one_broken_entry_blocks_no_other(tmp_path, thesis_gaits_file, thesis_gaits):
    """load_gait parses only the requested entry; load_gaits names every bad entry by id."""
    data = _entries_with_one_broken(thesis_gaits_file, "2_velocity_small", {"theta_e3": 12.0})
    del next(e for e in data["gaits"] if e["id"] == "3_energy_long")["P2"]
    path = tmp_path / "gaits.json"
    path.write_text(json.dumps(data))
    gait = load_gait(path, "2_velocity_medium")
    np.testing.assert_array_equal(gait.points, thesis_gaits["2_velocity_medium"].points)
    assert load_gait(path).name == "2_energy_long"
    with pytest.raises(ValueError, match=r"'2_velocity_small'.*theta_e3"):
        load_gait(path, "2_velocity_small")
    with pytest.raises(ValueError, match=r"2 of 5 .*'2_velocity_small'.*theta_e3.*'3_energy_long'.*P1"):
        load_gaits(path)
    entries = dict(load_entries(path))
    assert isinstance(entries["2_velocity_small"], ValueError)
    assert isinstance(entries["2_velocity_long"], Gait)


def test_malformed_entry_types_are_value_errors(tmp_path):
    path = tmp_path / "odd.json"
    good = {"P1": np.zeros((4, 3)).tolist(), "thetadot0": 1.0, "theta_e1": 2.0, "theta_e3": 0.5}
    good |= {f"P{k}": np.zeros((4, 3)).tolist() for k in range(1, 5)}
    path.write_text(json.dumps({"gaits": [good | {"id": "a"}, 7, good | {"id": "b", "thetadot0": "fast"}]}))
    entries = dict(load_entries(path))
    assert isinstance(entries["a"], Gait)
    assert "JSON object" in str(entries["#2"])
    assert "`thetadot0`" in str(entries["b"])
