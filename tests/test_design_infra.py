"""Tests of the multi-start driver's infrastructure: the batch of starts sharded over several JAX
devices (CPU devices forced in a subprocess), and checkpoint / resume of the Adam phase.

Compiles dominate: every design run here uses one design space and one set of settings (one
compiled configuration per batch size), and the runs share a module-scoped uninterrupted run.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest
from jax.sharding import PartitionSpec

import semiquad_jax  # noqa: F401  (float64)
from semiquad_jax import cli
from semiquad_jax.design import DesignSettings, DesignSpace, batch, design
from semiquad_jax.design.penalty import checkpoint, multistart
from semiquad_jax.design.penalty.multistart import CheckpointError, DesignInterrupted, load_checkpoint

# Compiles dominate the run time of these tests: tests/conftest.py keeps a persistent cache, which
# the subprocess below shares.
CACHE = jax.config.jax_compilation_cache_dir

SETTINGS = DesignSettings(steps=6, chunk=2, polish=2, polish_iterations=2)  # 3 Adam chunks
STARTS, SEED = 4, 0
RESULT_KEYS = ("start", "loss", "fast_residual", "z")


def _space(degree: int = 2) -> DesignSpace:
    # Degree 2: no closing-impact rule, so no warm-start stage to compile (the infrastructure
    # under test is the same for every space).
    return DesignSpace(degree, "medium", "rigid")


def _run(**kwargs):
    """design() of the shared configuration; returns (result, stderr)."""
    kwargs = dict(
        dict(objective_kind="energy", starts=STARTS, seed=SEED, settings=SETTINGS, verbose=True), **kwargs
    )
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        res = design(kwargs.pop("space", None) or _space(), **kwargs)
    return res, err.getvalue()


def _assert_same_results(a: dict, b: dict, rtol: float):
    np.testing.assert_allclose(
        np.array(a["best_loss"], float), np.array(b["best_loss"], float), rtol=rtol, atol=0
    )
    assert [r["start"] for r in a["results"]] == [r["start"] for r in b["results"]]
    for ra, rb in zip(a["results"], b["results"], strict=True):
        np.testing.assert_allclose(ra["loss"], rb["loss"], rtol=rtol, atol=0)
        np.testing.assert_allclose(ra["z"], rb["z"], rtol=rtol, atol=rtol)


# The tests that use it are marked slow: it compiles a design run, ~90 s cold (the sharded test
# below needs it too, so `make test-slow` builds it once for all of them).
@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    """An uninterrupted run, checkpointing; asked to resume from a checkpoint that does not exist."""
    path = tmp_path_factory.mktemp("straight") / "run" / "checkpoint.npz"
    res, err = _run(checkpoint=path, resume=True)
    return res, err, path


# ---------------------------------------------------------------------------- checkpoints
@pytest.mark.slow
def test_missing_checkpoint_starts_afresh_and_is_written(straight):
    res, err, path = straight
    assert f"no checkpoint at {path}; starting afresh" in err
    assert res["checkpoint"] == dict(path=str(path), resumed_from_chunk=None, chunks=3)
    assert res["evaluations"] == STARTS * 6
    assert sorted(p.name for p in path.parent.iterdir()) == ["checkpoint.npz"]  # no temporary files left
    ck = load_checkpoint(path)
    assert (ck["chunk"], ck["n_chunks"]) == (3, 3)
    n = _space().count()
    assert ck["z"].shape == ck["best_z"].shape == (STARTS, n) and ck["best_loss"].shape == (STARTS,)
    assert all(leaf.shape[0] == STARTS for leaf in ck["adam_leaves"])  # count, mu, nu
    assert len(ck["adam_leaves"]) == 3
    assert ck["identity"]["seed"] == SEED and ck["identity"]["starts"] == STARTS
    assert ck["identity"]["settings"] == json.loads(
        json.dumps(dataclasses.asdict(SETTINGS))
    )  # tuples become lists
    assert ck["identity"]["fingerprint"]["space"]["degree"] == 2
    assert ck["identity"]["fingerprint"]["objective"]["kind"] == "energy"
    # The checkpoint's best losses are those of the Adam steps; the result adds the last iterate.
    assert np.all(np.array(res["best_loss"]) <= ck["best_loss"])
    json.dumps(res)


@pytest.mark.slow
def test_resume_after_interruption_matches_straight_run(straight, tmp_path):
    ref, _, _ = straight
    path = tmp_path / "checkpoint.npz"
    with pytest.raises(DesignInterrupted) as info:
        _run(checkpoint=path, stop_after_chunks=1, verbose=False)
    assert (info.value.chunk, info.value.n_chunks, info.value.checkpoint) == (1, 3, path)
    ck = load_checkpoint(path)
    assert ck["chunk"] == 1 and np.all(np.isfinite(ck["best_loss"]))

    res, err = _run(checkpoint=path, resume=True)
    assert f"resumed from {path} at chunk 1/3" in err
    assert res["checkpoint"]["resumed_from_chunk"] == 1
    assert res["evaluations"] == STARTS * 4  # two of the three chunks ran in this call
    assert load_checkpoint(path)["chunk"] == 3
    _assert_same_results(res, ref, rtol=1e-10)


@pytest.mark.slow
def test_mismatching_checkpoint_is_refused(straight):
    _, _, path = straight
    before = path.read_bytes()
    cases = [
        (dict(seed=1), r"seed \(checkpoint 0, now 1\)"),
        (dict(starts=5), r"starts \(checkpoint 4, now 5\)"),
        (dict(space=_space(4)), r"space\.degree \(checkpoint 2, now 4\)"),
        (dict(objective_kind="speed"), r"objective\.kind"),
        (dict(realisable=True), r"objective\.realisable"),
        (dict(settings=dataclasses.replace(SETTINGS, learning_rate=0.01)), r"settings\.learning_rate"),
    ]
    for kwargs, needle in cases:
        with pytest.raises(CheckpointError, match=needle):
            _run(checkpoint=path, resume=True, **kwargs)
    assert issubclass(CheckpointError, ValueError)
    assert path.read_bytes() == before  # refused before anything was written


def test_bad_checkpoint_arguments(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="cannot read checkpoint"):
        _run(checkpoint=bad, resume=True)
    with pytest.raises(ValueError, match="resume"):
        _run(resume=True)
    with pytest.raises(ValueError, match="stop_after_chunks"):
        _run(checkpoint=bad, stop_after_chunks=0)


def test_checkpoint_write_is_atomic(tmp_path, monkeypatch):
    """A write that fails half-way leaves the previous checkpoint intact and no temporary file."""
    path = tmp_path / "ck.npz"
    identity = dict(fingerprint={"space": {}}, seed=0, starts=2, settings={})
    z = np.arange(6.0).reshape(3, 2)  # padded to 3 rows: the third is dropped
    state = (np.zeros(3, np.int32), z, z)
    checkpoint.save_checkpoint(path, identity, 1, 2, 2, z, state, z, np.ones(3))
    ck = load_checkpoint(path)
    assert (
        ck["chunk"] == 1
        and ck["z"].shape == (2, 2)
        and [x.shape for x in ck["adam_leaves"]] == [(2,), (2, 2), (2, 2)]
    )

    def broken(f, **arrays):
        f.write(b"half a file")
        raise OSError("disk full")

    monkeypatch.setattr(checkpoint.np, "savez", broken)
    with pytest.raises(OSError, match="disk full"):
        checkpoint.save_checkpoint(path, identity, 2, 2, 2, z, state, z, np.ones(3))
    assert load_checkpoint(path)["chunk"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["ck.npz"]


# ---------------------------------------------------------------------------- devices
@pytest.mark.slow
def test_one_device_is_not_sharded(straight):
    res, _, _ = straight
    if len(jax.devices()) != 1:
        pytest.skip("this process has several devices")
    sh = res["sharding"]
    assert sh["num_devices"] == 1 and sh["spec"] is None and sh["padded_starts"] == STARTS
    assert sh["shard_rows"] == [STARTS] and sh["devices"] == res["devices"]


_SHARDED_SCRIPT = """
import json, sys
import semiquad_jax
import jax
jax.config.update("jax_compilation_cache_dir", {cache!r})
from semiquad_jax.design import DesignSettings, DesignSpace, design
from semiquad_jax.design.penalty.multistart import DesignInterrupted
settings = DesignSettings(**json.loads({settings!r}))
space = DesignSpace(2, "medium", "rigid")
res = design(space, "energy", starts={starts}, seed={seed}, settings=settings, verbose=False)
try:  # 3 starts on 2 devices: padded to 4; interrupted after the first chunk
    design(space, "energy", starts=3, seed={seed}, settings=settings, verbose=False, checkpoint=sys.argv[1],
           stop_after_chunks=1)
except DesignInterrupted:
    pass
print("RESULT " + json.dumps(dict(devices=[str(d) for d in jax.devices()], res=res)))
"""


@pytest.mark.slow  # a second process compiles the design run for two devices: ~100 s cold
def test_sharded_batch_matches_one_device(straight, tmp_path, run_on_two_devices):
    """With two (forced) CPU devices the batch is sharded two ways, and the result equals that of
    one device; an odd batch is padded and the padding is dropped from the checkpoint."""
    ref, _, _ = straight
    if jax.default_backend() != "cpu" or len(jax.devices()) != 1:
        pytest.skip("the reference run must be on one CPU device")
    script = _SHARDED_SCRIPT.format(
        cache=CACHE, settings=json.dumps(dataclasses.asdict(SETTINGS)), starts=STARTS, seed=SEED
    )
    odd = tmp_path / "odd.npz"
    out = run_on_two_devices(textwrap.dedent(script), odd, timeout=900)
    res = out["res"]
    assert len(out["devices"]) == 2 and res["sharding"]["num_devices"] == 2
    assert res["sharding"]["spec"] == str(PartitionSpec("batch"))
    assert res["sharding"]["shard_rows"] == [2, 2]  # the optimised batch, as it came out of the Adam chunks
    assert sorted(res["sharding"]["shard_devices"]) == sorted(out["devices"])
    _assert_same_results(res, ref, rtol=1e-8)

    # The odd batch against one device, after the first chunk.
    one = tmp_path / "odd_one.npz"
    with pytest.raises(DesignInterrupted):
        _run(starts=3, checkpoint=one, stop_after_chunks=1, verbose=False)
    a, b = load_checkpoint(odd), load_checkpoint(one)
    assert a["z"].shape == (3, _space().count()) and a["identity"] == b["identity"]
    for key in ("z", "best_z", "best_loss"):
        np.testing.assert_allclose(a[key], b[key], rtol=1e-8, atol=1e-12)
    # Adam's moments are gradients (and their squares), which differ by rounding (~1e-8) between
    # batch layouts; a member mixed up or lost would differ at O(1).
    count, mu, nu = a["adam_leaves"]
    np.testing.assert_array_equal(count, b["adam_leaves"][0])
    np.testing.assert_allclose(mu, b["adam_leaves"][1], rtol=1e-6, atol=1e-6 * np.max(np.abs(mu)))
    np.testing.assert_allclose(nu, b["adam_leaves"][2], rtol=1e-6, atol=1e-6 * np.max(np.abs(nu)))


# ---------------------------------------------------------------------------- command line
def _fake_design(calls, error=None):
    def fake(space, objective_kind, **kwargs):
        calls.append(kwargs)
        if error is not None:
            raise error
        counts = dict(starts=kwargs["starts"], feasible=0, realisable=0)
        return dict(
            space=space.describe(),
            counts=counts,
            results=[],
            value_and_grad_per_s=0.0,
            timings={},
            saved=[],
            best_violation=1.0,
            binding="torque",
            sharding=dict(devices=["cpu"]),
            checkpoint=dict(path=str(kwargs["checkpoint"]), resumed_from_chunk=None, chunks=1),
        )

    return fake


def test_cli_checkpoint_options(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(cli, "_enable_cache", lambda: None)
    calls = []
    monkeypatch.setattr(multistart, "design", _fake_design(calls))
    out = tmp_path / "out"
    assert cli.main(["design", "--quick", "--out", str(out)]) == 0
    assert calls[-1]["checkpoint"] == out / "checkpoint.npz" and calls[-1]["resume"] is False
    assert json.loads((out / "summary.json").read_text())["checkpoint"]["path"] == str(out / "checkpoint.npz")
    assert (
        cli.main(
            ["design", "--quick", "--out", str(out), "--checkpoint", str(tmp_path / "c.npz"), "--resume"]
        )
        == 0
    )
    assert calls[-1]["checkpoint"] == tmp_path / "c.npz" and calls[-1]["resume"] is True
    capsys.readouterr()

    monkeypatch.setattr(
        multistart, "design", _fake_design(calls, CheckpointError("checkpoint x does not match"))
    )
    assert cli.main(["design", "--quick", "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err.strip()
    assert "does not match" in err and "without --resume" in err and len(err.splitlines()) == 1


def test_cli_seed_gait_option(tmp_path, monkeypatch, capsys):
    """--seed-gait loads the gaits and hands them to design(); a gait above --order or a missing
    file is a one-line error (exit code 2) before any design work."""
    monkeypatch.setattr(cli, "_enable_cache", lambda: None)
    calls = []
    monkeypatch.setattr(multistart, "design", _fake_design(calls))
    bundled = str(Path(semiquad_jax.__file__).parent / "data" / "rigid_medium_deg3.json")
    out = str(tmp_path / "out")
    assert cli.main(["design", "--quick", "--order", "4", "--out", out, "--seed-gait", bundled]) == 0
    (seed,) = calls[-1]["seed_gaits"]
    assert seed.degree == 3
    capsys.readouterr()
    n = len(calls)
    assert cli.main(["design", "--quick", "--order", "2", "--out", out, "--seed-gait", bundled]) == 2
    assert "above --order 2" in capsys.readouterr().err
    assert cli.main(["design", "--quick", "--out", out, "--seed-gait", str(tmp_path / "none.json")]) == 2
    err = capsys.readouterr().err
    assert "--seed-gait" in err and "not found" in err
    assert len(calls) == n


def test_seed_ending_off_its_stops_is_repacked(thesis_gaits_file):
    """The thesis gaits as seeds of a thesis-mode space: their lift phases stop before θe¹, θe³,
    so `seed_starts` re-writes each with the same curves ending at its simulated stops (the
    packed seed is the published cycle); a seed whose cycle fails under the space's impact (all
    of them under the rigid one) is packed as given, with the reason in `notes`."""
    from semiquad_jax.design import DesignSpace
    from semiquad_jax.design.penalty.multistart import seed_starts
    from semiquad_jax.design.verify import verify_config
    from semiquad_jax.gait import load_gait
    from semiquad_jax.hybrid import simulate_reduced

    published = load_gait(thesis_gaits_file, "2_velocity_small")
    sol = simulate_reduced(published, config=verify_config("thesis"))
    space = DesignSpace(2, "small", "thesis", c1=False)
    z, info = seed_starts(space, [published])
    assert info["stop_shift"][0] > 0.05 and not info["notes"]
    seed = space.to_gait(z[0])
    np.testing.assert_allclose(
        [float(seed.theta_e1), float(seed.theta_e3)], np.asarray(sol.phases.theta_end)[[0, 2]], atol=1e-9
    )
    fast = space.cycle(seed)
    np.testing.assert_allclose(float(fast["T_tot"]), float(sol.total_time), rtol=1e-9)
    _, as_given = seed_starts(DesignSpace(2, "small", "rigid"), [published])
    assert as_given["stop_shift"] == [None] and "fails in phase" in as_given["notes"][0]


# ---------------------------------------------------------------------------- continuation
def _fake_stage_design(feasible_at, seen):
    """A stand-in for design() whose one member is feasible where `feasible_at(λ)` says, λ being
    the last one the stage function saw; the member is the bundled gait."""
    from semiquad_jax.gait import load_gait

    g = load_gait(Path(semiquad_jax.__file__).parent / "data" / "rigid_medium_deg3.json")
    record = dict(
        gait=dict(
            points=np.asarray(g.points).tolist(),
            thetadot0=float(g.thetadot0),
            theta_e1=float(g.theta_e1),
            theta_e3=float(g.theta_e3),
        ),
        realisable=False,
        seeded=True,
        cost=1.0,
        metrics=dict(max_abs_torque=30.0),
    )

    def fake(space, objective_kind, **kwargs):
        assert len(kwargs["seed_gaits"]) == 1
        return dict(results=[dict(record, feasible=bool(feasible_at(seen[-1])))], binding="torque")

    return fake


def test_continuation_stages_and_refinement(monkeypatch):
    """Stages at k/stages; a failing stage is split in two, and after max_refinements failures in
    a row the continuation stops and says where."""
    from semiquad_jax.design.penalty.continuation import continuation

    seen = []

    def stage(lam):
        seen.append(lam)
        return _space(3), None

    monkeypatch.setattr(multistart, "design", _fake_stage_design(lambda lam: True, seen))
    res = continuation(object(), stage, stages=4, verbose=False)
    assert res["success"] and res["failed_at"] is None
    assert [r["lam"] for r in res["stages"]] == [0.25, 0.5, 0.75, 1.0] and res["gait"] is not None

    seen.clear()
    monkeypatch.setattr(multistart, "design", _fake_stage_design(lambda lam: lam <= 0.6, seen))
    res = continuation(object(), stage, stages=4, max_refinements=2, verbose=False)
    assert not res["success"] and res["gait"] is None and res["failed_at"] > 0.6
    ok = [r["lam"] for r in res["stages"] if r["feasible"]]
    assert ok == sorted(ok) and max(ok) <= 0.6 and ok[:2] == [0.25, 0.5]
    assert [r["lam"] for r in res["stages"]][2:4] == [0.75, 0.625]  # the failing stage split in two
    assert all(r["binding"] == "torque" for r in res["stages"] if not r["feasible"])


def test_adam_member_scale_scales_each_members_steps():
    """`member_scale` (used for seeded members) scales each member's Adam steps: a factor 0 keeps
    a member where it is, 0.1 moves it a tenth as far in the first step, 1 is plain Adam."""
    import jax.numpy as jnp

    opt, run = batch._adam_runner(lambda z: jnp.sum((z - 3.0) ** 2), 0.03, 1, member_scale=[1.0, 0.1, 0.0])
    z = jnp.zeros((3, 2))
    state = jax.vmap(opt.init)(z)
    z1, *_ = run(z, state, z, jnp.full((3,), jnp.inf))
    step = np.asarray(z1 - z)
    np.testing.assert_allclose(step[0], 0.03, rtol=1e-6)  # Adam's first step is the learning rate
    np.testing.assert_allclose(step[1], 0.003, rtol=1e-6)
    np.testing.assert_array_equal(step[2], 0.0)
