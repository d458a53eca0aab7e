"""Where the stages that farm out work run it: this machine's worker processes
(:class:`LocalExecutor`, the default) or the actors of a Ray cluster (:class:`RayExecutor`).

Both take the same two calls:

* ``run(initializer, initargs, jobs, on_result, workers)``: workers set up once each by
  ``initializer(*initargs, cache, parent)`` (a per-start solver built and jitted, kept for every
  job it is given), every job ``(fn, args)`` sent to a worker as one frees up, and
  ``on_result(j, fn(*args))`` called here, in this process, as each job j finishes (completion
  order).  The constrained search's per-start solve runs so (:mod:`.constrained.solve`): only this
  process writes its checkpoint, whichever executor ran the starts, so ``--resume`` goes on from
  a checkpoint that either one wrote.
* ``map(fn, items, workers)``: ``fn(item)`` of every item, in the order of the items (the
  verification's batches, :func:`.parallel.map_in_workers`).

A job's result is the same whichever executor ran it: the same function on the same arguments,
each worker with one BLAS thread and this process's ``XLA_FLAGS`` (docs/cluster.md).

Ray is an optional dependency (``pip install semiquad_jax[cluster]``), imported only when a
:class:`RayExecutor` is first used.
"""

from __future__ import annotations

import collections
import logging
import os
from typing import Protocol

from . import parallel

__all__ = ["Executor", "LocalExecutor", "RayExecutor", "RayMissing", "make_executor", "EXECUTORS"]

EXECUTORS = ("local", "ray")


class Executor(Protocol):
    """What the stages that farm out work need of an executor (module docstring)."""

    name: str

    def count(self, workers: int | None) -> int:
        """The number of workers for a request of `workers` (None: the executor's default)."""

    def inline(self, workers: int) -> bool:
        """Whether `workers` workers means this process itself (no workers started)."""

    def run(self, initializer, initargs: tuple, jobs, on_result, workers: int | None = None) -> None:
        """Every job of `jobs` on at most `workers` workers (module docstring)."""

    def map(self, fn, items, workers: int | None = None) -> list:
        """``fn(item)`` of every item of `items`, in their order, on at most `workers` workers."""

    def close(self) -> None:
        """Let go of what the executor started."""


class LocalExecutor:
    """This machine's spawned worker processes (:mod:`.parallel`): `workers` of them (default
    the CPU count); one worker is this process itself."""

    name = "local"

    def count(self, workers: int | None) -> int:
        return parallel.worker_count(workers)

    def inline(self, workers: int) -> bool:
        return int(workers) == 1

    def run(self, initializer, initargs: tuple, jobs, on_result, workers: int | None = None) -> None:
        jobs = list(jobs)
        if jobs:
            n = min(self.count(workers), len(jobs))
            parallel.run_in_pool(n, initializer, initargs, jobs, on_result)

    def map(self, fn, items, workers: int | None = None) -> list:
        return parallel.map_in_workers(fn, items, self.count(workers))

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class RayMissing(RuntimeError):
    """``--executor ray`` without Ray installed."""


INSTALL_HINT = "Ray is not installed: pip install semiquad_jax[cluster]"


def import_ray():
    """The `ray` module.

    Raises:
        RayMissing: Ray is not installed (the message says how to install it).
    """
    try:
        import ray
    except ImportError:
        raise RayMissing(INSTALL_HINT) from None
    return ray


def worker_env() -> dict:
    """The environment variables a Ray worker gets from this process: one BLAS thread (as the
    local workers, :data:`.parallel._ONE_THREAD`, unless this process set those variables) and
    this process's ``XLA_FLAGS``, so that a job's arithmetic is that of a local worker."""
    env = {k: os.environ.get(k, v) for k, v in parallel._ONE_THREAD.items()}
    if os.environ.get("XLA_FLAGS"):
        env["XLA_FLAGS"] = os.environ["XLA_FLAGS"]
    return env


class _Actor:
    """A Ray worker: set up once by ``initializer(*initargs, cache, parent)`` (the parent that it
    ends with is its own, Ray's process on its node), then the jobs it is sent, one at a time.
    The compilation cache is the node's ``SEMIQUAD_JAX_CACHE`` where set, else the driver's
    folder."""

    def __init__(self, initializer, initargs, cache):
        cache = os.environ.get("SEMIQUAD_JAX_CACHE") or cache
        initializer(*initargs, cache, os.getppid())

    def pid(self) -> int:
        return os.getpid()

    def call(self, fn, args):
        return fn(*args)


class RayExecutor:
    """Ray actors, one CPU each, on the cluster at `address` (default ``$RAY_ADDRESS``; without
    either a local Ray instance of `cpus` CPUs, default this machine's count, started on first
    use and shut down by :meth:`close`).  `workers` None: one actor per CPU of the cluster.

    A job whose actor dies (its process killed, its node lost) is run again: the actor is
    restarted (its set-up run again) up to `retries` times and the job retried on it; an actor
    beyond its restarts is dropped and its job sent to another.  Only this process sees the
    results (the checkpoint is written here).

    Raises:
        RayMissing: Ray is not installed.
        ValueError: `cpus` < 1 or `retries` < 0.
    """

    name = "ray"

    def __init__(self, address: str | None = None, cpus: int | None = None, retries: int = 3):
        import_ray()
        if cpus is not None and int(cpus) < 1:
            raise ValueError(f"`cpus` must be >= 1, got {cpus}")
        if int(retries) < 0:
            raise ValueError(f"`retries` must be >= 0, got {retries}")
        self.address = address or os.environ.get("RAY_ADDRESS") or None
        self.cpus = None if cpus is None else int(cpus)
        self.retries = int(retries)
        self._started = False
        self._actor_class = None
        self.pids: dict[int, int] = {}  # actor index -> process id (as set up), of the run in progress
        self.busy: dict[int, int] = {}  # actor index -> the job it runs now

    def _ray(self):
        ray = import_ray()
        if not ray.is_initialized():
            common = dict(include_dashboard=False, logging_level=logging.WARNING)
            if self.address:
                ray.init(address=self.address, **common)
            else:
                # "local": a new instance, not one that `ray start` left running on this machine.
                # The tasks' arguments and results are small: a small object store.
                cpus = self.cpus or os.cpu_count() or 1
                ray.init(address="local", num_cpus=cpus, object_store_memory=2**28, **common)
                self._started = True
        if self._actor_class is None:
            self._actor_class = ray.remote(
                num_cpus=1, max_restarts=self.retries, max_task_retries=self.retries
            )(_Actor)
        return ray

    def count(self, workers: int | None) -> int:
        if workers is not None:
            return parallel.worker_count(workers)
        return max(1, int(self._ray().cluster_resources().get("CPU", 1)))

    def inline(self, workers: int) -> bool:
        return False

    def run(self, initializer, initargs: tuple, jobs, on_result, workers: int | None = None) -> None:
        jobs = list(jobs)
        if not jobs:
            return
        ray = self._ray()
        n = min(self.count(workers), len(jobs))
        options = dict(runtime_env={"env_vars": worker_env()})
        cache = parallel.cache_dir()
        actors = [self._actor_class.options(**options).remote(initializer, initargs, cache) for _ in range(n)]
        # An actor gets jobs once it is set up (its pid has come): one that waits for a CPU
        # (more workers than the cluster has, until the autoscaler adds a node) holds none.
        starting = {a.pid.remote(): i for i, a in enumerate(actors)}
        queue = collections.deque(range(len(jobs)))
        running = {}  # the job's result (an ObjectRef) -> (actor index, job index)
        idle = []
        self.pids, self.busy = {}, {}
        died = None

        def send(a: int) -> None:
            j = queue.popleft()
            fn, args = jobs[j]
            running[actors[a].call.remote(fn, args)] = (a, j)
            self.busy[a] = j

        try:
            while running or (queue and starting):
                [ref], _ = ray.wait([*running, *starting], num_returns=1)
                if ref in starting:
                    a = starting.pop(ref)
                    try:
                        self.pids[a] = ray.get(ref)
                    except ray.exceptions.RayActorError as err:  # its set-up failed every time
                        actors[a], died = None, err
                        continue
                    idle.append(a)
                else:
                    a, j = running.pop(ref)
                    del self.busy[a]
                    try:
                        out = ray.get(ref)
                    except ray.exceptions.RayActorError as err:  # beyond its restarts
                        actors[a], died = None, err
                        queue.appendleft(j)  # its job to another
                    else:
                        on_result(j, out)
                        idle.append(a)
                while idle and queue:
                    send(idle.pop())
            if queue:
                why = str(died).strip().splitlines()[-1] if died is not None else ""  # the cause
                raise RuntimeError(
                    f"every Ray worker died ({self.retries} restarts each), {len(queue)} of "
                    f"{len(jobs)} jobs not run: {why}"
                )
        finally:
            for actor in actors:
                if actor is not None:
                    ray.kill(actor)
            self.busy = {}

    def map(self, fn, items, workers: int | None = None) -> list:
        items = list(items)
        out = [None] * len(items)

        def keep(i, result):
            out[i] = result

        self.run(parallel.init_process, (), [(fn, (item,)) for item in items], keep, workers)
        return out

    def close(self) -> None:
        """Shut down the local Ray instance this executor started (a cluster is left running)."""
        if self._started:
            import_ray().shutdown()
            self._started = False
            self._actor_class = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def make_executor(name: str = "local", address: str | None = None, cpus: int | None = None):
    """The executor called `name` (:data:`EXECUTORS`); `address` and `cpus` are the Ray
    executor's.

    Raises:
        ValueError: an unknown name, or an address for the local executor.
        RayMissing: ``ray`` without Ray installed.
    """
    if name == "local":
        if address is not None:
            raise ValueError("an address is for the ray executor (--executor ray)")
        return LocalExecutor()
    if name == "ray":
        return RayExecutor(address, cpus)
    raise ValueError(f"executor must be one of {', '.join(EXECUTORS)}, got {name!r}")
