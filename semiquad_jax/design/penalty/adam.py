"""Stage 2 of the penalty search: Adam (optax) on the penalty objective, all starts at once under
jit(vmap), in chunks, checkpointed after every chunk; the best iterate of every member kept, then
optionally L-BFGS.  With several JAX devices the batch is sharded over them (:mod:`..batch`)."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from ..batch import _adam_runner, _batch_sharding, _lbfgs_runner, _pad_batch, _placement
from ..checkpoint import CheckpointError
from ..progress import progress
from .checkpoint import save_checkpoint

__all__ = ["optimise", "DesignInterrupted"]


class DesignInterrupted(RuntimeError):
    """Raised by :func:`.multistart.design` after Adam chunk `stop_after_chunks` (a hook that simulates an
    interruption, for tests); the checkpoint, if any, holds the state at `chunk`."""

    def __init__(self, chunk: int, n_chunks: int, checkpoint):
        super().__init__(
            f"design stopped after Adam chunk {chunk}/{n_chunks}"
            + (f"; checkpoint {checkpoint}" if checkpoint is not None else "")
        )
        self.chunk, self.n_chunks, self.checkpoint = chunk, n_chunks, checkpoint


def optimise(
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
        progress(t0=t0, enabled=verbose)(f"resumed from {ckpt_path} at chunk {start_chunk}/{n_chunks}")
    if sharding is not None:
        z, state, best_z, best_loss = jax.device_put(
            _pad_batch((z, state, best_z, best_loss), padded), sharding
        )
        progress(t0=t0, enabled=verbose)(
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
        progress(t0=t0, enabled=verbose)(
            f"adam {min((i + 1) * chunk, settings.steps)}/{settings.steps}: best {np.min(bl):.4g}, "
            f"median {np.median(bl):.4g}",
        )
        if ckpt_path is not None:
            t_w = time.perf_counter()
            save_checkpoint(ckpt_path, identity, i + 1, n_chunks, starts, z, state, best_z, best_loss)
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
    progress(t0=t0, enabled=verbose)(
        f"l-bfgs {settings.lbfgs_steps} steps: best {float(jnp.min(best_loss[:starts])):.4g}"
    )
    return best_z, best_loss, starts * settings.lbfgs_steps
