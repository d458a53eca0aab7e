"""Worker processes: a pool of spawned processes set up for JAX work (one BLAS thread each, this
process's compilation cache, ended with this process and deaf to Ctrl-C), and the mapping of a
function over items in it.  The constrained search's per-start solve and the verification's
batches run here."""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
import time
import types
from concurrent.futures import ProcessPoolExecutor, as_completed

__all__ = ["worker_count", "map_in_workers", "run_in_pool", "exit_with_parent", "init_process", "PlainMain"]


def exit_with_parent(parent: int, interval: float = 0.5) -> threading.Thread:
    """In a worker: end this process (``os._exit``) as soon as its parent `parent` is gone.  A
    pool's worker whose parent was killed would otherwise go on for ever: it blocks on the
    pool's queue, whose write end every spawned worker holds too, so no end of file comes.
    Returns the watching (daemon) thread."""

    def watch():
        while os.getppid() == parent:
            time.sleep(interval)
        os._exit(1)

    thread = threading.Thread(target=watch, name="exit-with-parent", daemon=True)
    thread.start()
    return thread


# Set in every worker process of the pool (:func:`init_process`): code that would split its work
# over the cores in threads (control.robustness) runs it in one thread there.
WORKER_ENV = "SEMIQUAD_JAX_WORKER_PROCESS"


def init_process(cache: str | None, parent: int) -> None:
    """A worker's set-up: it ends with its parent, ignores Ctrl-C, and uses the parent's
    compilation cache."""
    exit_with_parent(parent)
    os.environ[WORKER_ENV] = "1"  # the pool uses the cores: no threads inside a worker
    # Ctrl-C reaches the whole process group: the parent decides (its pool is ended), a worker
    # does not die half-way through a job on its own.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import jax

    import semiquad_jax  # noqa: F401  (float64 before any array)

    if cache:
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def worker_count(workers: int | None = None) -> int:
    """The number of worker processes: `workers`, or the CPU count where None.

    Raises:
        ValueError: `workers` < 1.
    """
    if workers is None:
        return os.cpu_count() or 1
    if int(workers) < 1:
        raise ValueError(f"`workers` must be >= 1, got {workers}")
    return int(workers)


def cache_dir() -> str | None:
    """This process's persistent compilation cache folder (None: no cache)."""
    import jax

    return jax.config.jax_compilation_cache_dir


def map_in_workers(fn, items, workers: int, executor=None) -> list:
    """``fn(item)`` for every item in `workers` spawned processes set up by :func:`init_process`
    (one BLAS thread each, the compilation cache, ended with this process), the results in the
    order of `items`; or on `workers` workers of `executor` (:mod:`.executor`, the Ray cluster's
    actors say).  `fn` must be importable (a module-level function) and `items` picklable.

    Raises:
        ValueError: `workers` < 1.
    """
    if executor is not None:
        return executor.map(fn, items, workers)
    workers = worker_count(workers)
    items = list(items)
    out = [None] * len(items)

    def keep(i, result):
        out[i] = result

    jobs = [(fn, (item,)) for item in items]
    run_in_pool(min(workers, max(1, len(items))), init_process, (), jobs, keep)
    return out


def run_in_pool(workers: int, initializer, initargs: tuple, jobs, on_result) -> None:
    """Every job ``(fn, args)`` in `workers` spawned processes set up by ``initializer(*initargs,
    cache, parent)`` (the compilation cache of this process, its pid); ``on_result(j, fn(*args))``
    here as each job j finishes.  On an error or Ctrl-C the workers are ended at once."""
    cache = cache_dir()
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=initializer, initargs=(*initargs, cache, os.getpid())
    ) as ex:
        with PlainMain():  # the workers are spawned by these submits
            futures = {ex.submit(fn, *args): j for j, (fn, args) in enumerate(jobs)}
        try:
            for fut in as_completed(futures):
                on_result(futures[fut], fut.result())
        except BaseException:  # Ctrl-C or an error: end the workers now, not after every job
            end_pool(ex)
            raise


# A worker's linear algebra (IPOPT's MUMPS, numpy's BLAS) on one thread: the workers are the
# parallelism, and threads beside them would contend for the same cores.
_ONE_THREAD = dict(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")


class PlainMain:
    """While active, `__main__` is an empty module: a spawned worker then imports only this
    package, not the caller's script (a script without an ``if __name__ == "__main__"`` guard
    would otherwise run again in every worker); and the environment asks for one BLAS thread
    (`_ONE_THREAD`, unless the caller set those variables), which the workers inherit."""

    def __enter__(self):
        self._main = sys.modules["__main__"]
        sys.modules["__main__"] = types.ModuleType("__main__")
        self._env = {k: os.environ.get(k) for k in _ONE_THREAD}
        for k, v in _ONE_THREAD.items():
            os.environ.setdefault(k, v)

    def __exit__(self, *exc):
        sys.modules["__main__"] = self._main
        for k, v in self._env.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def end_pool(ex: ProcessPoolExecutor) -> None:
    """Cancel what a pool has not started and terminate its workers (with a checkpoint, `resume`
    goes on from the starts that finished)."""
    procs = list((getattr(ex, "_processes", None) or {}).values())  # shutdown() forgets them
    ex.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        proc.terminate()
