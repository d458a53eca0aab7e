"""Batched multi-start gait design on the θ-domain fast path, verified by the simulator of record.

Pipeline of :func:`design`:

1. K random starts ``space.random_start`` (vmap over keys); in a space with the closing-impact
   rule they are first optimised with the rule relaxed into a penalty
   (:func:`.warmstart.closing_warm_start`, ``closing_warmup`` steps, not checkpointed);
   otherwise optionally screen·K drawn and the K
   with the lowest loss kept.
2. Adam (optax) on the smooth fast-path objective (:func:`..problem.objective.make_objective`), all starts
   at once under jit(vmap), in chunks of `chunk` steps; the best iterate of every member is kept.
   Non-finite losses / gradients are replaced (loss → large, gradient → 0).  Optionally L-BFGS.
   (:func:`.adam.optimise`)
3. Polish of the `polish` best members (:func:`.polish.polish_periodicity`): damped
   minimum-norm Gauss–Newton on the fast path's equality residuals, until ‖r‖∞ < `polish_tol`.
4. Verification with the simulator of record: the gait (effective points, derived θ̇0, θ*₁, θ*₃)
   is run by ``simulate_reduced`` at rtol = atol = 1e-12 and scored by
   :func:`~semiquad_jax.metrics.gait_metrics`; a member whose simulator residual is small but
   above the feasibility tolerance gets up to 3 secant steps on θ̇0 of the simulator residual.
   `feasible` and `realisable` come from the simulator.
5. Ranking (realisable, feasible, then cost) without duplicates (:func:`..results.ranked`), a
   JSON-able result dict; optionally the best gaits are saved (:func:`..results.save_records`).

Several devices: with more than one JAX device (``len(jax.devices()) > 1``) the batch of starts
of steps 2 (z, the Adam state, the best iterate and its loss, and the L-BFGS batch) is sharded
over all devices along its leading axis (a one-axis ``Mesh`` named ``"batch"``,
``NamedSharding(mesh, PartitionSpec("batch"))``).  K is padded up to a multiple of the device
count by repeating members 0, 1, …; the copies are dropped before the polish, which, like the
verification, runs on the default device.  Members are independent (vmap), so the result is that
of one device, to rounding.

Checkpoints: with `checkpoint` set, :func:`design` writes the optimiser state after every Adam
chunk (atomically, :mod:`.checkpoint`) and with ``resume=True`` continues from it; see :func:`design`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ...params import RobotParams
from .. import results
from ..checkpoint import CheckpointError
from ..problem.objective import ObjectiveWeights, make_objective
from ..progress import progress
from ..space import DesignSpace
from ..verify import verify
from .adam import DesignInterrupted, optimise
from .checkpoint import load_checkpoint, resumed_state, run_identity
from .polish import polish_periodicity
from .warmstart import closing_warm_start

__all__ = [
    "design",
    "seed_starts",
    "DesignSettings",
    "CheckpointError",
    "DesignInterrupted",
    "load_checkpoint",
]


@dataclasses.dataclass(frozen=True)
class DesignSettings:
    """Optimiser settings of :func:`design`."""

    steps: int = 300  # Adam steps
    learning_rate: float = 0.03
    lbfgs_steps: int = 0
    chunk: int = 25
    polish: int = 32  # how many of the best members are polished and verified
    polish_iterations: int = 20
    polish_tol: float = 1e-12
    screen: int = 1  # draw screen·K random starts, keep the K with the lowest loss
    nodes: int = 33  # Chebyshev nodes per phase of the fast path
    secant_steps: int = 3
    # Rigid spaces with the closing-impact rule: Adam steps on the relaxed problem first (the
    # invariance as a penalty of each weight in turn, see .warmstart), then `steps` in the
    # rule space.  None = as many as `steps`; 0 = start directly in the rule space.
    closing_warmup: int | None = None
    closing_schedule: tuple = (10.0,)
    # Adam step size of the members that start from `seed_gaits` (a local refinement: at the
    # random starts' step size the first steps would leave the seeds' basin).
    seed_learning_rate: float = 0.003


def _violation(terms_row: dict) -> tuple[float, str]:
    pens = {k[len("penalty_") :]: float(v) for k, v in terms_row.items() if k.startswith("penalty_")}
    if not pens:
        return 0.0, ""
    name = max(pens, key=pens.get)
    return sum(pens.values()), name


def design(
    space: DesignSpace,
    objective_kind="energy",
    starts: int = 64,
    seed: int = 0,
    steps: int | None = None,
    realisable: bool = False,
    settings: DesignSettings | None = None,
    weights: ObjectiveWeights | None = None,
    params: RobotParams | None = None,
    save_dir=None,
    save_best: int = 1,
    verbose: bool = True,
    command: str | None = None,
    checkpoint=None,
    resume: bool = False,
    stop_after_chunks: int | None = None,
    seed_gaits=None,
) -> dict:
    """Multi-start gait design (see the module docstring for the pipeline).

    Arguments:
        checkpoint: a file (``.npz``) to which the optimiser state is written after every Adam
            chunk, atomically: the number of chunks done, z, best_z, best_loss and the leaves of
            the Adam state (batch axis first, without padding rows), the seed, starts, settings
            and a fingerprint (``space.describe()``, the objective kind, realisable flag,
            weights and robot parameters, as JSON).  None (default): no checkpoint.  The file
            is kept after the run; resuming from a finished checkpoint skips the Adam steps.
        resume: continue from `checkpoint` if it exists (the random starts, screening and the
            chunks already done are skipped; the result equals that of an uninterrupted run);
            a missing file starts afresh, with a note on stderr.  The checkpoint may come from a
            run on another number of devices.
        seed_gaits: gaits (degree ≤ the space's) that replace the first random starts (which
            then skip the closing warm start; screening, if any, runs before): each is elevated to the space's degree
            (:meth:`~semiquad_jax.gait.Gait.elevated`, the same curves) and packed with
            ``space.from_gait`` (values outside the boxes are clipped; the result reports by
            how much).  Use the effective points of a designed gait (as saved).  Records of these
            members have ``seeded: true``.
        stop_after_chunks: a test hook that simulates an interruption: after Adam chunk
            `stop_after_chunks` (counted from the start of the run, resumed chunks included)
            has been checkpointed, raise :class:`DesignInterrupted` if chunks remain.

    Returns:
        A JSON-able dict: settings, timings, counts (ok, feasible, realisable in the simulator),
        evaluations/s, `results` (the verified members, de-duplicated, ranked; each with its
        simulator metrics, fast-path terms and the gait), `best_violation` / `binding` (the
        smallest total penalty among the starts and its largest term), `best_loss` (the best
        fast-path loss of every start after Adam / L-BFGS, before the polish), `devices` (all
        JAX devices), `sharding` (num_devices, devices and spec of the batch sharding,
        padded_starts, and the rows per shard and their devices of the optimised batch),
        `checkpoint` (path, resumed_from_chunk, chunks; None without a checkpoint) and `saved`
        paths.  `evaluations` and the timings count this call only.

    Raises:
        ValueError: `starts` < 1, `steps` < 0, `resume` without `checkpoint` or
            `stop_after_chunks` < 1.
        CheckpointError (a ValueError): with `resume`, a checkpoint that cannot be read or does
            not match this run (the message names every differing entry).
        DesignInterrupted: see `stop_after_chunks`.
    """
    settings = _checked_settings(settings, steps, starts, resume, checkpoint, stop_after_chunks)
    params = RobotParams() if params is None else params
    t0 = time.perf_counter()
    starts = int(starts)
    chunk = max(1, min(settings.chunk, settings.steps)) if settings.steps else 1
    n_chunks = math.ceil(settings.steps / chunk) if settings.steps else 0
    ckpt_path = None if checkpoint is None else Path(checkpoint)
    identity = run_identity(space, objective_kind, realisable, weights, params, seed, starts, settings)
    z_seed = seed_info = None
    if seed_gaits:
        z_seed, seed_info = seed_starts(space, seed_gaits)
        if len(seed_gaits) > starts:
            raise ValueError(f"`seed_gaits` has {len(seed_gaits)} gaits, more than `starts` ({starts})")
        identity["seed_gaits"] = seed_info["fingerprint"]
    saved_state = resumed_state(ckpt_path, identity, (starts, space.count()), n_chunks) if resume else None

    loss_fn, terms_fn = make_objective(space, objective_kind, realisable, params, weights, settings.nodes)
    timings = {}
    batch_loss = jax.jit(jax.vmap(loss_fn))
    z = None
    if saved_state is None:
        z = _initial_starts(
            space, objective_kind, realisable, params, weights, settings, starts, seed, chunk, batch_loss,
            z_seed, seed_info, verbose, t0, timings,
        )  # fmt: skip
    run = optimise(
        loss_fn, batch_loss, z, saved_state, starts, settings, chunk, n_chunks, seed_info, ckpt_path,
        identity, stop_after_chunks, verbose, t0, timings,
    )  # fmt: skip
    best_z, best_loss = run["best_z"], run["best_loss"]

    # Polish the best members (fast path) and verify them with the simulator of record.
    idx, z_pol, res_pol, met = _polish_and_verify(
        space, best_z, best_loss, params, settings, verbose, t0, timings
    )
    terms_pol = jax.device_get(jax.jit(jax.vmap(terms_fn))(z_pol))
    terms_all = jax.device_get(jax.jit(jax.vmap(terms_fn))(best_z))
    timings["total_s"] = time.perf_counter() - t0
    progress(t0=t0, enabled=verbose)(
        f"verified {len(idx)}: ok {int(np.sum(met['status'] == 0))}, feasible {int(np.sum(met['feasible']))}, "
        f"realisable {int(np.sum(met['realisable']))}",
    )
    records = _member_records(objective_kind, idx, met, terms_pol, res_pol, z_pol, seed_info)
    unique = results.ranked(records, key=_rank_key)
    best_violation, binding = _best_violation(terms_all, starts)
    saved = _save_best(space, unique, save_dir, save_best, objective_kind, seed, realisable, command)

    chunks_run = n_chunks - run["start_chunk"]
    opt_s = timings["optimise_excluding_first_chunk_s"] if chunks_run > 1 else timings["optimise_s"]
    opt_evals = run["evaluations"] - (starts * chunk if chunks_run > 1 else 0)
    return dict(
        space=space.describe(),
        objective=objective_kind if isinstance(objective_kind, str | dict) else str(objective_kind),
        realisable_penalties=realisable,
        seed=seed,
        settings=dataclasses.asdict(settings),
        devices=[str(d) for d in jax.devices()],
        sharding=run["sharding"],
        checkpoint=None
        if ckpt_path is None
        else dict(
            path=str(ckpt_path),
            resumed_from_chunk=run["start_chunk"] if saved_state is not None else None,
            chunks=n_chunks,
        ),
        counts=_counts(starts, idx, res_pol, met, unique, seed_info),
        evaluations=run["evaluations"],
        seed_gaits=seed_info,
        value_and_grad_per_s=opt_evals / max(opt_s, 1e-9),
        timings=timings,
        best_loss=[float(v) if np.isfinite(v) else None for v in np.asarray(best_loss)],
        best_violation=best_violation,
        binding=binding,
        results=unique,
        saved=saved,
        command=command,
    )


# ------------------------------------------------------------------------- the stages of design()
def _checked_settings(settings, steps, starts, resume, checkpoint, stop_after_chunks) -> DesignSettings:
    """`settings` (default: DesignSettings()) with `steps` applied; the arguments checked."""
    settings = DesignSettings() if settings is None else settings
    if steps is not None:
        settings = dataclasses.replace(settings, steps=int(steps))
    if int(starts) < 1:
        raise ValueError(f"`starts` must be >= 1, got {starts}")
    if settings.steps < 0 or settings.lbfgs_steps < 0:
        raise ValueError(f"`steps` must be >= 0, got {settings.steps}")
    if resume and checkpoint is None:
        raise ValueError("`resume` needs a `checkpoint` path")
    if stop_after_chunks is not None and int(stop_after_chunks) < 1:
        raise ValueError(f"`stop_after_chunks` must be >= 1 or None, got {stop_after_chunks}")
    return settings


def _initial_starts(
    space, objective_kind, realisable, params, weights, settings, starts, seed, chunk, batch_loss,
    z_seed, seed_info, verbose, t0, timings,
) -> jax.Array:  # fmt: skip
    """Stage 1: the random starts (closing warm start or screening), the seed gaits in the first
    rows. Adds the stage's timings to `timings`."""
    keys = jax.random.split(jax.random.PRNGKey(seed), starts * max(1, settings.screen))
    z = jax.vmap(space.random_start)(keys)
    warm_steps = settings.steps if settings.closing_warmup is None else settings.closing_warmup
    # Seeded members (rows 0 … n_seed − 1, replaced below) need no warm start.
    n_seed = 0 if seed_info is None else seed_info["count"]
    if space.hzd_closing and warm_steps > 0 and n_seed == starts:
        z = z[:starts]
    elif space.hzd_closing and warm_steps > 0:
        t_w = time.perf_counter()
        z_warm, warm = closing_warm_start(
            space,
            keys[n_seed:starts],
            objective_kind,
            realisable,
            params,
            weights,
            warm_steps,
            settings.closing_schedule,
            settings.learning_rate,
            chunk,
            settings.nodes,
            verbose,
        )
        z = jnp.concatenate([z[:n_seed], z_warm])
        timings["closing_warmup_s"] = time.perf_counter() - t_w
        timings["closing_warmup"] = warm
        timings["closing_warmup_evaluations"] = (
            (starts - n_seed) * warm["steps_per_stage"] * len(warm["stages"])
        )
    elif settings.screen > 1:
        t_s = time.perf_counter()
        screen_loss = np.asarray(batch_loss(z))
        keep = np.argsort(np.where(np.isfinite(screen_loss), screen_loss, np.inf))[:starts]
        z = z[keep]
        timings["screen_evaluations"] = len(keys)
        timings["screen_s"] = time.perf_counter() - t_s
        progress(t0=t0, enabled=verbose)(f"screened {len(keys)} random starts: kept {starts}")
    if seed_info is not None:
        z = z.at[: len(z_seed)].set(z_seed)
        progress(t0=t0, enabled=verbose)(
            f"{len(z_seed)} seed gaits replace the first random starts "
            f"(largest box clip {seed_info['max_clip']:.2g}; "
            f"{sum(1 for m in seed_info['stop_shift'] if m and m > 1e-9)} re-written to end at their stops"
            + (f"; packed as given: {'; '.join(seed_info['notes'])}" if seed_info["notes"] else "")
            + ")",
        )
    return z


def _polish_and_verify(space, best_z, best_loss, params, settings, verbose, t0, timings):
    """Stages 3 and 4: the `settings.polish` best members polished on the fast path
    (:func:`polish_periodicity`) and verified with the simulator of record (:func:`verify`).
    Returns (their indices, z, fast residuals, the verification's metrics)."""
    t_pol = time.perf_counter()
    order = np.argsort(np.where(np.isfinite(np.asarray(best_loss)), np.asarray(best_loss), np.inf))
    idx = order[: min(settings.polish, len(order))]
    z_pol, res_pol = polish_periodicity(
        space,
        best_z[idx],
        params,
        iterations=settings.polish_iterations,
        tol=settings.polish_tol,
        nodes=settings.nodes,
    )
    res_pol = np.asarray(res_pol)
    timings["polish_s"] = time.perf_counter() - t_pol
    progress(t0=t0, enabled=verbose)(
        f"polished {len(idx)}: fast residual < 1e-12 for {int(np.sum(res_pol < 1e-12))}"
    )
    t_ver = time.perf_counter()
    met = verify(space, z_pol, params, nodes=settings.nodes, secant_steps=settings.secant_steps)
    timings["verify_s"] = time.perf_counter() - t_ver
    return idx, z_pol, res_pol, met


_COST_KEYS = {"energy": "cost_of_transport", "speed": "T_tot", "torque": "torque_squared_per_distance"}


def _member_records(objective_kind, idx, met, terms_pol, res_pol, z_pol, seed_info) -> list[dict]:
    """Stage 5: one JSON-able record per verified member (simulator metrics, fast-path terms,
    the gait), in the order of `idx`."""
    cost_key = _COST_KEYS.get(objective_kind if isinstance(objective_kind, str) else "", None)
    records = []
    for j, i in enumerate(idx):
        mj, gait = results.verified_fields(met, j)
        tj = {k: float(np.asarray(v[j])) for k, v in terms_pol.items() if np.ndim(v[j]) == 0}
        viol, binding = _violation(tj)
        cost = mj.get(cost_key) if cost_key else tj["cost"]
        records.append(
            dict(
                start=int(i),
                seeded=bool(seed_info is not None and i < seed_info["count"]),
                loss=float(tj["loss"]),
                fast_residual=float(res_pol[j]),
                feasible=bool(met["feasible"][j]),
                realisable=bool(met["realisable"][j]),
                cost=cost,
                fast_cost=tj["cost"],
                penalty_total=viol,
                binding=binding,
                metrics=mj,
                fast_terms=tj,
                secant_steps=int(met["secant_steps_used"][j]),
                gait=gait,
                z=np.asarray(z_pol[j]).tolist(),
            )
        )
    return records


def _rank_key(r: dict):
    """Realisable first, then feasible, then by cost (the infeasible by their total penalty)."""
    c = r["cost"] if r["cost"] is not None and np.isfinite(r["cost"]) else np.inf
    return (not r["realisable"], not r["feasible"], c if r["feasible"] else r["penalty_total"])


def _best_violation(terms_all: dict, starts: int) -> tuple[float, str]:
    """The smallest total penalty over all starts (before the polish) and its largest term."""
    totals = []
    for i in range(starts):
        row = {k: float(np.asarray(v[i])) for k, v in terms_all.items() if np.ndim(v[i]) == 0}
        totals.append((*_violation(row), i))
    best_violation, binding, _ = min(totals, key=lambda t: t[0] if np.isfinite(t[0]) else np.inf)
    return best_violation, binding


def _save_best(space, unique, save_dir, save_best, objective_kind, seed, realisable, command) -> list[str]:
    """The `save_best` best feasible gaits of `unique` saved in `save_dir` (none without one)."""
    metadata = dict(
        space=space.describe(),
        objective=str(objective_kind),
        seed=seed,
        realisable_penalties=realisable,
        command=command,
        verified_with="simulate_reduced rtol=atol=1e-12",
    )
    return results.save_records(
        space,
        [u for u in unique if u["feasible"]][:save_best],
        save_dir,
        lambda r: (
            f"{space.impact}_{space.step_name}_deg{space.degree}_{'realisable_' if r['realisable'] else ''}{r['start']}"
        ),
        lambda r: dict(metadata, metrics=r["metrics"]),
    )


def _counts(starts, idx, res_pol, met, unique, seed_info) -> dict:
    """The result's `counts`: starts, polished, converged, ok, feasible, realisable, unique
    feasible, and the seeded members apart from the random ones."""
    counts = dict(
        starts=starts,
        polished=len(idx),
        fast_residual_converged=int(np.sum(res_pol < 1e-12)),
        ok=int(np.sum(met["status"] == 0)),
        feasible=int(np.sum(met["feasible"])),
        realisable=int(np.sum(met["realisable"])),
        unique_feasible=sum(u["feasible"] for u in unique),
    )
    if seed_info is not None:  # success from the random starts alone, apart from the seeded members
        seeded = np.asarray(idx) < seed_info["count"]
        counts.update(
            seeded=seed_info["count"],
            feasible_seeded=int(np.sum(met["feasible"] & seeded)),
            feasible_random=int(np.sum(met["feasible"] & ~seeded)),
        )
    return counts


def seed_starts(space: DesignSpace, gaits, repack: bool = True) -> tuple[jax.Array, dict]:
    """Unconstrained vectors of `space` for `gaits` (elevated to its degree), and a JSON-able
    info dict: ``count``, ``degrees`` (of the given gaits), ``clip`` (per gait, the largest
    change of a physical parameter by the box clipping; 0 when every parameter is inside its
    box), ``max_clip``, ``stop_shift`` (per gait, how far `repack` moved θe¹, θe³; None where
    the gait was packed as given), ``notes`` (why) and a ``fingerprint`` (rounded parameters,
    for checkpoints).

    With `repack` (default) each gait is first re-written with the same curves ending at its
    simulated stops (:func:`~.space.stops_at_interval_ends`), since the space identifies
    θe¹, θe³ with the stops: a gait that stops elsewhere (the thesis's) would otherwise be packed
    as a different gait.  A gait whose cycle fails under the space's impact is packed as given.

    Raises:
        ValueError: a gait of higher degree than the space.
    """
    from ..verify import stops_at_interval_ends

    zs, clips, degrees, shifts, notes = [], [], [], [], []
    for g in gaits:
        if g.degree > space.degree:
            raise ValueError(
                f"`seed_gaits` entry {g.name!r} has degree {g.degree} > the space's {space.degree}"
            )
        degrees.append(int(g.degree))
        shift = None
        if repack:
            try:
                g, moved = stops_at_interval_ends(g, space.impact)
                shift = max(abs(a - b) for a, b in zip(moved["stops"], moved["interval_ends"], strict=True))
            except ValueError as err:
                notes.append(str(err))
        shifts.append(shift)
        ge = g.elevated(space.degree)
        x = space.gait_to_physical(ge)
        z = space.from_gait(ge)
        clips.append(float(np.max(np.abs(np.asarray(space.to_physical(z)) - x))))
        zs.append(z)
    z = jnp.stack(zs)
    info = dict(
        count=len(zs),
        degrees=degrees,
        clip=clips,
        max_clip=max(clips),
        stop_shift=shifts,
        notes=notes,
        fingerprint=np.round(np.asarray(jax.vmap(space.to_physical)(z)), 10).tolist(),
    )
    return z, info
