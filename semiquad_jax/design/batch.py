"""Batched optimiser runners (Adam, L-BFGS under jit(vmap)) and the placement of a batch of
starts over several JAX devices; shared by the penalty search (:mod:`.penalty`) and the fast path
(:mod:`.fast`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

__all__ = ["adam_runner", "lbfgs_runner"]

_BIG = 50.0


def _sanitise(loss, grad):
    bad = ~jnp.isfinite(loss)
    grad = jnp.where(jnp.isfinite(grad) & ~bad, grad, 0.0)
    return jnp.where(bad, _BIG, loss), grad


def _adam_runner(loss_fn, learning_rate, chunk, sharding=None, member_scale=None):
    """(optimiser, jitted chunk of Adam steps); with `sharding` every argument and result is
    placed with it (the batch axis sharded).  `member_scale` (one factor per batch row, padding
    included) scales each member's steps, e.g. smaller steps for seeded members."""
    opt = optax.adam(learning_rate)
    vg = jax.vmap(jax.value_and_grad(loss_fn))
    scale = None if member_scale is None else jnp.asarray(member_scale, dtype=float)[:, None]

    def batch_step(carry, _):
        z, state, best_z, best_loss = carry
        loss, grad = jax.vmap(_sanitise)(*vg(z))
        better = loss < best_loss
        best_z = jnp.where(better[:, None], z, best_z)
        best_loss = jnp.where(better, loss, best_loss)
        updates, state = jax.vmap(opt.update)(grad, state, z)
        if scale is not None:
            updates = updates * scale
        z_new = jnp.clip(optax.apply_updates(z, updates), -12.0, 12.0)
        return (z_new, state, best_z, best_loss), None

    def run(z, state, best_z, best_loss):
        carry, _ = jax.lax.scan(batch_step, (z, state, best_z, best_loss), None, chunk)
        return carry

    if sharding is None:
        return opt, jax.jit(run)
    return opt, jax.jit(run, in_shardings=(sharding,) * 4, out_shardings=sharding)


# ---------------------------------------------------------------------------- devices
def _batch_sharding(devices):
    """NamedSharding of the leading (batch) axis over `devices`; None for a single device."""
    if len(devices) < 2:
        return None
    return NamedSharding(Mesh(np.asarray(devices), ("batch",)), PartitionSpec("batch"))


def _pad_batch(tree, size: int):
    """Every leaf padded along axis 0 to `size` rows by repeating rows 0, 1, … ."""

    def pad(x):
        k = x.shape[0]
        return x if k == size else jnp.concatenate([x, x[np.arange(size - k) % k]])

    return jax.tree_util.tree_map(pad, tree)


def _placement(x) -> dict:
    """Where the rows of a batch array live: devices and rows per shard."""
    shards = sorted(x.addressable_shards, key=lambda s: s.index[0].start or 0)
    return dict(
        shard_rows=[int(s.data.shape[0]) for s in shards], shard_devices=[str(s.device) for s in shards]
    )


def _lbfgs_runner(loss_fn, steps):
    opt = optax.lbfgs()
    vg_state = optax.value_and_grad_from_state(loss_fn)

    def member(z):
        state = opt.init(z)

        def step(carry, _):
            z, state = carry
            loss, grad = vg_state(z, state=state)
            loss, grad = _sanitise(loss, grad)
            updates, state = opt.update(grad, state, z, value=loss, grad=grad, value_fn=loss_fn)
            z_new = optax.apply_updates(z, updates)
            z_new = jnp.where(jnp.all(jnp.isfinite(z_new)), jnp.clip(z_new, -12.0, 12.0), z)
            return (z_new, state), loss

        (z, _), losses = jax.lax.scan(step, (z, state), None, steps)
        return z, losses[-1]

    return jax.jit(jax.vmap(member))


adam_runner = _adam_runner
lbfgs_runner = _lbfgs_runner
