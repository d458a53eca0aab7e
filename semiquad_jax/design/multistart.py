"""Batched multi-start gait design on the θ-domain fast path, verified by the simulator of record.

Pipeline of :func:`design`:

1. K random starts ``space.random_start`` (vmap over keys); in a space with the closing-impact
   rule they are first optimised with the rule relaxed into a penalty
   (:func:`.warmstart.closing_warm_start`, ``closing_warmup`` steps, not checkpointed);
   otherwise optionally screen·K drawn and the K
   with the lowest loss kept.
2. Adam (optax) on the smooth fast-path objective (:func:`.objective.make_objective`), all starts
   at once under jit(vmap), in chunks of `chunk` steps; the best iterate of every member is kept.
   Non-finite losses / gradients are replaced (loss → large, gradient → 0).  Optionally L-BFGS.
3. Polish of the `polish` best members: damped minimum-norm Gauss–Newton on the fast path's
   equality residuals r(z) = [periodicity, stop_residual_3], Δz = −Jᵀ(JJᵀ + λI)⁻¹ r with
   backtracking, until ‖r‖∞ < `polish_tol` (1e-12).
4. Verification with the simulator of record: the gait (effective points, derived θ̇0, θ*₁, θ*₃)
   is run by ``simulate_reduced`` at rtol = atol = 1e-12 and scored by
   :func:`~semiquad_jax.metrics.gait_metrics`; a member whose simulator residual is small but
   above the feasibility tolerance gets up to 3 secant steps on θ̇0 of the simulator residual.
   `feasible` and `realisable` come from the simulator.
5. De-duplication, ranking (realisable, feasible, then cost), a JSON-able result dict; optionally
   the best gaits are saved with ``gait.save_gait``.

Several devices: with more than one JAX device (``len(jax.devices()) > 1``) the batch of starts
of steps 2 (z, the Adam state, the best iterate and its loss, and the L-BFGS batch) is sharded
over all devices along its leading axis (a one-axis ``Mesh`` named ``"batch"``,
``NamedSharding(mesh, PartitionSpec("batch"))``).  K is padded up to a multiple of the device
count by repeating members 0, 1, …; the copies are dropped before the polish, which, like the
verification, runs on the default device.  Members are independent (vmap), so the result is that
of one device, to rounding.

Checkpoints: with `checkpoint` set, :func:`design` writes the optimiser state after every Adam
chunk (atomically) and with ``resume=True`` continues from it; see :func:`design`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .. import metrics
from ..gait import Gait, save_gait
from ..params import RobotParams
from .batch import _BIG, _adam_runner, _batch_sharding, _lbfgs_runner, _pad_batch, _placement, _sanitise  # noqa: F401
from .objective import ObjectiveWeights, make_objective
from .space import DesignSpace
from .verify import _gait_batch, verify, verify_config  # noqa: F401  (re-exported)
from .warmstart import closing_warm_start

__all__ = [
    "design",
    "seed_starts",
    "polish_periodicity",
    "verify",
    "DesignSettings",
    "verify_config",
    "CheckpointError",
    "DesignInterrupted",
    "load_checkpoint",
]

_CHECKPOINT_VERSION = 1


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
    # invariance as a penalty of each weight in turn, see .continuation), then `steps` in the
    # rule space.  None = as many as `steps`; 0 = start directly in the rule space.
    closing_warmup: int | None = None
    closing_schedule: tuple = (10.0,)
    # Adam step size of the members that start from `seed_gaits` (a local refinement: at the
    # random starts' 0.03 the first steps left the seeds' basin and the best iterate stayed the seed).
    seed_learning_rate: float = 0.003


def _log(verbose, t0, message):
    if verbose:
        print(f"[design {time.perf_counter() - t0:7.1f} s] {message}", file=sys.stderr, flush=True)


class CheckpointError(ValueError):
    """A checkpoint that cannot be read, or that belongs to another run."""


class DesignInterrupted(RuntimeError):
    """Raised by :func:`design` after Adam chunk `stop_after_chunks` (a hook that simulates an
    interruption, for tests); the checkpoint, if any, holds the state at `chunk`."""

    def __init__(self, chunk: int, n_chunks: int, checkpoint):
        super().__init__(
            f"design stopped after Adam chunk {chunk}/{n_chunks}"
            + (f"; checkpoint {checkpoint}" if checkpoint is not None else "")
        )
        self.chunk, self.n_chunks, self.checkpoint = chunk, n_chunks, checkpoint


# ---------------------------------------------------------------------------- checkpoints
def _jsonable(x):
    return json.loads(json.dumps(x, sort_keys=True, default=lambda v: np.asarray(v).tolist()))


def _run_identity(space, objective_kind, realisable, weights, params, seed, starts, settings) -> dict:
    """What a checkpoint must match to be resumed: `fingerprint` (design space and objective),
    seed, starts and settings (all JSON-able)."""
    weights = ObjectiveWeights() if weights is None else weights
    objective = dict(
        kind=objective_kind if isinstance(objective_kind, str | dict) else repr(objective_kind),
        realisable=bool(realisable),
        weights=dataclasses.asdict(weights),
        params={f.name: getattr(params, f.name) for f in dataclasses.fields(params)},
    )
    return _jsonable(
        dict(
            fingerprint=dict(space=space.describe(), objective=objective),
            seed=int(seed),
            starts=int(starts),
            settings=dataclasses.asdict(settings),
        )
    )


def _differences(saved, now, prefix="") -> list[str]:
    if isinstance(saved, dict) and isinstance(now, dict):
        out = []
        for k in sorted(set(saved) | set(now)):
            name = f"{prefix}.{k}" if prefix else str(k)
            if k not in saved or k not in now:
                out.append(f"{name} ({'only in the checkpoint' if k in saved else 'not in the checkpoint'})")
            else:
                out += _differences(saved[k], now[k], name)
        return out
    if saved == now:
        return []

    def short(v):
        t = json.dumps(v)
        return t if len(t) <= 60 else t[:57] + "..."

    return [f"{prefix} (checkpoint {short(saved)}, now {short(now)})"]


def _save_checkpoint(
    path: Path, identity: dict, chunk: int, n_chunks: int, starts: int, z, state, best_z, best_loss
) -> None:
    """Write the optimiser state after `chunk` Adam chunks to `path` atomically (a temporary file
    in the same folder, then ``os.replace``).  Batch arrays are stored without the padding rows."""
    leaves = jax.tree_util.tree_leaves(state)
    arrays = dict(
        version=np.array(_CHECKPOINT_VERSION),
        chunk=np.array(chunk),
        n_chunks=np.array(n_chunks),
        seed=np.array(identity["seed"]),
        starts=np.array(identity["starts"]),
        settings=np.array(json.dumps(identity["settings"], sort_keys=True)),
        fingerprint=np.array(json.dumps(identity["fingerprint"], sort_keys=True)),
        z=np.asarray(z)[:starts],
        best_z=np.asarray(best_z)[:starts],
        best_loss=np.asarray(best_loss)[:starts],
        adam_leaves=np.array(len(leaves)),
        **{f"adam_{i}": np.asarray(leaf)[:starts] for i, leaf in enumerate(leaves)},
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def load_checkpoint(path) -> dict:
    """The contents of a :func:`design` checkpoint: ``chunk``, ``n_chunks`` (ints), ``z``,
    ``best_z``, ``best_loss``, ``adam_leaves`` (list, the leaves of the optax Adam state, batch
    axis first) as numpy arrays, and ``identity`` (dict: fingerprint, seed, starts, settings).

    Raises:
        CheckpointError: the file cannot be read or is not a checkpoint of this version.
    """
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
        if int(data["version"]) != _CHECKPOINT_VERSION:
            raise CheckpointError(
                f"checkpoint {path} has version {int(data['version'])}, expected {_CHECKPOINT_VERSION}"
            )
        return dict(
            chunk=int(data["chunk"]),
            n_chunks=int(data["n_chunks"]),
            z=data["z"],
            best_z=data["best_z"],
            best_loss=data["best_loss"],
            adam_leaves=[data[f"adam_{i}"] for i in range(int(data["adam_leaves"]))],
            identity=dict(
                fingerprint=json.loads(str(data["fingerprint"])),
                seed=int(data["seed"]),
                starts=int(data["starts"]),
                settings=json.loads(str(data["settings"])),
            ),
        )
    except CheckpointError:
        raise
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as err:
        raise CheckpointError(f"cannot read checkpoint {path}: {err}") from None


def _fast_residual(space, params, nodes):

    def residual(z):
        f = space.cycle(space.to_gait(z), params, nodes)
        r = jnp.stack([f["periodicity"], f["stop_residual_3"]])
        return jnp.where(jnp.isfinite(r), r, 1e3)

    return residual


def polish_periodicity(
    space: DesignSpace, zs, params=None, iterations=20, tol=1e-12, damping=1e-14, nodes: int = 33
):
    """Damped minimum-norm Gauss–Newton on the fast path's [periodicity, stop_residual_3], per
    member (vmap).  A step that increases the residual is halved (up to 6 times) and otherwise
    rejected.  Returns (z, residual ∞-norm)."""
    params = RobotParams() if params is None else params
    residual = _fast_residual(space, params, nodes)

    def member(z):
        def body(carry, _):
            z, r = carry
            jac = jax.jacfwd(residual)(z)
            jac = jnp.where(jnp.isfinite(jac), jac, 0.0)
            gram = jac @ jac.T + damping * jnp.eye(2)
            dz = -jac.T @ jnp.linalg.solve(gram, r)
            dz = jnp.where(jnp.all(jnp.isfinite(dz)), dz, 0.0)
            # Cap the step: the linearisation is only local.
            dz = dz * jnp.minimum(1.0, 1.0 / jnp.maximum(jnp.max(jnp.abs(dz)), 1e-30))
            norm = jnp.max(jnp.abs(r))

            def try_step(c, scale):
                z_best, r_best, n_best, done = c
                z_try = z + scale * dz
                r_try = residual(z_try)
                n_try = jnp.max(jnp.abs(r_try))
                accept = (~done) & (n_try < n_best)
                return (
                    jnp.where(accept, z_try, z_best),
                    jnp.where(accept, r_try, r_best),
                    jnp.where(accept, n_try, n_best),
                    done | accept,
                ), None

            converged = norm < tol
            (z_new, r_new, _, _), _ = jax.lax.scan(
                try_step, (z, r, jnp.where(converged, -1.0, norm), converged), 0.5 ** jnp.arange(7.0)
            )
            return (z_new, r_new), None

        (z, r), _ = jax.lax.scan(body, (z, residual(z)), None, iterations)
        return z, jnp.max(jnp.abs(r))

    return jax.jit(jax.vmap(member))(zs)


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
    identity = _run_identity(space, objective_kind, realisable, weights, params, seed, starts, settings)
    z_seed = seed_info = None
    if seed_gaits:
        z_seed, seed_info = seed_starts(space, seed_gaits)
        if len(seed_gaits) > starts:
            raise ValueError(f"`seed_gaits` has {len(seed_gaits)} gaits, more than `starts` ({starts})")
        identity["seed_gaits"] = seed_info["fingerprint"]
    saved_state = _resumed_state(ckpt_path, identity, (starts, space.count()), n_chunks) if resume else None

    loss_fn, terms_fn = make_objective(space, objective_kind, realisable, params, weights, settings.nodes)
    timings = {}
    batch_loss = jax.jit(jax.vmap(loss_fn))
    z = None
    if saved_state is None:
        z = _initial_starts(
            space, objective_kind, realisable, params, weights, settings, starts, seed, chunk, batch_loss,
            z_seed, seed_info, verbose, t0, timings,
        )  # fmt: skip
    run = _optimise(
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
    _log(
        verbose,
        t0,
        f"verified {len(idx)}: ok {int(np.sum(met['status'] == 0))}, feasible {int(np.sum(met['feasible']))}, "
        f"realisable {int(np.sum(met['realisable']))}",
    )
    records = _member_records(objective_kind, idx, met, terms_pol, res_pol, z_pol, seed_info)
    unique = _unique_ranked(records)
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


def _resumed_state(ckpt_path: Path, identity: dict, shape: tuple, n_chunks: int) -> dict | None:
    """The checkpoint at `ckpt_path` when it matches this run (identity, z of `shape`, at most
    `n_chunks` chunks), None when there is none (a note on stderr); CheckpointError otherwise."""
    if not ckpt_path.exists():
        print(f"[design] note: no checkpoint at {ckpt_path}; starting afresh", file=sys.stderr, flush=True)
        return None
    saved_state = load_checkpoint(ckpt_path)
    diff = _differences(saved_state["identity"], identity)
    if diff:
        raise CheckpointError(f"checkpoint {ckpt_path} does not match this run: " + "; ".join(diff))
    if saved_state["z"].shape != shape or saved_state["chunk"] > n_chunks:
        raise CheckpointError(
            f"checkpoint {ckpt_path} is inconsistent: z {saved_state['z'].shape}, "
            f"chunk {saved_state['chunk']}/{saved_state['n_chunks']}; expected z {shape}, "
            f"{n_chunks} chunks"
        )
    return saved_state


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
        _log(verbose, t0, f"screened {len(keys)} random starts: kept {starts}")
    if seed_info is not None:
        z = z.at[: len(z_seed)].set(z_seed)
        _log(
            verbose,
            t0,
            f"{len(z_seed)} seed gaits replace the first random starts "
            f"(largest box clip {seed_info['max_clip']:.2g}; "
            f"{sum(1 for m in seed_info['stop_shift'] if m and m > 1e-9)} re-written to end at their stops"
            + (f"; packed as given: {'; '.join(seed_info['notes'])}" if seed_info["notes"] else "")
            + ")",
        )
    return z


def _optimise(
    loss_fn, batch_loss, z, saved_state, starts, settings, chunk, n_chunks, seed_info, ckpt_path,
    identity, stop_after_chunks, verbose, t0, timings,
) -> dict:  # fmt: skip
    """Stage 2: Adam in chunks (from `z`, or from `saved_state`), checkpointed; the last iterate;
    L-BFGS. The batch is sharded over the devices when there are several. Returns best_z,
    best_loss (unpadded, on the default device), evaluations, start_chunk and the result's
    `sharding` entry; adds the stage's timings to `timings`."""
    devices = jax.devices()
    sharding = _batch_sharding(devices)
    padded = starts if sharding is None else -(-starts // len(devices)) * len(devices)
    member_scale = None
    if seed_info is not None:  # seeded members refine with smaller steps (padding rows copy rows 0, 1, …)
        rows = np.concatenate([np.arange(starts), np.arange(padded - starts) % starts])
        member_scale = np.where(
            rows < seed_info["count"], settings.seed_learning_rate / settings.learning_rate, 1.0
        )
    opt, adam_chunk = _adam_runner(loss_fn, settings.learning_rate, chunk, sharding, member_scale)
    start_chunk, z, state, best_z, best_loss = _adam_start(opt, z, saved_state, starts, ckpt_path)
    if saved_state is not None:
        _log(verbose, t0, f"resumed from {ckpt_path} at chunk {start_chunk}/{n_chunks}")
    if sharding is not None:
        z, state, best_z, best_loss = jax.device_put(
            _pad_batch((z, state, best_z, best_loss), padded), sharding
        )
        _log(
            verbose,
            t0,
            f"batch of {starts} starts sharded over {len(devices)} devices"
            + (f" (padded to {padded})" if padded > starts else ""),
        )
    t_opt = time.perf_counter()
    t_ckpt = 0.0
    evals = 0
    for i in range(start_chunk, n_chunks):
        t_c = time.perf_counter()
        z, state, best_z, best_loss = jax.block_until_ready(adam_chunk(z, state, best_z, best_loss))
        evals += starts * chunk
        if i == start_chunk:
            timings["adam_first_chunk_s"] = time.perf_counter() - t_c
        bl = np.asarray(best_loss)[:starts]
        _log(
            verbose,
            t0,
            f"adam {min((i + 1) * chunk, settings.steps)}/{settings.steps}: best {np.min(bl):.4g}, "
            f"median {np.median(bl):.4g}",
        )
        if ckpt_path is not None:
            t_w = time.perf_counter()
            _save_checkpoint(ckpt_path, identity, i + 1, n_chunks, starts, z, state, best_z, best_loss)
            t_ckpt += time.perf_counter() - t_w
        if stop_after_chunks is not None and i + 1 >= stop_after_chunks and i + 1 < n_chunks:
            raise DesignInterrupted(i + 1, n_chunks, ckpt_path)
    if ckpt_path is not None:
        timings["checkpoint_s"] = t_ckpt
    placement = _placement(z)
    best_z, best_loss, lbfgs_evals = _last_and_lbfgs(
        loss_fn, batch_loss, z, best_z, best_loss, n_chunks, settings, starts, verbose, t0
    )
    evals += lbfgs_evals
    if sharding is not None:  # drop the padding; the rest runs on the default device
        best_z, best_loss = (
            jnp.asarray(np.asarray(best_z)[:starts]),
            jnp.asarray(np.asarray(best_loss)[:starts]),
        )
    timings["optimise_s"] = time.perf_counter() - t_opt
    timings["optimise_excluding_first_chunk_s"] = timings["optimise_s"] - timings.get(
        "adam_first_chunk_s", 0.0
    )
    return dict(
        best_z=best_z,
        best_loss=best_loss,
        evaluations=evals,
        start_chunk=start_chunk,
        sharding=dict(
            num_devices=len(devices),
            devices=[str(d) for d in devices],
            spec=None if sharding is None else str(sharding.spec),
            padded_starts=padded,
            **placement,
        ),
    )


def _adam_start(opt, z, saved_state, starts, ckpt_path):
    """(first chunk, z, Adam state, best z, best loss) from the starts `z`, or from a checkpoint."""
    if saved_state is None:
        best_loss = jnp.full((starts,), jnp.inf, dtype=z.dtype)  # not weak: one compile
        return 0, z, jax.vmap(opt.init)(z), z, best_loss
    z = jnp.asarray(saved_state["z"])
    treedef = jax.tree_util.tree_structure(jax.vmap(opt.init)(z))
    if treedef.num_leaves != len(saved_state["adam_leaves"]):
        raise CheckpointError(
            f"checkpoint {ckpt_path} has {len(saved_state['adam_leaves'])} Adam state leaves, "
            f"expected {treedef.num_leaves}"
        )
    state = jax.tree_util.tree_unflatten(treedef, [jnp.asarray(x) for x in saved_state["adam_leaves"]])
    best_z, best_loss = jnp.asarray(saved_state["best_z"]), jnp.asarray(saved_state["best_loss"])
    return saved_state["chunk"], z, state, best_z, best_loss


def _last_and_lbfgs(loss_fn, batch_loss, z, best_z, best_loss, n_chunks, settings, starts, verbose, t0):
    """The best iterate with Adam's last one compared too (or, without Adam steps, the loss of
    the starts), then L-BFGS from it where `settings.lbfgs_steps`: (best z, best loss, the
    L-BFGS evaluations)."""
    if n_chunks:  # the last iterate too
        last = np.asarray(batch_loss(z))
        better = last < np.asarray(best_loss)
        best_z = jnp.where(better[:, None], z, best_z)
        best_loss = jnp.where(better, last, best_loss)
    else:
        best_loss = batch_loss(best_z)
    if not settings.lbfgs_steps:
        return best_z, best_loss, 0
    run_lbfgs = _lbfgs_runner(loss_fn, settings.lbfgs_steps)
    z_l, _ = jax.block_until_ready(run_lbfgs(best_z))
    loss_l = batch_loss(z_l)
    better = np.asarray(loss_l < best_loss)
    best_z = jnp.where(better[:, None], z_l, best_z)
    best_loss = jnp.where(better, loss_l, best_loss)
    _log(verbose, t0, f"l-bfgs {settings.lbfgs_steps} steps: best {float(jnp.min(best_loss[:starts])):.4g}")
    return best_z, best_loss, starts * settings.lbfgs_steps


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
    _log(verbose, t0, f"polished {len(idx)}: fast residual < 1e-12 for {int(np.sum(res_pol < 1e-12))}")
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
        m = {
            k: met[k][j]
            for k in met
            if k not in ("points", "thetadot0", "theta_e1", "theta_e3", "secant_steps_used")
        }
        mj = metrics.metrics_to_json(m)
        tj = {k: float(np.asarray(v[j])) for k, v in terms_pol.items() if np.ndim(v[j]) == 0}
        viol, binding = _violation(tj)
        cost = mj.get(cost_key) if cost_key else tj["cost"]
        records.append(
            dict(
                start=int(i),
                seeded=bool(seed_info is not None and i < seed_info["count"]),
                loss=float(tj["loss"]),
                fast_residual=float(res_pol[j]),
                feasible=bool(m["feasible"]),
                realisable=bool(m["realisable"]),
                cost=cost,
                fast_cost=tj["cost"],
                penalty_total=viol,
                binding=binding,
                metrics=mj,
                fast_terms=tj,
                secant_steps=int(met["secant_steps_used"][j]),
                gait=dict(
                    points=np.asarray(met["points"][j]).tolist(),
                    thetadot0=float(met["thetadot0"][j]),
                    theta_e1=float(met["theta_e1"][j]),
                    theta_e3=float(met["theta_e3"][j]),
                ),
                z=np.asarray(z_pol[j]).tolist(),
            )
        )
    return records


def _unique_ranked(records: list[dict]) -> list[dict]:
    """The records ranked (realisable, feasible, then cost; the infeasible by their penalty),
    each kept unless an earlier one has the same feasibility, cost and cycle time to 1e-6."""

    def key(r):
        c = r["cost"] if r["cost"] is not None and np.isfinite(r["cost"]) else np.inf
        return (not r["realisable"], not r["feasible"], c if r["feasible"] else r["penalty_total"])

    unique = []
    for r in sorted(records, key=key):
        dup = any(
            r["feasible"] == u["feasible"]
            and r["cost"] is not None
            and u["cost"] is not None
            and abs(r["cost"] - u["cost"]) <= 1e-6 * max(1.0, abs(u["cost"]))
            and abs(r["metrics"]["T_tot"] - u["metrics"]["T_tot"]) <= 1e-6 * max(1.0, u["metrics"]["T_tot"])
            for u in unique
        )
        if not dup:
            unique.append(r)
    return unique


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
    saved = []
    if save_dir is None:
        return saved
    Path(save_dir).mkdir(parents=True, exist_ok=True)
    for r in [u for u in unique if u["feasible"]][:save_best]:
        name = f"{space.impact}_{space.step_name}_deg{space.degree}_{'realisable_' if r['realisable'] else ''}{r['start']}"
        path = Path(save_dir) / f"{name}.json"
        save_gait(
            gait_of_record(space, r, name),
            path,
            metadata=dict(
                space=space.describe(),
                objective=str(objective_kind),
                seed=seed,
                realisable_penalties=realisable,
                metrics=r["metrics"],
                command=command,
                verified_with="simulate_reduced rtol=atol=1e-12",
            ),
        )
        saved.append(str(path))
    return saved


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
    from .verify import stops_at_interval_ends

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


def gait_of_record(space: DesignSpace, record: dict, name: str = "") -> Gait:
    """The verified gait of a result record."""
    g = record["gait"]
    return Gait(jnp.asarray(g["points"]), g["thetadot0"], g["theta_e1"], g["theta_e3"], space.rules, name)
