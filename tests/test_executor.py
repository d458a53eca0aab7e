"""The executors of the stages that farm out work (semiquad_jax/design/executor.py): this
machine's processes and Ray's actors give the same results; on Ray a job whose worker is killed is
run again and nothing is lost; the checkpoint that one executor wrote is resumed by the other;
without Ray, ``--executor ray`` is a one-line error that says how to install it.

The Ray tests run on a local Ray instance of 2 CPUs (a module fixture) and skip only where Ray is
not installed (``pip install semiquad_jax[cluster]``; CI installs it)."""

from __future__ import annotations

import json
import os
import signal
import sys
import time
import warnings
from pathlib import Path

import pytest

from semiquad_jax import cli
from semiquad_jax.design import executor as executor_mod
from semiquad_jax.design import parallel
from semiquad_jax.design.executor import LocalExecutor, RayExecutor, make_executor

_TESTS = str(Path(__file__).resolve().parent)


def _square_after(v):
    """`v` squared and this process's id, after v / 10 seconds (items finish out of order)."""
    time.sleep(v / 10.0)
    return os.getpid(), v * v


_SET_UP: list = []  # a worker's set-up arguments


def _set_up(tag, cache, parent):
    parallel.init_process(cache, parent)
    _SET_UP.append(tag)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie counts as ended
        return f.read().split(")")[-1].split()[0] != "Z"


def _tagged(v):
    time.sleep(0.2)
    return os.getpid(), _SET_UP[-1], v


# ---------------------------------------------------------------------- without Ray
def test_without_ray_the_ray_executor_is_a_one_line_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` then fails as where it is absent
    argv = ["design", "--order", "3", "--step-length", "0.0636", "--free-configuration", "--realisable",
            "--starts", "2", "--out", str(tmp_path / "out")]  # fmt: skip
    assert cli.main(argv + ["--executor", "ray"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        "semiquad design: error: --executor ray: Ray is not installed: pip install semiquad_jax[cluster]"
    )
    with pytest.raises(executor_mod.RayMissing, match=r"pip install semiquad_jax\[cluster\]"):
        RayExecutor()
    assert cli.main(argv + ["--address", "10.0.0.1:6379"]) == 2
    assert capsys.readouterr().err.strip() == "semiquad design: error: --address needs --executor ray"
    penalty = ["design", "--step", "medium", "--executor", "ray", "--out", str(tmp_path / "out")]
    assert cli.main(penalty) == 2
    assert capsys.readouterr().err.strip() == (
        "semiquad design: error: --executor ray and --address work with the constrained search only"
    )
    assert not (tmp_path / "out" / "checkpoint.jsonl").exists()  # refused before any work


def test_make_executor_names_and_arguments():
    assert isinstance(make_executor("local"), LocalExecutor)
    with pytest.raises(ValueError, match="executor must be one of local, ray, got 'dask'"):
        make_executor("dask")
    with pytest.raises(ValueError, match="an address is for the ray executor"):
        make_executor("local", "auto")


def test_local_executor_runs_every_job_once_in_other_processes():
    """run: each worker set up once by the initializer (its arguments reach it), on_result here
    for every job; map: the results in the order of the items, whichever finished first."""
    ex = LocalExecutor()
    assert ex.count(None) == (os.cpu_count() or 1) and ex.inline(1) and not ex.inline(2)
    got = {}
    ex.run(_set_up, ("spec A",), [(_tagged, (v,)) for v in range(6)], got.__setitem__, 2)
    assert sorted(got) == list(range(6))
    assert {tag for _, tag, _ in got.values()} == {"spec A"}
    assert [v for _, _, v in (got[j] for j in range(6))] == list(range(6))
    assert os.getpid() not in {pid for pid, _, _ in got.values()}
    out = ex.map(_square_after, [3.0, 0.0, 2.0, 1.0], 2)
    assert [v for _, v in out] == [9.0, 0.0, 4.0, 1.0]


# ---------------------------------------------------------------------- on Ray
@pytest.fixture(scope="module")
def ray_cpus():
    """A local Ray instance of 2 CPUs for the module (its workers find this folder's modules);
    yields its CPU count."""
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install semiquad_jax[cluster])")
    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (_TESTS, old) if p)
    try:
        with warnings.catch_warnings():  # Ray starts its processes by fork and exec: no deadlock
            warnings.filterwarnings("ignore", "os.fork", RuntimeWarning)
            ray.init(address="local", num_cpus=2, include_dashboard=False, object_store_memory=2**28,
                     logging_level="WARNING")  # fmt: skip
    finally:
        if old is None:
            os.environ.pop("PYTHONPATH")
        else:
            os.environ["PYTHONPATH"] = old
    yield 2
    ray.shutdown()


def _hold_or_release(marker: str, job: int):
    """Job 0 waits (at most a minute) for `marker`, which job 3 creates: job 0 ends last."""
    if job == 3:
        Path(marker).touch()
    if job == 0:
        end = time.monotonic() + 60.0
        while not Path(marker).exists() and time.monotonic() < end:
            time.sleep(0.05)
    return job


def test_ray_runs_every_job_and_streams_results_in_completion_order(ray_cpus, tmp_path):
    """Two actors: job 0 holds one until job 3 ends, so jobs 1, 2, 3 go to the other as it frees
    up, and each result reaches on_result as it comes, job 0's last."""
    ex = RayExecutor()
    assert ex.count(None) == ray_cpus and not ex.inline(1)
    marker = str(tmp_path / "released")
    order = []
    ex.run(parallel.init_process, (), [(_hold_or_release, (marker, j)) for j in range(4)],
           lambda j, out: order.append((j, out)), 2)  # fmt: skip
    assert order == [(1, 1), (2, 2), (3, 3), (0, 0)]
    out = ex.map(_square_after, [3.0, 0.0, 2.0, 1.0], 2)
    assert [v for _, v in out] == [9.0, 0.0, 4.0, 1.0]
    assert os.getpid() not in {p for p, _ in out}


class _KillOnce(RayExecutor):
    """A Ray executor that kills (SIGKILL) the process of an actor that is running a job, once,
    at the first result of a run; `killed` holds its process id."""

    killed: list = []

    def run(self, initializer, initargs, jobs, on_result, workers=None):
        def hook(j, out):
            if not _KillOnce.killed and self.busy:
                a = next(iter(self.busy))
                pid = self.pids[a]
                os.kill(pid, signal.SIGKILL)
                _KillOnce.killed.append(pid)
            on_result(j, out)

        super().run(initializer, initargs, jobs, hook, workers)


def test_a_killed_ray_worker_loses_no_job(ray_cpus):
    """An actor killed during its job: Ray restarts it (set up again) and runs the job again;
    with no restarts left, its job goes to the other actor.  Every job's result comes once."""
    jobs = [(_tagged, (v,)) for v in range(8)]
    for retries in (3, 0):
        _KillOnce.killed = []
        got = {}

        def keep(j, out, got=got):
            assert j not in got
            got[j] = out

        _KillOnce(retries=retries).run(_set_up, ("spec C",), jobs, keep, 2)
        assert len(_KillOnce.killed) == 1
        assert sorted(got) == list(range(8)) and all(got[j][1:] == ("spec C", j) for j in range(8))
        pids = {pid for pid, _, _ in got.values()}
        # The killed actor had not finished a job (the first result was the other's): every
        # result comes from the other actor and, with restarts, from the killed one restarted.
        assert _KillOnce.killed[0] not in pids and not _alive(_KillOnce.killed[0])
        assert len(pids) == (2 if retries else 1)


def _broken_set_up(cache, parent):
    raise RuntimeError("no solver here")


def test_ray_workers_beyond_the_cpus_hold_no_job_and_a_failed_set_up_is_an_error(ray_cpus):
    """Three actors on 2 CPUs: the third never starts and the run ends without it; actors whose
    set-up fails every time end the run with an error that says so."""
    got = {}
    RayExecutor().run(
        _set_up, ("spec D",), [(_tagged, (v,)) for v in range(4)], got.__setitem__, ray_cpus + 1
    )
    assert sorted(got) == list(range(4))
    with pytest.raises(RuntimeError, match="every Ray worker died .* 3 of 3 jobs not run: .*no solver here"):
        RayExecutor(retries=0).run(
            _broken_set_up, (), [(_tagged, (v,)) for v in range(3)], got.__setitem__, 2
        )


# ---------------------------------------------------------------------- the search on Ray
_SEARCH = ["design", "--order", "3", "--step-length", "0.0636", "--free-configuration", "--realisable",
           "--objective", "energy", "--starts", "8", "--seed", "0", "--impact", "rigid",
           "--lift-off-margin", "0.01", "--friction-margin", "0.1", "--torque-margin", "0.05",
           "--normal-force-margin", "30", "--save", "0", "--workers", "2"]  # fmt: skip


def _records(checkpoint: Path) -> dict[int, dict]:
    """The checkpoint's records by start, without their wall times."""
    rows = [json.loads(line) for line in checkpoint.read_text().splitlines()[1:]]
    return {r["start"]: {k: v for k, v in r["record"].items() if k != "wall_s"} for r in rows}


def _search(out: Path, *extra) -> tuple[dict, dict]:
    """The 8-start search with `extra` flags: (its records by start, summary.json)."""
    assert cli.main([*_SEARCH, "--out", str(out), *extra]) == 0
    return _records(out / "checkpoint.jsonl"), json.loads((out / "summary.json").read_text())


def _same_summary(a: dict, b: dict) -> None:
    assert a["counts"] == b["counts"] and a["failures"] == b["failures"]
    assert (a["best"] is None) == (b["best"] is None)
    if a["best"] is not None:
        assert a["best"]["cost"] == b["best"]["cost"] and a["best"]["start"] == b["best"]["start"]


@pytest.fixture(scope="module")
def local_search(tmp_path_factory):
    """The 8-start search on this machine's processes: (records, summary, its folder)."""
    out = tmp_path_factory.mktemp("local") / "out"
    records, summary = _search(out)
    assert sorted(records) == list(range(8)) and summary["executor"] == "local"
    return records, summary, out


@pytest.mark.slow  # three 8-start searches (a minute or more each on 2 shared cores)
def test_ray_search_gives_the_records_of_the_local_one_even_with_a_worker_killed(
    ray_cpus, local_search, tmp_path, monkeypatch
):
    records, summary, _ = local_search
    ray_records, ray_summary = _search(tmp_path / "ray", "--executor", "ray")
    assert ray_summary["executor"] == "ray"
    assert ray_records == records  # every field of every start, bit for bit
    _same_summary(ray_summary, summary)
    # One actor killed at the first result, its start run again.
    _KillOnce.killed = []
    monkeypatch.setattr(executor_mod, "make_executor", lambda name, address, cpus: _KillOnce(address, cpus))
    killed_records, killed_summary = _search(tmp_path / "killed", "--executor", "ray")
    assert len(_KillOnce.killed) == 1
    assert killed_records == records
    _same_summary(killed_summary, summary)


@pytest.mark.slow  # two half searches and a whole one
def test_resume_from_a_checkpoint_of_the_other_executor(ray_cpus, local_search, tmp_path):
    """A local checkpoint cut after 3 starts, resumed on Ray, and a Ray checkpoint cut after 5,
    resumed locally: both give the records of the uninterrupted run."""
    records, summary, local_out = local_search
    lines = (local_out / "checkpoint.jsonl").read_text().splitlines()
    half = tmp_path / "half"
    half.mkdir()
    (half / "checkpoint.jsonl").write_text("\n".join(lines[:4]) + "\n")
    resumed, resumed_summary = _search(half, "--executor", "ray", "--resume")
    assert resumed == records
    _same_summary(resumed_summary, summary)
    ray_lines = (half / "checkpoint.jsonl").read_text().splitlines()
    back = tmp_path / "back"
    back.mkdir()
    (back / "checkpoint.jsonl").write_text("\n".join(ray_lines[:6]) + "\n")
    again, again_summary = _search(back, "--resume")
    assert again == records
    _same_summary(again_summary, summary)
