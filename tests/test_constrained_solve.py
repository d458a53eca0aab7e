"""The per-start stage of the constrained search (design/constrained/starts.py, solve.py, and the
worker processes of design/parallel.py): screened random starts keep the best of their draws
(checked against an independent evaluation of every draw), the per-start solve writes and resumes
its checkpoint, two worker processes give the same records as one, workers end with an
interrupted search, the compiles ahead run in another process, and bad settings are named."""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from semiquad_jax.design import parallel
from semiquad_jax.design.checkpoint import CheckpointError
from semiquad_jax.design.constrained import solve, start_solver
from semiquad_jax.design.constrained.search import SearchSettings
from semiquad_jax.design.constrained.starts import screened_starts
from semiquad_jax.design.problem.constraints import Margins, make_constraints
from semiquad_jax.design.space import DesignSpace

SPACE = DesignSpace(3, 0.0636, "rigid")


def test_screened_starts_keep_the_draw_nearest_to_feasible():
    problem = make_constraints(SPACE, "energy", True, Margins(lift_off=0.01), nodes=9)
    keys = jax.random.split(jax.random.PRNGKey(3), 3)
    xs, score = screened_starts(SPACE, problem, keys, draws=4)
    assert xs.shape == (3, len(SPACE.lower)) and score.shape == (3,)
    rows = jax.jit(lambda x: problem.evaluate(x))
    for i in range(3):
        worst = []
        for j in range(4):
            x = SPACE.to_physical(SPACE.random_start(jax.random.fold_in(keys[i], j)))
            d = rows(x)
            h = np.concatenate([np.ravel(v) for v in d["h"].values()])
            g = np.concatenate([np.ravel(v) for v in d["g"].values()])
            worst.append(max(np.max(np.abs(h)), np.max(np.maximum(g, 0.0))))
        j = int(np.argmin(worst))
        assert score[i] == pytest.approx(worst[j], rel=1e-9)
        np.testing.assert_allclose(
            xs[i], SPACE.to_physical(SPACE.random_start(jax.random.fold_in(keys[i], j)))
        )
        assert score[i] <= min(worst) + 1e-12


class _FakeSolver:
    calls: list = []

    def __init__(self, spec):
        self.spec = spec

    def __call__(self, x0):
        _FakeSolver.calls.append(float(x0[1]))
        x = np.asarray(x0, dtype=float) * 2.0
        ok = bool(x0[1] > 0)
        return dict(x=x, f=float(x.sum()), violation=0.0 if ok else 1.0, binding="torque", success=ok,
                    phase="rows", iterations=3, message="fake", wall_s=0.0)  # fmt: skip


def test_solve_checkpoint_resumes_without_solving_again(tmp_path, monkeypatch):
    monkeypatch.setattr(start_solver, "StartSolver", _FakeSolver)
    _FakeSolver.calls = []
    spec = start_solver.ProblemSpec(3, 0.0636, "rigid", "energy", {})
    xs = np.array([[0.0, 1.0, 2.0], [0.0, -1.0, 3.0], [0.0, 2.0, 4.0]])
    ck = tmp_path / "ck.jsonl"
    first = solve.solve_starts(spec, xs, workers=1, checkpoint=ck, identity="run A", log=lambda m: None)
    assert _FakeSolver.calls == [1.0, -1.0, 2.0]
    assert [r["success"] for r in first] == [True, False, True]
    lines = ck.read_text().splitlines()
    assert json.loads(lines[0]) == {"identity": "run A"} and len(lines) == 4
    assert solve.resumed_count(ck, True, "run A") == 3  # the search then compiles no solver
    assert solve.resumed_count(ck, False, "run A") == 0 and solve.resumed_count(None, True, "run A") == 0
    assert solve.resumed_count(tmp_path / "none.jsonl", True, "run A") == 0
    # Interrupted after two starts (the third line cut short): resume solves only the third.
    ck.write_text("\n".join(lines[:3]) + "\n" + lines[3][:20])
    assert solve.resumed_count(ck, True, "run A") == 2
    with pytest.raises(CheckpointError, match="another run"):
        solve.resumed_count(ck, True, "run B")
    _FakeSolver.calls = []
    again = solve.solve_starts(
        spec, xs, workers=1, checkpoint=ck, resume=True, identity="run A", log=lambda m: None
    )
    assert _FakeSolver.calls == [2.0]
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a["x"], b["x"])
        assert a["success"] == b["success"] and a["f"] == b["f"]
    with pytest.raises(CheckpointError, match="another run"):
        solve.solve_starts(
            spec, xs, workers=1, checkpoint=ck, resume=True, identity="run B", log=lambda m: None
        )
    with pytest.raises(ValueError, match="`workers`"):
        solve.solve_starts(spec, xs, workers=0)


def test_a_fully_resumed_search_compiles_no_solver(monkeypatch):
    """The search starts the compiles ahead only where its checkpoint leaves starts to solve."""
    from semiquad_jax.design.constrained import search, starts

    started = []

    @contextlib.contextmanager
    def ahead(*args, **kwargs):
        started.append(True)
        yield False

    done = dict(success=True, phase="rows", message="", binding="", violation=0.0)
    monkeypatch.setattr(solve, "compiles_ahead", ahead)
    monkeypatch.setattr(solve, "solve_starts", lambda spec, xs, *a, **k: [dict(done) for _ in xs])
    monkeypatch.setattr(solve, "resumed_count", lambda checkpoint, resume, identity: 3 if resume else 0)
    monkeypatch.setattr(starts, "search_starts", lambda *a: np.zeros((3, 35)))
    space, keys = DesignSpace(3, 0.0636, "rigid"), np.zeros((3, 2), dtype=np.uint32)
    for resume, compiles in ((True, False), (False, True)):
        started.clear()
        pol, _ = search.solve_all_starts(space, "energy", Margins(), None, search.SearchSettings(), keys,
                                      time.perf_counter(), "ck.jsonl", resume, "id", {})  # fmt: skip
        assert len(pol) == 3 and bool(started) == compiles


def test_two_worker_processes_return_every_record_in_order():
    """The pool's processes (spawned, each building its solver once from the spec) give the
    records that one process does, in the order of the starts."""
    spec = start_solver.ProblemSpec(
        3, 0.0636, "rigid", "energy", {}, solver="test_constrained_solve:_FakeSolver"
    )
    xs = np.stack([np.array([0.0, v, 1.0]) for v in (1.0, -2.0, 3.0, 0.5, -1.0)])
    one = solve.solve_starts(spec, xs, workers=1, log=lambda m: None)
    two = solve.solve_starts(spec, xs, workers=2, log=lambda m: None)
    for a, b, x in zip(one, two, xs, strict=True):
        np.testing.assert_array_equal(b["x"], 2.0 * x)
        np.testing.assert_array_equal(a["x"], b["x"])
        assert a["success"] == b["success"] == bool(x[1] > 0)


def test_worker_count_defaults_to_the_cpus_and_checks_its_argument():
    assert parallel.worker_count(None) == (os.cpu_count() or 1)
    assert parallel.worker_count(3) == 3
    with pytest.raises(ValueError, match=re.escape("`workers` must be >= 1, got 0")):
        parallel.worker_count(0)


def _pid_and_square(v):
    time.sleep(1.0 if v == 3.0 else 0.0)  # the first item finishes after the others
    return os.getpid(), v * v


def test_map_in_workers_keeps_the_order_of_the_items():
    """map_in_workers runs its function in other processes (two of them when both get work) and
    returns the results in the order of the items, whichever finishes first; 0 workers is a
    clear error."""
    out = parallel.map_in_workers(_pid_and_square, [3.0, -1.0, 2.0, 0.5, 4.0, -2.0], 2)
    assert [v for _, v in out] == [9.0, 1.0, 4.0, 0.25, 16.0, 4.0]
    assert os.getpid() not in {p for p, _ in out}
    with pytest.raises(ValueError, match="`workers` must be >= 1, got 0"):
        parallel.map_in_workers(_pid_and_square, [1.0], 0)


class _SleepySolver:
    """A start that takes a minute; each worker writes its pid to $SEMIQUAD_TEST_PIDS/."""

    def __init__(self, spec):
        Path(os.environ["SEMIQUAD_TEST_PIDS"], str(os.getpid())).touch()

    def __call__(self, x0):
        time.sleep(60.0)


_PARENT = """
import faulthandler, os, signal
faulthandler.register(signal.SIGUSR1, file=open(os.environ["SEMIQUAD_TEST_STACKS"], "w"), all_threads=True)
# Ctrl-C as in a terminal: a process started in the background by a non-interactive shell (a
# test run started with `&`) inherits SIGINT ignored, and Python then installs no handler of its own.
signal.signal(signal.SIGINT, signal.default_int_handler)
import numpy as np
from semiquad_jax.design.constrained import solve, start_solver
spec = start_solver.ProblemSpec(3, 0.0636, "rigid", "energy", {}, solver="test_constrained_solve:_SleepySolver")
try:
    solve.solve_starts(spec, np.zeros((6, 3)), workers=2, log=lambda m: None)
except KeyboardInterrupt:
    print("interrupted", flush=True)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (ended, not yet reaped by its new parent) counts as ended
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def _wait(predicate, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.1)
    return predicate()


@pytest.mark.parametrize("how", ["interrupt", "kill"])
def test_workers_end_with_an_interrupted_or_killed_search(tmp_path, how):
    """Ctrl-C (SIGINT) in the parent ends its workers at once instead of after every start; a
    parent killed outright (SIGKILL) leaves no worker behind (`parallel.exit_with_parent`)."""
    pids = tmp_path / "pids"
    pids.mkdir()
    stacks, out = tmp_path / "stacks.txt", tmp_path / "out.txt"
    env = dict(os.environ, SEMIQUAD_TEST_PIDS=str(pids), SEMIQUAD_TEST_STACKS=str(stacks),
               PYTHONPATH=str(Path(__file__).parent))  # fmt: skip
    with out.open("w") as f:  # a file, not a pipe: the workers inherit the parent's stdout
        parent = subprocess.Popen([sys.executable, "-c", _PARENT], env=env, stdout=f, text=True)
    try:
        assert _wait(lambda: len(list(pids.iterdir())) == 2, 120.0), "the two workers did not start"
        workers = [int(p.name) for p in pids.iterdir()]
        assert all(_alive(w) for w in workers)
        parent.send_signal(signal.SIGINT if how == "interrupt" else signal.SIGKILL)
        if how == "interrupt":
            try:
                parent.wait(timeout=30.0)  # not the 60 s × 3 that the starts would take
            except subprocess.TimeoutExpired:
                parent.send_signal(signal.SIGUSR1)  # the parent's stacks, to say where it waits
                time.sleep(1.0)
                pytest.fail(f"the parent did not end 30 s after SIGINT; its threads:\n{stacks.read_text()}")
            assert "interrupted" in out.read_text()
        gone = _wait(lambda: not any(_alive(w) for w in workers), 10.0)
        assert gone, f"workers {[w for w in workers if _alive(w)]} outlived their parent by 10 s"
    finally:
        parent.kill()
        parent.wait()


@pytest.mark.parametrize(
    "field, value, needle",
    [
        ("cost_iterations", -1, "`cost_iterations` must be >= 0, got -1"),
        ("feasibility_iterations", -1, "`feasibility_iterations` must be >= 0, got -1"),
        ("draws", 0, "`draws` must be >= 1, got 0"),
        ("workers", 0, "`workers` must be >= 1, got 0"),
        ("rows_handoff", 1.5, "`rows_handoff` must be in [0, 1], got 1.5"),
        ("cost_iterations", 2.5, "`cost_iterations` must be an integer, got 2.5"),
    ],
)
def test_search_settings_name_the_bad_field(field, value, needle):
    with pytest.raises(ValueError, match=re.escape(needle)):
        SearchSettings(**{field: value})


class _WarmRecorder:
    """A per-start solver whose warm-up writes its process id to the file named by `kind`."""

    def __init__(self, spec):
        self.path = Path(spec.kind)

    def warm_up(self):
        self.path.write_text(str(os.getpid()))


@pytest.mark.parametrize("cache, workers, runs", [(True, 2, True), (False, 2, False), (True, 1, False)])
def test_compiles_ahead_warms_up_in_another_process(tmp_path, monkeypatch, cache, workers, runs):
    """With a compilation cache and more than one worker, the block's work runs while another
    process calls the solver's warm_up, and leaving the block waits for it; otherwise nothing
    starts."""
    marker = tmp_path / "warmed"
    spec = start_solver.ProblemSpec(
        3, 0.0636, "rigid", str(marker), {}, solver="test_constrained_solve:_WarmRecorder"
    )
    monkeypatch.setattr(parallel, "cache_dir", lambda: str(tmp_path / "xla") if cache else None)
    with solve.compiles_ahead(spec, workers) as ahead:
        assert ahead == runs  # the block is told (the search compiles its verification then)
    assert marker.exists() == runs
    if runs:
        assert int(marker.read_text()) != os.getpid()


class _BrokenWarm(_WarmRecorder):
    def warm_up(self):
        raise RuntimeError("no compiler")


def test_compiles_ahead_says_when_its_process_failed(tmp_path, monkeypatch):
    """A warm-up that fails ends its process with a non-zero code; the block still completes and
    the log says that each worker compiles its own."""
    spec = start_solver.ProblemSpec(
        3, 0.0636, "rigid", str(tmp_path / "w"), {}, solver="test_constrained_solve:_BrokenWarm"
    )
    monkeypatch.setattr(parallel, "cache_dir", lambda: str(tmp_path / "xla"))
    said = []
    with solve.compiles_ahead(spec, 2, said.append):
        pass
    assert said and said[-1].startswith("the compiles ahead ended with exit code 1")
