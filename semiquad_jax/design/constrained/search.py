"""The constrained gait search, in stages with one job each (docs/model.md §12).

1. **starts** (:func:`.starts.search_starts`): each start the best of ``draws`` random draws of
   the space by its largest scaled row violation (batched on the fast path), then, if asked
   (``feasibility_iterations``, default none), batched Levenberg–Marquardt steps on the rows of
   every start at once (:mod:`.feasibility`);
2. **solve** (:func:`solve_all_starts`: :class:`.start_solver.StartSolver` on every start, in
   worker processes, :mod:`.solve`, a checkpoint line per start): the rows alone on
   ``ipopt_nodes`` nodes (the elastic method, then the interior point from the same start where
   it fails; ``rows_solvers``), SLSQP on rows and cost there for a few iterations, then SLSQP to
   the nearest point that satisfies the rows on ``polish_nodes``;
3. **verify and rank** (:func:`verify_and_rank`): the simulator of record (:func:`..verify.verify`,
   rtol 1e-12) on every solved start, the margins it measures (:mod:`.margins`), and the distinct
   confirmed gaits by cost;
4. **save** (:func:`save_best`): the best of them as gait files, each with its achieved margins.

:func:`constrained_design` runs them in order and returns a JSON-able result.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ...params import RobotParams
from .. import results
from ..executor import LocalExecutor
from ..problem.constraints import Margins
from ..progress import progress
from ..space import DesignSpace
from ..verify import verify
from .margins import confirmed, simulator_margins, tightened

__all__ = [
    "SearchSettings",
    "load_settings",
    "constrained_design",
    "solve_all_starts",
    "verify_and_rank",
    "save_best",
    "record_name",
]


@dataclasses.dataclass(frozen=True)
class SearchSettings:
    """Settings of :func:`constrained_design` (docs/search.md describes each field,
    docs/performance.md why these values).

    Raises:
        ValueError: a field out of its range (the message names the field).
    """

    draws: int = 64  # random draws per start, the best (smallest largest violation) kept
    spread: float = 0.1  # std [rad] of the random starts' interior control points
    ipopt_nodes: int = 17  # Chebyshev nodes per phase of the screening, the rows and cost phases
    ipopt_iterations: int = 200  # IPOPT's iteration limit, where it is one of `rows_solvers`
    polish_nodes: int = 33  # nodes of the projection and of the verification's fast-path gait
    polish_iterations: int = 200  # the projection's limit (at most its own, start_solver.py)
    polish_tol: float = 1e-9  # largest scaled violation of a solved start's rows
    # Batched Levenberg–Marquardt steps on the screened starts before the per-start solve (0: none).
    feasibility_iterations: int = 0
    # SLSQP iterations on rows and cost after the rows phase (0: none, the rows' solution projected).
    cost_iterations: int = 30
    # The rows phase hands its point on to the cost phase at its first iterate within this largest
    # scaled violation (0: only at a point that satisfies every row): SLSQP, with the cost, closes
    # the rest of the gap from there faster than a rows-only solver does.
    rows_handoff: float = 0.6
    # The rows phase's solvers, each from the start where the one before failed
    # (start_solver.ROWS_SOLVERS: "elastic", "interior", "ipopt").
    rows_solvers: tuple = ("elastic", "interior")
    workers: int | None = None  # processes of the solve and the verification (default: the CPU count)

    def __post_init__(self):
        for name, least in (("draws", 1), ("ipopt_nodes", 1), ("ipopt_iterations", 1), ("polish_nodes", 1),
                            ("polish_iterations", 1), ("feasibility_iterations", 0), ("cost_iterations", 0)):  # fmt: skip
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool):
                raise ValueError(f"`{name}` must be an integer, got {value!r}")
            if value < least:
                raise ValueError(f"`{name}` must be >= {least}, got {value}")
        if not isinstance(self.spread, int | float) or not self.spread > 0:
            raise ValueError(f"`spread` must be a number > 0, got {self.spread!r}")
        if not isinstance(self.polish_tol, int | float) or not 0 < self.polish_tol < 1:
            raise ValueError(f"`polish_tol` must be a number in (0, 1), got {self.polish_tol!r}")
        if not isinstance(self.rows_handoff, int | float) or not 0.0 <= self.rows_handoff <= 1.0:
            raise ValueError(f"`rows_handoff` must be in [0, 1], got {self.rows_handoff!r}")
        if self.workers is not None:
            if not isinstance(self.workers, int) or isinstance(self.workers, bool):
                raise ValueError(f"`workers` must be an integer or null, got {self.workers!r}")
            if self.workers < 1:
                raise ValueError(f"`workers` must be >= 1, got {self.workers}")
        from .start_solver import check_rows_solvers

        if isinstance(self.rows_solvers, str):
            raise ValueError(f"`rows_solvers` must be a list of names, got {self.rows_solvers!r}")
        object.__setattr__(self, "rows_solvers", check_rows_solvers(self.rows_solvers))


def load_settings(path, **overrides) -> SearchSettings:
    """The :class:`SearchSettings` of a JSON file (an object of SearchSettings fields; those left
    out keep their defaults), with `overrides` on top.

    Raises:
        ValueError: the file cannot be read, is not a JSON object, names an unknown field, or
            gives a field out of its range (the message names the field).
    """
    try:
        data = json.loads(Path(path).read_text())
    except OSError as err:
        raise ValueError(f"cannot read {path}: {err.strerror or err}") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is not valid JSON: {err}") from None
    if not isinstance(data, dict):
        raise ValueError(
            f"{path} must hold a JSON object of SearchSettings fields, got {type(data).__name__}"
        )
    fields = [f.name for f in dataclasses.fields(SearchSettings)]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(f"unknown field {unknown[0]!r}; the fields are {', '.join(fields)}")
    if isinstance(data.get("rows_solvers"), list):
        data["rows_solvers"] = tuple(data["rows_solvers"])
    return SearchSettings(**{**data, **overrides})


# The rows phase's tolerance (scaled rows, `ipopt_nodes` nodes); a rows-only solve stops at its
# first point this feasible (solvers/slsqp.py).
ROWS_TOL = 1e-8
# The verification's batches (verify's `chunk`): one compiled simulator for any number of gaits.
VERIFY_CHUNK = 64


# ---------------------------------------------------------------------------- stage 2
def problem_spec(space, kind, imposed: Margins, params, settings: SearchSettings, solver: str | None = None):
    """The :class:`.start_solver.ProblemSpec` of the per-start solve: the space, the cost, the
    imposed margins (:func:`.margins.tightened`) and the settings' node sets and limits; `solver`
    a per-start solver other than :class:`.start_solver.StartSolver` ("module:name")."""
    from .start_solver import ProblemSpec

    spec = ProblemSpec(
        space.degree, space.step_length if space.free_configuration else space.step_name, space.impact,
        kind, dataclasses.asdict(imposed), True, settings.ipopt_nodes, settings.polish_nodes, ROWS_TOL,
        settings.polish_tol, settings.ipopt_iterations, settings.polish_iterations, params,
        cost_iterations=settings.cost_iterations, handoff=settings.rows_handoff,
        rows_solvers=tuple(settings.rows_solvers),
    )  # fmt: skip
    if solver is not None:
        spec = dataclasses.replace(spec, solver=solver)
    if spec.space().describe() != space.describe():
        # A space the workers cannot rebuild from the spec: solved in this process (solve_starts).
        spec = dataclasses.replace(spec, space_object=space)
    return spec


def solve_all_starts(
    space, kind, margins, params, settings, keys, t0, checkpoint, resume, identity, timings, executor=None
):
    """Stages 1 and 2: the starts (:func:`.starts.search_starts`), while one process compiles
    the per-start solver ahead (:func:`.solve.compiles_ahead`), then every start solved, rows
    then cost (:func:`.solve.solve_starts`, the workers of `executor`, default this machine's
    processes).  Returns (one record per start,
    the failures: start, status, binding row and violation of every start not solved)."""
    from . import solve
    from .starts import search_starts

    imposed = tightened(margins)
    spec = problem_spec(space, kind, imposed, params, settings)
    log = progress(t0=t0)
    # A run resumed with every start done compiles no per-start solver.
    pending = solve.resumed_count(checkpoint, resume, identity) < len(keys)
    ahead_block = (
        solve.compiles_ahead(spec, settings.workers, log) if pending else contextlib.nullcontext(False)
    )
    with ahead_block as ahead:
        xs = search_starts(space, kind, imposed, params, settings, keys, t0, timings, log)
        if ahead:  # this process would wait: it compiles the verification meanwhile
            t1 = time.perf_counter()
            warm_verification(space, xs[:1], params, settings.polish_nodes)
            timings["verify_compile_s"] = time.perf_counter() - t1
        t1 = time.perf_counter()
    timings["compiles_wait_s"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    solved = solve.solve_starts(spec, xs, settings.workers, checkpoint, resume, identity, log, executor)
    timings["solve_s"] = time.perf_counter() - t1
    failures = [
        dict(start=i, status=f"failed in the {r['phase']} phase ({r['message']})", binding=r["binding"],
             feasibility=float(r["violation"]))
        for i, r in enumerate(solved) if not r["success"]
    ]  # fmt: skip
    return solved, failures


# ---------------------------------------------------------------------------- stage 3
def warm_verification(space, xs, params, nodes: int) -> None:
    """Compile stage 3's simulator into the persistent compilation cache (the verification of
    the first row of `xs`, physical parameters, padded to :data:`VERIFY_CHUNK` as the search's
    batches are), so that the verification's worker processes load it instead of each
    compiling it.  Run while this process would otherwise wait for the compiles ahead."""
    z = jax.vmap(space.from_physical)(jnp.asarray(np.atleast_2d(xs)[:1]))
    verify(space, z, params, nodes=nodes, chunk=VERIFY_CHUNK)


def verified_records(space, solved, margins, params, nodes, workers=1, executor=None) -> list[dict]:
    """The simulator of record on every start that satisfies its rows (on `workers` workers of
    `executor`, default this machine's processes),
    and the margins it measures: one record per such start (cost, flags, achieved margins,
    whether they meet `margins`, metrics, the verified gait)."""
    ok = [j for j, r in enumerate(solved) if r["success"]]
    if not ok:
        return []
    z_ok = jax.vmap(space.from_physical)(jnp.asarray(np.stack([solved[j]["x"] for j in ok])))
    met = verify(space, z_ok, params, nodes=nodes, chunk=VERIFY_CHUNK, workers=workers, executor=executor)
    records = []
    for jj, j in enumerate(ok):
        mj, gait = results.verified_fields(met, jj)
        ach = simulator_margins(met, jj, params, margins.joint_speed)
        good, why = confirmed(ach, margins, bool(met["realisable"][jj]))
        records.append(
            dict(
                start=int(j),
                solver_status="converged",
                cost=float(solved[j]["f"]),
                feasible=bool(met["feasible"][jj]),
                realisable=bool(met["realisable"][jj]),
                confirmed=good,
                rejected_by=why,
                binding=solved[j]["binding"],
                margins=ach,
                metrics=mj,
                gait=gait,
            )
        )
    return records


def verify_and_rank(
    space, solved, margins, params, nodes, workers=1, executor=None
) -> tuple[list[dict], list[dict]]:
    """Stage 3: the verified records of the solved starts (:func:`verified_records`) and the
    distinct confirmed ones by cost (:func:`..results.ranked`): (every record, the ranking).  A
    later ranking stage takes the ranking from here."""
    records = verified_records(space, solved, margins, params, nodes, workers, executor)
    return records, results.ranked((r for r in records if r["confirmed"]), key=lambda r: r["cost"])


# ---------------------------------------------------------------------------- stage 4
def record_name(space, record: dict) -> str:
    """The name of a ranked record's gait (and of its saved file)."""
    return f"{space.impact}_{space.step_name}_deg{space.degree}_realisable_{record['start']}"


def save_best(space, ranking, save_dir, save: int, metadata: dict) -> list[str]:
    """Stage 4: the first `save` records of `ranking` saved in `save_dir`, each with its metrics,
    achieved margins, start and, where a ranking stage measured it, its ``robustness`` block;
    returns the paths."""
    return results.save_records(
        space,
        ranking[:save],
        save_dir,
        lambda r: record_name(space, r),
        lambda r: dict(
            metadata,
            metrics=r["metrics"],
            margins=r["margins"],
            start=r["start"],
            **({"robustness": r["robustness"]} if "robustness" in r else {}),
        ),  # fmt: skip
    )


def constrained_design(
    space: DesignSpace,
    kind="energy",
    margins: Margins | None = None,
    starts: int = 64,
    seed: int = 0,
    settings: SearchSettings | None = None,
    params: RobotParams | None = None,
    save_dir=None,
    save: int = 1,
    checkpoint=None,
    resume: bool = False,
    command: str | None = None,
    rerank=None,
    executor=None,
) -> dict:
    """The constrained search (module docstring), all stages, the per-start solve and the
    verification on the workers of `executor` (:mod:`..executor`; default this machine's
    processes; the checkpoint, here, is the same whichever runs them); `rerank`, a function of the
    ranking (the distinct confirmed records by cost) returning it reordered (e.g. by robustness,
    :func:`semiquad_jax.ranking.rank_by_robustness`), runs between the verification and the
    saving.  Returns a JSON-able dict with
    ``counts`` (starts, solver_converged, polished, polish_converged, feasible, realisable — the
    simulator-confirmed gaits with the requested margins, distinct —), ``timings``, ``results``
    (the distinct confirmed gaits by cost, each with metrics and ``margins``), ``failures``
    (status and binding row of every start that the solver did not solve), ``saved``.

    Raises:
        ValueError: `starts` < 1 or `save` < 0.
        CheckpointError: `resume` with a checkpoint of another run.
    """
    if int(starts) < 1:
        raise ValueError(f"`starts` must be >= 1, got {starts}")
    if int(save) < 0:
        raise ValueError(f"`save` must be >= 0, got {save}")
    settings = SearchSettings() if settings is None else settings
    margins = Margins() if margins is None else margins
    params = RobotParams() if params is None else params
    executor = LocalExecutor() if executor is None else executor
    t0 = time.perf_counter()
    log = progress(t0=t0)
    timings = {}
    keys = jax.random.split(jax.random.PRNGKey(seed), int(starts))
    identity = json.dumps(
        dict(space=space.describe(), kind=str(kind), margins=dataclasses.asdict(margins), seed=seed, starts=int(starts),
             settings=dataclasses.asdict(settings)), sort_keys=True, default=str,
    )  # fmt: skip
    solved, failures = solve_all_starts(
        space, kind, margins, params, settings, keys, t0, checkpoint, resume, identity, timings, executor
    )
    n_ok = sum(r["success"] for r in solved)
    log(f"solved: {n_ok} of {len(solved)} satisfy every row to {settings.polish_tol:g}")

    t3 = time.perf_counter()
    records, ranking = verify_and_rank(
        space, solved, margins, params, settings.polish_nodes, executor.count(settings.workers), executor
    )
    timings["verify_s"] = time.perf_counter() - t3
    if rerank is not None:
        t4 = time.perf_counter()
        ranking = rerank(ranking)
        timings["rank_s"] = time.perf_counter() - t4
    solver = f"IPOPT from screened random starts ({settings.draws} draws a start)"
    metadata = dict(
        space=space.describe(),
        objective=str(kind),
        seed=seed,
        margins_requested=dataclasses.asdict(margins),
        command=command,
        verified_with="simulate_reduced rtol=atol=1e-12",
        solver=solver,
    )
    saved = save_best(space, ranking, save_dir, save, metadata)
    timings["total_s"] = time.perf_counter() - t0
    counts = dict(
        starts=int(starts),
        solver_converged=n_ok,
        polished=len(solved),
        polish_converged=n_ok,
        feasible=sum(r["feasible"] for r in records),
        realisable=len(ranking),
        realisable_with_duplicates=sum(r["confirmed"] for r in records),
    )
    log(
        f"verified {len(records)}: feasible {counts['feasible']}, realisable with the margins "
        f"{counts['realisable']} distinct"
    )
    return dict(
        space=space.describe(),
        objective=kind if isinstance(kind, str | dict) else str(kind),
        seed=seed,
        margins=dataclasses.asdict(margins),
        margins_imposed=dataclasses.asdict(tightened(margins)),
        settings=dataclasses.asdict(settings),
        solver=solver,
        devices=[str(d) for d in jax.devices()],
        executor=executor.name,
        counts=counts,
        timings=timings,
        results=ranking,
        rejected=[
            dict(start=r["start"], rejected_by=r["rejected_by"], margins=r["margins"])
            for r in records
            if not r["confirmed"]
        ],
        failures=failures,
        saved=saved,
        command=command,
    )
