"""The per-start solve of the search on many starts, one start at a time, in worker processes (the
cores of the machine).

Each start is solved in phases (:class:`StartSolver`): the rows alone on a coarse node set (a
feasibility problem: the elastic method of elastic.py, then the interior point of interior.py),
then, where that succeeded, a short cost phase on the same nodes and the nearest point that
satisfies the rows on the fine node set (SLSQP).  A worker builds its problem once from a
:class:`ProblemSpec` (the space, the cost, the margins: plain data, so that it pickles) and keeps
it, jitted, for every start it is given; the compiles come from the persistent cache after the
first worker.

:func:`solve_starts` returns one record per start in the order of the starts, with progress on
stderr and, given a checkpoint file, resumes where an interrupted run stopped (one JSON line per
finished start, the run's identity on the first).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import multiprocessing
import os
import signal
import sys
import threading
import time
import types
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

__all__ = [
    "ProblemSpec",
    "solve_starts",
    "resumed_count",
    "StartSolver",
    "map_in_workers",
    "worker_count",
    "compiles_ahead",
]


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
    cost_iterations: int = 30  # the cost phase on `nodes` (0: none, the rows' solution projected)
    handoff: float = 0.0  # the rows phase is done within this violation (SearchSettings.rows_handoff)
    working_set: float | None = 1.0  # the SLSQP phases' working set (polish.py; None: every row)
    rows_solvers: tuple = ("elastic", "interior")  # the rows phase's solvers, each from the start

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


# A rows-only solve stops early where its largest scaled violation is still above v at iteration
# k (k, v): starts that lead nowhere.  Calibrated on 96 screened starts of another seed (seed 1,
# the must-show search, after the batched Levenberg–Marquardt steps), IPOPT run to 200
# iterations without a schedule: 70 reached the rows (434 s); the previous schedule ((60, 50),
# (100, 3), (150, 0.5)) kept 69 in 269 s, this one 63 in 183 s (2.9 s of IPOPT a solution
# instead of 3.9).
GIVE_UP = ((15, 10.0), (30, 3.0), (50, 0.5))
# Phase 3's iteration limit: SLSQP's projection, in variables scaled by the box, needed 2–25
# iterations where it succeeded (105 projections of 128 screened starts of seed 3, median 5, 99th
# percentile 23); the 4 that failed ran to their limit, at violations of 21–799 (diverged).
PROJECTION_ITERATIONS = 30
# … and it stops where its last 3 iterates all violate a row by more than 10 (polish.py's
# `diverged`): in the 1024-start must-show search (e18), 74 of the 893 gaits came from the second
# projection, each after a first that had run its 30 iterations at violations of 20–1300, ~2.8 s
# a start of the 871 s of worker time.
PROJECTION_DIVERGED = (3, 10.0)


class StartSolver:
    """The phases of one start (built once per process):

    1. the rows alone on `nodes` (a feasibility problem), done at the first iterate within
       `handoff` of every row (`ProblemSpec.handoff`; 0: within `tol`), by the solvers of
       `ProblemSpec.rows_solvers` in turn, each from the start where the one before failed
       (:func:`rows_solvers`): by default the elastic barrier method of elastic.py (the least
       violation, smoothed ℓ1, by Gauss–Newton steps; a few ms an iteration), then the dense
       interior point of interior.py (given up early per its own schedule).  IPOPT (its filter
       line search, restoration phase and watchdog; ~30 ms an iteration; hopeless starts given
       up per `GIVE_UP`) is there to be asked for: after the two it reached the rows from none
       of the 11 of 96 screened starts they had failed on;
    2. SLSQP on rows and cost on `nodes` from there, at most `cost_iterations` (an active-set
       method: from a feasible point it lowers the cost in a few iterations, each cheaper than
       one of IPOPT, whose limited-memory Hessian and barrier make slow work of the same);
    3. SLSQP to the feasible point on `polish_nodes` nearest to where phase 2 stopped (a
       projection: a handful of iterations, at most `PROJECTION_ITERATIONS`, the cost kept);
       where that fails, SLSQP from phase 1's point.

    Measured on 12 starts (degree 3, d = 0.0636 m, the must-show margins; one thread): phase 2
    with 30 iterations ends at a lower cost than IPOPT's 30 (e.g. 0.99 against 1.31) in half the
    time, and the projection takes 4–12 SLSQP iterations, 0.1–0.3 s, where IPOPT took 43–73
    iterations, 5–8 s, to the same point.  On 96 starts of seed 0 after the feasibility phase
    (``benchmarks/start_phases.py --starts 96 --offset 100``, two workers): 69 through phase 1
    (35.3 s; 24.0 s more on the 27 that failed); the projection straight from phase 1's point
    brought 61 through in 15.9 s, phases 2 and 3 brought 65 in 28.1 + 11.7 s; phase 1's cost
    ranks the end costs poorly (correlation 0.35, the best end cost 30th of 65 by it), so phase
    2 runs on every start (`cost_iterations` 0 leaves it out: cheaper, fewer gaits, none of them
    optimised).  IPOPT on the fine nodes, tried last after both
    projections had failed, rescued 1 of 9 starts in the 1024-start must-show search for 94 s of
    worker time, and 0 of 7 for 79 s once the projections ran in scaled variables: no longer tried.

    The SLSQP phases see a working set (`ProblemSpec.working_set`, polish.py): the equalities and
    the inequalities within 1.0 of active, rows they violate added as they go.  Measured on the
    12 of 24 screened starts (seed 0, one thread) that reached the rows: cost phases 8.2 → 5.0 s,
    projections 2.6 → 2.1 s, all 12 projections successful, costs within ±0.3 of the full
    rows' (some lower, some higher); within 0.5 of active, 2 projections failed (0.2: 4).  The
    rows phase keeps every row: with a working set of 0.5 IPOPT reached the rows from 4 of the
    24 starts instead of 12 (its iterates, far from feasible, violate rows left out, and each
    round starts the give-up schedule again).
    """

    def __init__(self, spec: ProblemSpec):
        from .constraints import Margins, make_constraints
        from .polish import SlsqpPolisher

        self.spec = spec
        space = spec.space()
        margins = Margins(**spec.margins)
        rows = dict(kind=spec.kind, realisable=spec.realisable, margins=margins, params=spec.params)
        coarse = make_constraints(space, **rows, nodes=spec.nodes)
        fine = make_constraints(space, **rows, nodes=spec.polish_nodes)
        ws = spec.working_set
        self.cost = SlsqpPolisher(coarse, spec.tol, max(1, spec.cost_iterations), working_set=ws)
        self.rows = rows_solvers(coarse, spec, share=self.cost)
        self.project = SlsqpPolisher(
            fine, spec.polish_tol, min(spec.polish_iter, PROJECTION_ITERATIONS), working_set=ws,
            diverged=PROJECTION_DIVERGED,
        )  # fmt: skip

    def __call__(self, x0) -> dict:
        """Record of one start: x (the end point), f, violation, binding, success, phase,
        iterations, message, wall_s (all phases)."""
        t0 = time.perf_counter()
        rec = self.rows_phase(np.asarray(x0, dtype=float))
        if not rec["success"]:
            rec["phase"] = f"rows ({self.spec.nodes} nodes)"
            rec["wall_s"] = time.perf_counter() - t0
            return rec
        iterations = rec["iterations"]
        fine = f"{self.spec.polish_nodes} nodes"
        attempts = []
        if self.spec.cost_iterations > 0:
            opt = self.cost.solve(rec["x"], cost=True)
            iterations += opt["iterations"]
            attempts.append((self.project, opt["x"], "the cost phase's end"))
        attempts.append((self.project, rec["x"], "the rows' solution"))
        for polisher, start, what in attempts:
            final = polisher.solve(start, nearest=True)
            iterations += final["iterations"]
            final["phase"] = f"nearest feasible point ({fine}, SLSQP) to {what}"
            if final["success"]:
                break
        final["iterations"] = iterations
        final["wall_s"] = time.perf_counter() - t0
        return final

    def warm_up(self) -> None:
        """Compile every function the phases call (the rows solvers share the cost phase's)."""
        for _, polisher in self.rows:
            polisher.warm_up()
        self.project.warm_up()

    def rows_phase(self, x0) -> dict:
        """Phase 1 from x0: each rows solver in turn (`rows_solvers`), every one from x0, until
        one reaches the rows; the record's ``rows_solver`` names that one (or "none"), its
        ``iterations`` count every solver's."""
        iterations, solver = 0, "none"
        for name, polisher in self.rows:
            rec = polisher.solve(x0, cost=False)
            iterations += rec["iterations"]
            if rec["success"]:
                solver = name
                break
        rec["iterations"] = iterations
        rec["rows_solver"] = solver
        return rec


ROWS_SOLVERS = ("elastic", "interior", "ipopt")
"""The rows phase's solvers by name: elastic.py's, interior.py's, IPOPT (polish.py)."""
_ROWS_SOLVER_NAMES = dict(elastic="elastic", interior="interior point", ipopt="IPOPT")


def check_rows_solvers(names) -> tuple:
    """`names` as a tuple of :data:`ROWS_SOLVERS` names, each at most once.

    Raises:
        ValueError: an unknown or repeated name, or none.
    """
    names = tuple(str(n).strip().lower() for n in names)
    bad = [n for n in names if n not in ROWS_SOLVERS]
    if not names or bad or len(set(names)) != len(names):
        raise ValueError(
            f"`rows_solvers` must be distinct names among {', '.join(ROWS_SOLVERS)}, got {names or 'none'}"
        )
    return names


def rows_solvers(problem, spec: ProblemSpec, share) -> list:
    """The rows phase's polishers of `spec.rows_solvers` on `problem`, as (record name, polisher)
    pairs, sharing `share`'s compiled functions; the elastic method hands on within
    :data:`.elastic.HANDOFF` (or `spec.handoff` where smaller).  It and the interior point need
    a box of positive width in every free parameter; where it has none, they are left out and
    IPOPT is used (added if it was not asked for)."""
    from .elastic import HANDOFF as ELASTIC_HANDOFF
    from .elastic import ElasticPolisher
    from .interior import GIVE_UP as INTERIOR_GIVE_UP
    from .interior import ITERATIONS as INTERIOR_ITERATIONS
    from .interior import InteriorPointPolisher
    from .polish import IpoptPolisher

    names = check_rows_solvers(spec.rows_solvers)
    accept = max(spec.tol, spec.handoff)
    if not np.all(problem.upper[1:] > problem.lower[1:]):
        names = ("ipopt",)
    out, trials = [], share
    for name in names:
        if name == "elastic":
            handoff = max(spec.tol, min(spec.handoff, ELASTIC_HANDOFF))
            polisher = trials = ElasticPolisher(problem, spec.tol, share=trials, accept=handoff)
        elif name == "interior":
            polisher = trials = InteriorPointPolisher(
                problem, spec.tol, INTERIOR_ITERATIONS, INTERIOR_GIVE_UP, share=trials, accept=accept
            )
        else:
            polisher = IpoptPolisher(problem, spec.tol, spec.max_iter, GIVE_UP, share=share, accept=accept)
        out.append((_ROWS_SOLVER_NAMES[name], polisher))
    return out


_WORKER: StartSolver | None = None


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


def _init_process(cache: str | None, parent: int) -> None:
    """A worker's set-up: it ends with its parent, ignores Ctrl-C, and uses the parent's
    compilation cache."""
    exit_with_parent(parent)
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


def _init_worker(spec: ProblemSpec, cache: str | None, parent: int) -> None:
    global _WORKER
    _init_process(cache, parent)
    _WORKER = spec.solver_class()(spec)


def _cache_dir() -> str | None:
    """This process's persistent compilation cache folder (None: no cache)."""
    import jax

    return jax.config.jax_compilation_cache_dir


def _warm(spec: ProblemSpec, cache: str, parent: int) -> None:
    os.nice(10)  # the parent's own work first: this process takes the core it leaves idle
    _init_process(cache, parent)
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
    cache = _cache_dir()
    proc = None
    if cache and worker_count(workers) > 1 and spec.space_object is None:
        with _PlainMain():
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


def map_in_workers(fn, items, workers: int) -> list:
    """``fn(item)`` for every item in `workers` spawned processes set up as the solve's
    (one BLAS thread each, the compilation cache, ended with this process), the results in the
    order of `items`.  `fn` must be importable (a module-level function) and `items` picklable.

    Raises:
        ValueError: `workers` < 1.
    """
    workers = worker_count(workers)
    items = list(items)
    out = [None] * len(items)

    def keep(i, result):
        out[i] = result

    jobs = [(fn, (item,)) for item in items]
    _run_in_pool(min(workers, max(1, len(items))), _init_process, (), jobs, keep)
    return out


def _run_in_pool(workers: int, initializer, initargs: tuple, jobs, on_result) -> None:
    """Every job ``(fn, args)`` in `workers` spawned processes set up by ``initializer(*initargs,
    cache, parent)`` (the compilation cache of this process, its pid); ``on_result(j, fn(*args))``
    here as each job j finishes.  On an error or Ctrl-C the workers are ended at once."""
    cache = _cache_dir()
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=initializer, initargs=(*initargs, cache, os.getpid())
    ) as ex:
        with _PlainMain():  # the workers are spawned by these submits
            futures = {ex.submit(fn, *args): j for j, (fn, args) in enumerate(jobs)}
        try:
            for fut in as_completed(futures):
                on_result(futures[fut], fut.result())
        except BaseException:  # Ctrl-C or an error: end the workers now, not after every job
            _end_pool(ex)
            raise


# A worker's linear algebra (IPOPT's MUMPS, numpy's BLAS) on one thread: the workers are the
# parallelism, and threads beside them contend for the same cores (measured: twice the CPU time).
_ONE_THREAD = dict(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")


class _PlainMain:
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


def resumed_count(checkpoint, resume: bool, identity: str) -> int:
    """How many starts :func:`solve_starts` would take from `checkpoint` with `resume` (0 without
    either, or where the file does not exist yet).

    Raises:
        CheckpointError: a checkpoint of another run.
    """
    path = Path(checkpoint) if checkpoint is not None else None
    if path is None or not resume or not path.exists():
        return 0
    return len(_read_checkpoint(path, identity))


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
    workers = max(1, min(worker_count(workers), k))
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
        jobs = [(_solve_one, (i, xs[i])) for i in todo]
        _run_in_pool(workers, _init_worker, (spec,), jobs, lambda _, out: finish(*out))
    return [results[i] for i in range(k)]


def _end_pool(ex: ProcessPoolExecutor) -> None:
    """Cancel what a pool has not started and terminate its workers (with a checkpoint, `resume`
    goes on from the starts that finished)."""
    procs = list((getattr(ex, "_processes", None) or {}).values())  # shutdown() forgets them
    ex.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        proc.terminate()
