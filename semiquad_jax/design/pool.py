"""IPOPT on many starts, one start at a time, in worker processes (the cores of the machine).

Each start is solved in two phases (:meth:`.polish.IpoptPolisher.run`): the rows alone on a coarse
node set (a feasibility problem), then, where that succeeded, rows and cost on the fine node set
from there.  A worker builds its problem once from a :class:`ProblemSpec` (the space, the cost, the
margins: plain data, so that it pickles) and keeps it, jitted, for every start it is given; the
compiles come from the persistent cache after the first worker.

:func:`solve_starts` returns one record per start in the order of the starts, with progress on
stderr and, given a checkpoint file, resumes where an interrupted run stopped (one JSON line per
finished start, the run's identity on the first).
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
import sys
import time
import types
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

__all__ = ["ProblemSpec", "solve_starts", "StartSolver"]


@dataclasses.dataclass(frozen=True)
class ProblemSpec:
    """What a worker needs to build the problems: the space's arguments, the cost, the margins
    (a dict of :class:`.constraints.Margins` fields), the node sets and the solver limits."""

    degree: int
    step: object  # a step name or a length [m]
    impact: str
    kind: object
    margins: dict
    realisable: bool = True
    nodes: int = 17  # the rows-only phase
    polish_nodes: int = 33  # the cost phase
    tol: float = 1e-8  # rows-only phase (scaled rows)
    polish_tol: float = 1e-9
    max_iter: int = 200
    polish_iter: int = 200
    params: object = None  # RobotParams (default: the robot's)
    space_object: object = None  # a DesignSpace to use as it is (one process only)
    solver: str = "semiquad_jax.design.pool:StartSolver"  # the per-start solver, "module:name"

    def solver_class(self):
        """The class named by `solver` (imported here, or in a worker)."""
        import importlib

        module, _, name = self.solver.partition(":")
        return getattr(importlib.import_module(module), name)

    def space(self):
        from .space import DesignSpace

        if self.space_object is not None:
            return self.space_object
        return DesignSpace(self.degree, self.step, self.impact)


class StartSolver:
    """The IPOPT phases of one start (built once per process): the rows on `nodes`, then rows and
    cost on `polish_nodes` (the rows alone there where the cost phase loses feasibility)."""

    def __init__(self, spec: ProblemSpec):
        from .constraints import Margins, make_constraints
        from .polish import IpoptPolisher

        self.spec = spec
        space = spec.space()
        margins = Margins(**spec.margins)
        rows = dict(kind=spec.kind, realisable=spec.realisable, margins=margins, params=spec.params)
        self.coarse = IpoptPolisher(
            make_constraints(space, **rows, nodes=spec.nodes), spec.tol, spec.max_iter
        )
        self.fine = IpoptPolisher(
            make_constraints(space, **rows, nodes=spec.polish_nodes),
            spec.polish_tol,
            spec.polish_iter,
        )

    def __call__(self, x0) -> dict:
        """Record of one start: x (the end point), f, violation, binding, success, phase,
        iterations, message, wall_s (both phases)."""
        t0 = time.perf_counter()
        rec = self.coarse.solve(np.asarray(x0, dtype=float), cost=False)
        if not rec["success"]:
            rec["phase"] = f"rows ({self.spec.nodes} nodes)"
        else:
            # From a point that satisfies the coarse rows: rows and cost on the fine nodes; where
            # that loses feasibility, the fine rows alone from the same point.
            n_rows = rec["iterations"]
            fine = self.fine.solve(rec["x"], cost=True)
            if not fine["success"]:
                fine = self.fine.solve(rec["x"], cost=False)
                fine["phase"] = f"rows ({self.spec.polish_nodes} nodes; the cost phase lost feasibility)"
                if not fine["success"]:
                    fine["phase"] = f"rows ({self.spec.polish_nodes} nodes)"
            fine["iterations"] += n_rows
            rec = fine
        rec["wall_s"] = time.perf_counter() - t0
        return rec


_WORKER: StartSolver | None = None


def _init_worker(spec: ProblemSpec, cache: str | None) -> None:
    global _WORKER
    import jax

    import semiquad_jax  # noqa: F401  (float64 before any array)

    if cache:
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    _WORKER = spec.solver_class()(spec)


class _PlainMain:
    """While active, `__main__` is an empty module: a spawned worker then imports only this
    package, not the caller's script (a script without an ``if __name__ == "__main__"`` guard
    would otherwise run again in every worker)."""

    def __enter__(self):
        self._main = sys.modules["__main__"]
        sys.modules["__main__"] = types.ModuleType("__main__")

    def __exit__(self, *exc):
        sys.modules["__main__"] = self._main


def _solve_one(i: int, x0) -> tuple[int, dict]:
    return i, _WORKER(x0)


def _jsonable(rec: dict) -> dict:
    return {k: (np.asarray(v).tolist() if k == "x" else v) for k, v in rec.items()}


def _read_checkpoint(path: Path, identity: str) -> dict[int, dict]:
    from .multistart import CheckpointError

    try:
        lines = path.read_text().splitlines()
    except OSError as err:
        raise CheckpointError(f"cannot read checkpoint {path}: {err}") from None
    if not lines or json.loads(lines[0]).get("identity") != identity:
        raise CheckpointError(f"checkpoint {path} belongs to another run (identity differs)")
    done = {}
    for line in lines[1:]:
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut short by the interruption
        rec = row["record"]
        rec["x"] = np.asarray(rec["x"], dtype=float)
        done[int(row["start"])] = rec
    return done


def solve_starts(
    spec: ProblemSpec,
    xs,
    workers: int | None = None,
    checkpoint=None,
    resume: bool = False,
    identity: str = "",
    log=None,
) -> list[dict]:
    """:class:`StartSolver` on every row of `xs` (physical parameters), `workers` processes
    (default: the CPU count, at most the number of starts; 1 runs in this process).

    Raises:
        ValueError: `workers` < 1.
        CheckpointError: `resume` with a checkpoint of another run.
    """
    xs = np.atleast_2d(np.asarray(xs, dtype=float))
    k = xs.shape[0]
    if workers is None:
        workers = os.cpu_count() or 1
    if int(workers) < 1:
        raise ValueError(f"`workers` must be >= 1, got {workers}")
    workers = max(1, min(int(workers), k))
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    results: dict[int, dict] = {}
    path = Path(checkpoint) if checkpoint is not None else None
    if path is not None and resume and path.exists():
        results = _read_checkpoint(path, identity)
        log(f"resumed {len(results)} of {k} starts from {path}")
    elif path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(dict(identity=identity)) + "\n")
    todo = [i for i in range(k) if i not in results]
    t0 = time.perf_counter()

    def finish(i, rec):
        results[i] = rec
        if path is not None:
            with path.open("a") as f:
                f.write(json.dumps(dict(start=i, record=_jsonable(rec)), default=float) + "\n")
        n = len(results)
        if n % max(1, min(16, k // 8 or 1)) == 0 or n == k:
            ok = sum(r["success"] for r in results.values())
            rate = (time.perf_counter() - t0) / max(1, n - (k - len(todo)))
            log(f"solved {n}/{k} starts: {ok} satisfy every row; {rate:.1f} s a start, about "
                f"{rate * (k - n) / 60:.1f} min left")  # fmt: skip

    if spec.space_object is not None:
        workers = 1
    if workers == 1:
        solver = spec.solver_class()(spec)
        for i in todo:
            finish(i, solver(xs[i]))
    elif todo:
        import jax

        cache = jax.config.jax_compilation_cache_dir
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(
            workers, mp_context=ctx, initializer=_init_worker, initargs=(spec, cache)
        ) as ex:
            with _PlainMain():  # the workers are spawned by these submits
                futures = [ex.submit(_solve_one, i, xs[i]) for i in todo]
            for fut in as_completed(futures):
                finish(*fut.result())
    return [results[i] for i in range(k)]
