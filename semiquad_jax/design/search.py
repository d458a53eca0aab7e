"""The constrained gait search, in stages with one job each (docs/model.md §12).

Method ``"ipopt"`` (the default, :func:`_solve_ipopt`):

1. **starts** (:func:`screened_starts`): each start the best of ``draws`` random draws of the
   space, by its largest scaled row violation (batched on the fast path), then, if asked
   (``feasibility_iterations``, default none), batched Levenberg–Marquardt steps on the rows
   from each (:mod:`.feasibility`, all starts at once);
2. **solve** (:class:`.pool.StartSolver` on every start, in worker processes, a checkpoint line
   per start): the rows alone on ``ipopt_nodes`` nodes (the elastic method of :mod:`.elastic`,
   then the dense interior point of :mod:`.interior` from the same start where it fails;
   ``rows_solvers``), SLSQP on rows and cost there for a few iterations, then SLSQP to the
   nearest point that satisfies the rows on ``polish_nodes``.

Method ``"al"`` (:func:`_solve_al`):

1. **starts** (:func:`warm_starts`): K random starts of the space without the closing-impact
   rule (:func:`relaxed_space`); a few Adam steps on the penalty objective
   (:func:`.objective.make_objective`, the closing invariance a penalty) bring them near the
   feasible set, where the exact rows have sensible values;
2. **constrained solve** (:func:`constrained_solve`): the batched PHR augmented Lagrangian
   (:mod:`.alsolver`) on the rows of :func:`.constraints.make_constraints` in that space, the
   closing invariance as 4 equality rows (a solution maps exactly into the space with the rule,
   :func:`.warmstart.to_space`, where the polish runs), all starts at once
   under jit(vmap), sharded over the JAX devices, with a checkpoint after every outer iteration
   and progress on stderr;
3. **polish** (:class:`.polish.IpoptPolisher`, or SLSQP): IPOPT with exact Jacobians on the best K members.

Then, for both:

4. **verify** (:func:`_verify_records`): the simulator of record (:func:`.verify.verify`, rtol
   1e-12) and the margins it measures (:func:`confirmed`);
5. **rank and save** (:func:`rank_and_save`): distinct confirmed gaits by cost, each saved with
   its achieved margins.

:func:`constrained_design` runs them in order and returns a JSON-able result.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .. import metrics
from ..gait import Gait, save_gait
from ..params import RobotParams
from .alsolver import ALSettings, ALSolver, ALState, ALStatus, largest_violation
from .batch import _adam_runner, _batch_sharding, _pad_batch
from .constraints import Margins, make_constraints
from .objective import ObjectiveWeights, make_objective
from .polish import IpoptPolisher, SlsqpPolisher
from .space import DesignSpace
from .verify import verify
from .warmstart import to_space

__all__ = [
    "SearchSettings",
    "constrained_design",
    "warm_starts",
    "constrained_solve",
    "confirmed",
    "simulator_margins",
    "penalty_weights",
]

# Margins are imposed a little tighter than requested: the rows are sampled on Chebyshev nodes,
# the verification on the simulator's dense grid.
SAMPLING_ALLOWANCE = dict(lift_off=5e-4, friction=0.01, normal_force=1.0, torque=0.005)


@dataclasses.dataclass(frozen=True)
class SearchSettings:
    """Settings of :func:`constrained_design`."""

    warm_steps: int = 150  # Adam steps on the penalty objective (0: start the solver from the random starts)
    learning_rate: float = 0.03
    chunk: int = 25
    nodes: int = 13  # Chebyshev nodes per phase in the batched solve
    polish_nodes: int = 33  # in the polish (and the fast-path part of the verification)
    polish: int = 32  # how many members are polished (the most promising, feasibility <= polish_from)
    polish_from: float = 1.0  # largest scaled violation after the AL that is still polished
    polish_iterations: int = 200
    polish_tol: float = 1e-9
    polisher: str = "ipopt"  # or "slsqp"
    al: ALSettings = dataclasses.field(default_factory=ALSettings)
    # method "ipopt" (default): screened random starts, each solved by IPOPT in worker processes;
    # "al": Adam warm start, the batched augmented Lagrangian, IPOPT polish of the best `polish`.
    method: str = "ipopt"
    draws: int = 64  # random draws per start, the best (smallest largest violation) kept
    spread: float = 0.1  # std [rad] of the random starts' interior control points
    ipopt_nodes: int = 17  # Chebyshev nodes per phase of the screening and the rows-only phase
    ipopt_iterations: int = 200  # per phase
    # Batched Levenberg–Marquardt steps on the screened starts before the per-start solve (0:
    # none).  They had brought IPOPT and the interior point through from more starts; the elastic
    # method gets through from the screened starts themselves.  The 1024-start must-show search,
    # the same hour: 10 steps 544.7 s (the steps 69.2 s with their compile; 893 satisfy every
    # row, 773 realisable, best cost 1.0001), none 459.7 s (852, 749, 1.0077).
    feasibility_iterations: int = 0
    # SLSQP iterations on rows and cost after the rows phase (0: none, the rows' solution
    # projected).  Fewer are cheaper per start but the search no faster where it counts: on the
    # 64 screened starts of seed 0 (one process) the cost and projection phases took 14.3 s with
    # 15 against 31.5 s with 30, the same 43 starts reaching every row; the 256-start must-show
    # search, back to back, 252 s against 282 s (solve 197 against 204 s, within the machine's
    # noise), 141 realisable against 135, but its best cost 1.271 against 1.010.
    cost_iterations: int = 30
    # The rows phase hands its point on to the cost phase at its first iterate within this largest
    # scaled violation (0: only at a point that satisfies every row).  SLSQP, with the cost, closes
    # the rest of the gap from there faster than IPOPT's barrier does.  Calibrated on 96 screened
    # starts of seed 1 (the must-show search, one process a setting, side by side): 0.3 brought 68
    # starts through the projection in 98.0 s, 0 (every row first) 64 in 119.2 s; on the 64 of seed 0,
    # 47 in 71.8 s against 43 in 68.0 s; 0.1: 44 in 65.6 s; 1.0: 47 in 111.8 s (projections from
    # there failed and ran to their limits).  Once the SLSQP phases ran in scaled variables
    # (polish.py), 0.6 did better (side by side again): 49 of the 64 of seed 0 in 53.9 s against
    # 47 in 56.3 s with 0.3; 94 of 128 screened starts of seed 3 in 97.2 s against 92 in 98.6 s;
    # 1.0 there 94 in 61.8 s against 94 in 55.2 s with 0.6.
    rows_handoff: float = 0.6
    # The rows phase's solvers, each from the start where the one before failed (pool.ROWS_SOLVERS:
    # "elastic" (elastic.py), "interior" (interior.py), "ipopt").  On 96 screened starts (seed 0,
    # one process each) the elastic method alone reached the rows from 80, with the interior point
    # after it from 85 (IPOPT after both: none more); the interior point then IPOPT from 80 in
    # ~52 s, IPOPT alone from 72 in 63.4 s.
    rows_solvers: tuple = ("elastic", "interior")
    workers: int | None = None  # processes (default: the CPU count)

    def __post_init__(self):
        if self.method not in ("ipopt", "al"):
            raise ValueError(f"`method` must be 'ipopt' or 'al', got {self.method!r}")
        if self.draws < 1:
            raise ValueError(f"`draws` must be >= 1, got {self.draws}")
        if self.feasibility_iterations < 0:
            raise ValueError(f"`feasibility_iterations` must be >= 0, got {self.feasibility_iterations}")
        if self.cost_iterations < 0:
            raise ValueError(f"`cost_iterations` must be >= 0, got {self.cost_iterations}")
        if not 0.0 <= self.rows_handoff <= 1.0:
            raise ValueError(f"`rows_handoff` must be in [0, 1], got {self.rows_handoff}")
        if self.workers is not None and self.workers < 1:
            raise ValueError(f"`workers` must be >= 1, got {self.workers}")
        from .pool import check_rows_solvers

        object.__setattr__(self, "rows_solvers", check_rows_solvers(self.rows_solvers))


def penalty_weights(margins: Margins) -> ObjectiveWeights:
    """Weights of the penalty objective with the margins of `margins` (the warm start)."""
    mg = float(np.sum(RobotParams().mass)) * RobotParams().gravity
    mu = float(RobotParams().friction)
    return ObjectiveWeights(
        torque_margin=margins.torque,
        clearance_margin=margins.clearance,
        joint_margin=margins.joint_height,
        normal_margin=margins.normal_force / mg,
        friction_margin=margins.friction / mu,
        trailing_margin=max(margins.lift_off, 1e-4),
        trailing_velocity=1e6,
    )


def _log(t0, message):
    print(f"[design {time.perf_counter() - t0:7.1f} s] {message}", file=sys.stderr, flush=True)


def tightened(margins: Margins) -> Margins:
    """`margins` plus :data:`SAMPLING_ALLOWANCE` (the margins the solver imposes)."""
    return dataclasses.replace(margins, **{k: getattr(margins, k) + v for k, v in SAMPLING_ALLOWANCE.items()})


# The rows phase's tolerance (scaled rows, 17 nodes); a rows-only solve stops at its first point
# this feasible (polish.py).  Looser did not pay: with 1e-6 (16 % of IPOPT's iterations on the 70
# starts of seed 1 that reached the rows came after their first point below it) the 256-start
# must-show search took 216 s and confirmed 141; with 1e-8, before the early stop, 190 s and 137
# (one run each, ±20 % between repeats on this machine).
ROWS_TOL = 1e-8


# ---------------------------------------------------------------------------- stage 1
def relaxed_space(space: DesignSpace) -> DesignSpace:
    """The space without the closing-impact rule (P1's second column free), or `space` itself
    when it has none: the constrained solve runs there with the invariance as 4 equality rows."""
    if not space.hzd_closing:
        return space
    step = space.step_length if space.free_configuration else space.step_name
    return DesignSpace(
        space.degree, step, space.impact, space.rules.hzd_invariance, space.rules.c1_at_stop, False
    )


def warm_starts(space, keys, kind, margins, params, settings: SearchSettings, t0) -> jax.Array:
    """Random starts of :func:`relaxed_space`, with `warm_steps` Adam steps on the penalty
    objective there (the closing invariance a penalty of weight 10); z of the relaxed space."""
    relaxed = relaxed_space(space)
    z = jax.vmap(relaxed.random_start)(keys)
    if settings.warm_steps <= 0:
        return z
    weights = dataclasses.replace(penalty_weights(margins), invariance=10.0 if relaxed is not space else 0.0)
    chunk = max(1, min(settings.chunk, settings.warm_steps))
    loss_fn, _ = make_objective(relaxed, kind, True, params, weights, settings.polish_nodes)
    opt, run = _adam_runner(loss_fn, settings.learning_rate, chunk)
    state = jax.vmap(opt.init)(z)
    best_z, best_loss = z, jnp.full((z.shape[0],), jnp.inf, dtype=z.dtype)
    for i in range(-(-settings.warm_steps // chunk)):
        z, state, best_z, best_loss = jax.block_until_ready(run(z, state, best_z, best_loss))
        _log(
            t0,
            f"warm start adam {(i + 1) * chunk}/{settings.warm_steps}: median loss {np.median(best_loss):.4g}",
        )
    return best_z


def screened_starts(space, problem, keys, draws: int, spread: float = 0.1, chunk: int = 256):
    """Stage 1 of the IPOPT method: start i is the best of `draws` random draws of `space`
    (:meth:`~.space.DesignSpace.random_start`, keys ``fold_in(keys[i], j)``), the one whose
    largest scaled row violation of `problem` is smallest.  A draw whose ankle dynamics is
    singular somewhere (α crosses zero) has rows of 1e3 and more and leads IPOPT nowhere; the
    screen keeps the draws near a well-posed gait.  Returns (x (K, n) physical, score (K,))."""
    from .fast import chunked_vmap

    def score(key):
        x = space.to_physical(space.random_start(key, spread))
        _, h, g = problem.rows(x)
        worst = largest_violation(h, g)
        return x, jnp.where(jnp.isfinite(worst), worst, jnp.inf)

    k = keys.shape[0]
    sub = jax.vmap(lambda key: jax.vmap(lambda j: jax.random.fold_in(key, j))(jnp.arange(draws)))(keys)
    xs, sc = jax.jit(chunked_vmap(score, chunk))(sub.reshape(k * draws, *keys.shape[1:]))
    xs = np.asarray(xs).reshape(k, draws, -1)
    sc = np.asarray(sc).reshape(k, draws)
    best = np.argmin(sc, axis=1)
    return xs[np.arange(k), best], sc[np.arange(k), best]


# ---------------------------------------------------------------------------- stage 2
def _solver_fun(problem):
    """z (the space's parameters) → (f, h, g) of `problem`, rows flat."""
    space = problem.space
    return lambda z: problem.rows(space.to_physical(z))


def _save_state(path: Path, state: ALState, identity: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    with os.fdopen(fd, "wb") as f:
        np.savez(f, identity=np.array(identity), **{k: np.asarray(v) for k, v in state._asdict().items()})
    os.replace(tmp, path)


def _load_state(path: Path, identity: str) -> ALState | None:
    from .multistart import CheckpointError

    try:
        with np.load(path, allow_pickle=False) as data:
            if str(data["identity"]) != identity:
                raise CheckpointError(f"checkpoint {path} belongs to another run (identity differs)")
            return ALState(**{k: jnp.asarray(data[k]) for k in ALState._fields})
    except CheckpointError:
        raise
    except (OSError, KeyError, ValueError) as err:
        raise CheckpointError(f"cannot read checkpoint {path}: {err}") from None


def constrained_solve(
    problem, z0, settings: ALSettings, t0, checkpoint=None, resume=False, identity=""
) -> ALState:
    """The batched AL solve of every start (stage 2), sharded over the devices when there are
    several; checkpointed after every outer iteration, progress on stderr."""
    solver = ALSolver(_solver_fun(problem), settings)
    init, step = solver.batched()
    k = z0.shape[0]
    state = None
    if resume and checkpoint is not None and Path(checkpoint).exists():
        state = _load_state(Path(checkpoint), identity)
        _log(
            t0,
            f"resumed the constrained solve from {checkpoint} at outer iteration {int(np.max(state.outer))}",
        )
    if state is None:
        state = init(z0)
    devices = jax.devices()
    sharding = _batch_sharding(devices)
    if sharding is not None:
        padded = -(-k // len(devices)) * len(devices)
        state = jax.device_put(_pad_batch(state, padded), sharding)
    while True:
        status = np.asarray(state.status)[:k]
        if np.all(status != ALStatus.RUNNING):
            break
        state = jax.block_until_ready(step(state))
        status = np.asarray(state.status)[:k]
        feas = np.asarray(state.feasibility)[:k]
        _log(
            t0,
            f"constrained solve outer {int(np.max(np.asarray(state.outer)[:k]))}/{settings.outer_iterations}: "
            f"converged {int(np.sum(status == ALStatus.CONVERGED))}, running {int(np.sum(status == 0))}, "
            f"feasibility ≤ 1e-4: {int(np.sum(feas <= 1e-4))}, median {np.median(feas):.3g}",
        )
        if checkpoint is not None:
            _save_state(
                Path(checkpoint), jax.tree_util.tree_map(lambda v: np.asarray(v)[:k], state), identity
            )
    return jax.tree_util.tree_map(lambda v: jnp.asarray(np.asarray(v)[:k]), state)


# ---------------------------------------------------------------------------- stage 4
def simulator_margins(met: dict, j: int, params: RobotParams | None = None) -> dict | None:
    """The margins the simulator of record measures for member j of :func:`.verify.verify`:
    :func:`.metrics.margins_from_metrics` as ``semiquad simulate --json`` reports them
    (:func:`.metrics.margins_to_json`: positive = inside, in the units of the margin flags;
    None for a failed cycle, and for a ratio without a positive normal impulse)."""
    member = {k: np.asarray(met[k][j]) for k in met}
    ok = int(member["status"]) == 0
    return metrics.margins_to_json(metrics.margins_from_metrics(member, params), ok) if ok else None


MARGIN_KEYS = metrics.MARGIN_KEYS  # one list of margin names, the simulator's
# The requested margin (a field of Margins) that each achieved margin must reach. `clearance` is
# left out: its row bounds h/(1 − w²) at the fast path's nodes, another quantity than the
# simulator's swing clearance.
CONFIRMED_BY = dict(
    lift_off="lift_off",
    friction_stance="friction",
    friction_impact="friction",
    normal_force="normal_force",
    torque="torque",
    joint_height="joint_height",
)
# Slack of the joint-height check: its row has no sampling allowance, the polish meets it to 1e-9.
JOINT_HEIGHT_SLACK = 1e-9


def confirmed(achieved: dict | None, margins: Margins, realisable_flag: bool) -> tuple[bool, str]:
    """Whether simulator margins (:func:`simulator_margins`) meet the requested ones: each
    achieved margin ≥ the requested one of :data:`CONFIRMED_BY` (joint height within
    :data:`JOINT_HEIGHT_SLACK`); (ok, the first one that fails or '')."""
    if not realisable_flag or achieved is None:
        return False, "not realisable in the simulator"
    for name, field in CONFIRMED_BY.items():
        need = getattr(margins, field) - (JOINT_HEIGHT_SLACK if name == "joint_height" else 0.0)
        if achieved[name] is None or not achieved[name] >= need:
            return False, name
    return True, ""


# ---------------------------------------------------------------------------- stages 3–5
def _order(state: ALState) -> np.ndarray:
    """Members by promise: converged first, then by feasibility, then by cost."""
    status = np.asarray(state.status)
    feas = np.asarray(state.feasibility)
    f = np.asarray(state.f)
    key = np.lexsort(
        (
            np.where(np.isfinite(f), f, np.inf),
            np.where(np.isfinite(feas), feas, np.inf),
            status != ALStatus.CONVERGED,
        )
    )
    return key


def rank_and_save(space, records, save_dir, save: int, metadata: dict) -> tuple[list, list]:
    """Distinct confirmed gaits by cost (two are the same gait when cost and T_tot agree to 1e-6),
    the best `save` of them written to `save_dir`; returns (distinct records, saved paths)."""
    good = sorted((r for r in records if r["confirmed"]), key=lambda r: r["cost"])
    distinct = []
    for r in good:
        t = r["metrics"]["T_tot"]
        if not any(
            abs(r["cost"] - u["cost"]) <= 1e-6 * max(1.0, abs(u["cost"]))
            and abs(t - u["metrics"]["T_tot"]) <= 1e-6 * max(1.0, t)
            for u in distinct
        ):
            distinct.append(r)
    saved = []
    if save_dir is not None:
        Path(save_dir).mkdir(parents=True, exist_ok=True)
        for r in distinct[:save]:
            name = f"{space.impact}_{space.step_name}_deg{space.degree}_realisable_{r['start']}"
            path = Path(save_dir) / f"{name}.json"
            g = r["gait"]
            gait = Gait(
                jnp.asarray(g["points"]), g["thetadot0"], g["theta_e1"], g["theta_e3"], space.rules, name
            )
            save_gait(
                gait,
                path,
                metadata=dict(metadata, metrics=r["metrics"], margins=r["margins"], start=r["start"]),
            )
            saved.append(str(path))
    return distinct, saved


def _solve_al(space, kind, margins, params, settings, keys, t0, checkpoint, resume, identity, timings):
    """Stages 1–3 of the AL method: Adam warm start, batched AL, IPOPT/SLSQP polish of the most
    promising members.  Returns (polish records, their start indices, solver status names of
    every start, failures, solver_converged)."""
    starts = keys.shape[0]
    z = warm_starts(space, keys, kind, margins, params, settings, t0)
    timings["warm_start_s"] = time.perf_counter() - t0
    imposed = tightened(margins)
    relaxed = relaxed_space(space)
    problem = make_constraints(
        relaxed, kind, True, imposed, params, settings.nodes, invariance=relaxed is not space
    )
    t1 = time.perf_counter()
    state = constrained_solve(problem, z, settings.al, t0, checkpoint, resume, identity)
    timings["constrained_solve_s"] = time.perf_counter() - t1
    names = problem.h_names + problem.g_names
    status = np.asarray(state.status)
    t2 = time.perf_counter()
    order = _order(state)[: min(settings.polish, starts)]
    order = order[np.asarray(state.feasibility)[order] <= settings.polish_from]
    fine = make_constraints(space, kind, True, imposed, params, settings.polish_nodes)
    if settings.polisher not in ("ipopt", "slsqp"):
        raise ValueError(f"`settings.polisher` must be 'ipopt' or 'slsqp', got {settings.polisher!r}")
    cls = IpoptPolisher if settings.polisher == "ipopt" else SlsqpPolisher
    polisher = cls(fine, settings.polish_tol, settings.polish_iterations)
    x_al = np.asarray(jax.vmap(space.to_physical)(to_space(relaxed, space, state.z)))
    pol = []
    for n_done, i in enumerate(order):
        pol.append(polisher.run(x_al[i]))
        if (n_done + 1) % 16 == 0:
            _log(t0, f"polished {n_done + 1}/{len(order)}: converged {sum(p['success'] for p in pol)}")
    timings["polish_s"] = time.perf_counter() - t2
    status_names = [ALStatus(int(v)).name.lower() for v in status]
    failures = [
        dict(start=int(i), status=status_names[i], binding=names[int(state.binding[i])],
             feasibility=float(state.feasibility[i]))
        for i in range(starts) if status[i] != ALStatus.CONVERGED
    ]  # fmt: skip
    return pol, [int(i) for i in order], status_names, failures, int(np.sum(status == ALStatus.CONVERGED))


def _feasibility_phase(problem, xs, iterations: int):
    """:func:`.feasibility.batched_feasibility` on the screened starts: IPOPT then reaches the
    rows from more of them (see that module)."""
    from .feasibility import FeasibilitySettings, batched_feasibility

    # On one device: split across two host devices (`devices` of chunked_vmap, shard_map) this
    # solve hung in its first call (jax 0.10.2).
    x, viol, _ = batched_feasibility(problem, xs, FeasibilitySettings(iterations=iterations))
    return x, viol


def problem_spec(space, kind, imposed: Margins, params, settings: SearchSettings, solver: str | None = None):
    """The :class:`.pool.ProblemSpec` of the IPOPT method's per-start solve: the space, the cost,
    the imposed margins (:func:`tightened`) and the settings' node sets and limits; `solver` a
    per-start solver other than :class:`.pool.StartSolver` ("module:name")."""
    from .pool import ProblemSpec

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


def _ipopt_starts(space, kind, imposed, params, settings, keys, t0, timings):
    """Stage 1 of the IPOPT method: screened random starts (:func:`screened_starts`), then a few
    batched Levenberg–Marquardt steps on all of them (:func:`_feasibility_phase`); physical x."""
    coarse = make_constraints(space, kind, True, imposed, params, settings.ipopt_nodes)
    xs, score = screened_starts(space, coarse, keys, settings.draws, settings.spread)
    timings["screen_s"] = time.perf_counter() - t0
    _log(
        t0,
        f"screened {settings.draws} draws a start: median largest violation of the kept draws "
        f"{np.median(score):.3g}",
    )
    if settings.feasibility_iterations > 0:
        xs, score = _feasibility_phase(coarse, xs, settings.feasibility_iterations)
        timings["feasibility_s"] = time.perf_counter() - t0 - timings["screen_s"]
        _log(
            t0,
            f"{settings.feasibility_iterations} batched Levenberg–Marquardt steps on every start: median "
            f"largest violation {np.median(score):.3g}",
        )
    return xs


def _solve_ipopt(space, kind, margins, params, settings, keys, t0, checkpoint, resume, identity, timings):
    """Stages 1–3 of the IPOPT method: the starts (:func:`_ipopt_starts`), while one process
    compiles the per-start solver ahead (:func:`.pool.compiles_ahead`), then every start solved,
    rows then cost (:func:`.pool.solve_starts`, worker processes).  Returns what
    :func:`_solve_al` does."""
    from .pool import compiles_ahead, resumed_count, solve_starts

    imposed = tightened(margins)
    spec = problem_spec(space, kind, imposed, params, settings)
    log = lambda m: _log(t0, m)  # noqa: E731
    # A run resumed with every start done compiles no per-start solver.
    pending = resumed_count(checkpoint, resume, identity) < len(keys)
    ahead_block = compiles_ahead(spec, settings.workers, log) if pending else contextlib.nullcontext(False)
    with ahead_block as ahead:
        xs = _ipopt_starts(space, kind, imposed, params, settings, keys, t0, timings)
        if ahead:  # this process would wait: it compiles the verification meanwhile
            t1 = time.perf_counter()
            warm_verification(space, xs[:1], params, settings.polish_nodes)
            timings["verify_compile_s"] = time.perf_counter() - t1
        t1 = time.perf_counter()
    timings["compiles_wait_s"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    pol = solve_starts(spec, xs, settings.workers, checkpoint, resume, identity, log)
    timings["solve_s"] = time.perf_counter() - t1
    status_names = ["converged" if r["success"] else "failed" for r in pol]
    failures = [
        dict(start=i, status=f"failed in the {r['phase']} phase ({r['message']})", binding=r["binding"],
             feasibility=float(r["violation"]))
        for i, r in enumerate(pol) if not r["success"]
    ]  # fmt: skip
    return pol, list(range(len(pol))), status_names, failures, sum(r["success"] for r in pol)


# The verification's batches (verify's `chunk`): one compiled simulator for any number of gaits.
# On the 663 gaits of the 1024-start must-show search (one core): 25.7 s in batches of 64; all at
# once, padded to 768, it took 84 s with three secant steps (41.7 s in batches of 64).
VERIFY_CHUNK = 64


def warm_verification(space, xs, params, nodes: int) -> None:
    """Compile stage 4's simulator into the persistent compilation cache (the verification of
    the first row of `xs`, physical parameters, padded to :data:`VERIFY_CHUNK` as the search's
    batches are), so that the verification's worker processes load it instead of each
    compiling it.  Run while this process would otherwise wait for the compiles ahead; on the
    1024-start must-show search without the feasibility phase that wait was 37.8 s (e21)."""
    z = jax.vmap(space.from_physical)(jnp.asarray(np.atleast_2d(xs)[:1]))
    verify(space, z, params, nodes=nodes, chunk=VERIFY_CHUNK)


def _verify_records(space, pol, order, status_names, margins, params, nodes, workers=1) -> list[dict]:
    """Stage 4: the simulator of record on every polished start that satisfies its rows (in
    `workers` processes), and the margins it measures (:func:`confirmed`)."""
    ok = [j for j, r in enumerate(pol) if r["success"]]
    if not ok:
        return []
    z_ok = jax.vmap(space.from_physical)(jnp.asarray(np.stack([pol[j]["x"] for j in ok])))
    met = verify(space, z_ok, params, nodes=nodes, chunk=VERIFY_CHUNK, workers=workers)
    skip = ("points", "thetadot0", "theta_e1", "theta_e3", "secant_steps_used")
    records = []
    for jj, j in enumerate(ok):
        mj = metrics.metrics_to_json({k: met[k][jj] for k in met if k not in skip})
        ach = simulator_margins(met, jj, params)
        good, why = confirmed(ach, margins, bool(met["realisable"][jj]))
        records.append(
            dict(
                start=int(order[j]),
                solver_status=status_names[order[j]],
                cost=float(pol[j]["f"]),
                feasible=bool(met["feasible"][jj]),
                realisable=bool(met["realisable"][jj]),
                confirmed=good,
                rejected_by=why,
                binding=pol[j]["binding"],
                margins=ach,
                metrics=mj,
                gait=dict(
                    points=np.asarray(met["points"][jj]).tolist(),
                    thetadot0=float(met["thetadot0"][jj]),
                    theta_e1=float(met["theta_e1"][jj]),
                    theta_e3=float(met["theta_e3"][jj]),
                ),
            )
        )
    return records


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
) -> dict:
    """The constrained search (module docstring), all stages; returns a JSON-able dict with
    ``counts`` (starts, solver_converged, polished, polish_converged, feasible, realisable — the
    simulator-confirmed gaits with the requested margins, distinct —), ``timings``, ``results``
    (the distinct confirmed gaits by cost, each with metrics and ``margins``), ``failures``
    (status and binding row of every start that the solver did not converge), ``saved``.

    Raises:
        ValueError: `starts` < 1 or `save` < 0.
    """
    if int(starts) < 1:
        raise ValueError(f"`starts` must be >= 1, got {starts}")
    if int(save) < 0:
        raise ValueError(f"`save` must be >= 0, got {save}")
    settings = SearchSettings() if settings is None else settings
    margins = Margins() if margins is None else margins
    params = RobotParams() if params is None else params
    t0 = time.perf_counter()
    timings = {}
    keys = jax.random.split(jax.random.PRNGKey(seed), int(starts))
    identity = json.dumps(
        dict(space=space.describe(), kind=str(kind), margins=dataclasses.asdict(margins), seed=seed, starts=int(starts),
             settings=dataclasses.asdict(settings)), sort_keys=True, default=str,
    )  # fmt: skip
    solve = _solve_ipopt if settings.method == "ipopt" else _solve_al
    pol, order, status_names, failures, converged = solve(
        space, kind, margins, params, settings, keys, t0, checkpoint, resume, identity, timings
    )
    n_ok = sum(r["success"] for r in pol)
    _log(t0, f"solved: {n_ok} of {len(pol)} satisfy every row to {settings.polish_tol:g}")

    t3 = time.perf_counter()
    from .pool import worker_count

    workers = worker_count(settings.workers)
    records = _verify_records(
        space, pol, order, status_names, margins, params, settings.polish_nodes, workers
    )
    timings["verify_s"] = time.perf_counter() - t3
    solver = (
        f"IPOPT from screened random starts ({settings.draws} draws a start)"
        if settings.method == "ipopt"
        else f"PHR augmented Lagrangian (batched) + {settings.polisher} polish"
    )
    metadata = dict(
        space=space.describe(),
        objective=str(kind),
        seed=seed,
        margins_requested=dataclasses.asdict(margins),
        command=command,
        verified_with="simulate_reduced rtol=atol=1e-12",
        solver=solver,
    )
    distinct, saved = rank_and_save(space, records, save_dir, save, metadata)
    timings["total_s"] = time.perf_counter() - t0
    counts = dict(
        starts=int(starts),
        solver_converged=int(converged),
        polished=len(order),
        polish_converged=n_ok,
        feasible=sum(r["feasible"] for r in records),
        realisable=len(distinct),
        realisable_with_duplicates=sum(r["confirmed"] for r in records),
    )
    _log(
        t0,
        f"verified {len(records)}: feasible {counts['feasible']}, realisable with the margins {counts['realisable']} distinct",
    )
    return dict(
        space=space.describe(),
        objective=kind if isinstance(kind, str | dict) else str(kind),
        seed=seed,
        margins=dataclasses.asdict(margins),
        margins_imposed=dataclasses.asdict(tightened(margins)),
        settings=dataclasses.asdict(settings),
        method=settings.method,
        solver=solver,
        devices=[str(d) for d in jax.devices()],
        counts=counts,
        timings=timings,
        results=distinct,
        rejected=[
            dict(start=r["start"], rejected_by=r["rejected_by"], margins=r["margins"])
            for r in records
            if not r["confirmed"]
        ],
        failures=failures,
        saved=saved,
        command=command,
    )
