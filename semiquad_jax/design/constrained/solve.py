"""The per-start solve on many starts, one start at a time, in worker processes (the cores of the
machine).

A worker builds its per-start solver once from a :class:`.start_solver.ProblemSpec` (plain data,
so that it pickles) and keeps it, jitted, for every start it is given; the compiles come from the
persistent cache after the first worker, and :func:`compiles_ahead` fills that cache while the
main process screens the starts.

:func:`solve_starts` returns one record per start in the order of the starts, with progress on
stderr and, given a checkpoint file, resumes where an interrupted run stopped (a line per finished
start, :mod:`..checkpoint`).
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import time
from pathlib import Path

import numpy as np

from .. import parallel
from ..checkpoint import append_start, begin_starts, start_records
from ..executor import LocalExecutor
from ..progress import progress
from .start_solver import ProblemSpec

__all__ = ["solve_starts", "resumed_count", "compiles_ahead"]

_WORKER = None  # a worker process's per-start solver


def _init_worker(spec: ProblemSpec, cache: str | None, parent: int) -> None:
    global _WORKER
    parallel.init_process(cache, parent)
    _WORKER = spec.solver_class()(spec)


def _warm(spec: ProblemSpec, cache: str, parent: int) -> None:
    os.nice(10)  # the parent's own work first: this process takes the core it leaves idle
    parallel.init_process(cache, parent)
    spec.solver_class()(spec).warm_up()


@contextlib.contextmanager
def compiles_ahead(spec: ProblemSpec, workers: int | None = None, log=None):
    """While the block runs, one spawned process compiles the per-start solver's functions of
    `spec` into the persistent compilation cache (`warm_up`); leaving the block waits for it.
    The pool's workers then load them from the cache instead of each compiling them, and the
    compiles run beside this process's own work (mostly compiles too, on one core of two).
    Nothing is started without a cache folder, for one worker, or for a space the workers
    cannot rebuild (`space_object`); the block is given whether one was started.  On an error in
    the block the process is ended."""
    cache = parallel.cache_dir()
    proc = None
    if cache and parallel.worker_count(workers) > 1 and spec.space_object is None:
        with parallel.PlainMain():
            proc = multiprocessing.get_context("spawn").Process(
                target=_warm, args=(spec, cache, os.getpid()), name="compiles-ahead", daemon=True
            )
            proc.start()
    try:
        yield proc is not None
        if proc is not None:
            if proc.is_alive() and log is not None:
                log("waiting for the per-start solver's compiles")
            proc.join()
            if proc.exitcode != 0 and log is not None:
                log(f"the compiles ahead ended with exit code {proc.exitcode}: each worker compiles its own")
    finally:
        if proc is not None and proc.is_alive():
            proc.terminate()
            proc.join(5.0)


def _solve_one(i: int, x0) -> tuple[int, dict]:
    return i, _WORKER(x0)


def resumed_count(checkpoint, resume: bool, identity: str) -> int:
    """How many starts :func:`solve_starts` would take from `checkpoint` with `resume` (0 without
    either, or where the file does not exist yet).

    Raises:
        CheckpointError: a checkpoint of another run.
    """
    path = Path(checkpoint) if checkpoint is not None else None
    if path is None or not resume or not path.exists():
        return 0
    return len(start_records(path, identity))


def solve_starts(
    spec: ProblemSpec,
    xs,
    workers: int | None = None,
    checkpoint=None,
    resume: bool = False,
    identity: str = "",
    log=None,
    executor=None,
) -> list[dict]:
    """The per-start solver of `spec` (:class:`.start_solver.StartSolver`) on every row of `xs` (physical parameters), `workers` processes
    (default: the CPU count, at most the number of starts; 1 runs in this process) of
    `executor` (:mod:`..executor`; default this machine's worker processes).  The checkpoint is
    written here, whichever executor solves the starts.

    Raises:
        ValueError: `workers` < 1.
        CheckpointError: `resume` with a checkpoint of another run.
    """
    xs = np.atleast_2d(np.asarray(xs, dtype=float))
    k = xs.shape[0]
    executor = LocalExecutor() if executor is None else executor
    workers = max(1, min(executor.count(workers), k))
    log = log or progress()
    results: dict[int, dict] = {}
    path = Path(checkpoint) if checkpoint is not None else None
    if path is not None and resume and path.exists():
        results = start_records(path, identity)
        log(f"resumed {len(results)} of {k} starts from {path}")
    elif path is not None:
        begin_starts(path, identity)
    todo = [i for i in range(k) if i not in results]
    t0 = time.perf_counter()

    def finish(i, rec):
        results[i] = rec
        if path is not None:
            append_start(path, i, rec)
        n = len(results)
        if n % max(1, min(16, k // 8 or 1)) == 0 or n == k:
            ok = sum(r["success"] for r in results.values())
            rate = (time.perf_counter() - t0) / max(1, n - (k - len(todo)))
            log(f"solved {n}/{k} starts: {ok} satisfy every row; {rate:.1f} s a start, about "
                f"{rate * (k - n) / 60:.1f} min left")  # fmt: skip

    if spec.space_object is not None or executor.inline(workers):
        solver = spec.solver_class()(spec)
        for i in todo:
            finish(i, solver(xs[i]))
    elif todo:
        jobs = [(_solve_one, (i, xs[i])) for i in todo]
        executor.run(_init_worker, (spec,), jobs, lambda _, out: finish(*out), workers)
    return [results[i] for i in range(k)]
