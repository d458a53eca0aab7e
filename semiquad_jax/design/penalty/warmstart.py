"""Warm starts for the closing-impact invariance rule by penalty relaxation.

With ``DesignSpace.hzd_closing`` (rigid mode, degree ≥ 3, the default) P1's second column is
fixed by the geometry of the closing impact, so that both impacts are HZD-invariant and the
reduced orbit is an exact orbit of the full model.  Optimising directly in that space from random
starts succeeds rarely: the rule couples the start of phase 1 to the end of phase 4 before any
of the other constraints are near satisfied.  :func:`closing_warm_start` relaxes the rule into a
penalty first: Adam runs in the same space without the rule (P1's second column free) with the
invariance residual penalised by each weight of `schedule` in turn, and the best iterates are
then mapped into the rule space by parameter name (:func:`to_space`; the rule recomputes the
dropped column).  Every weight compiles its own objective.
"""

from __future__ import annotations

import dataclasses
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from ..batch import _adam_runner, _sanitise
from ..problem.objective import ObjectiveWeights, make_objective
from ..progress import progress
from ..space import DesignSpace

__all__ = ["relaxed_space", "closing_warm_start", "to_space"]


def relaxed_space(space: DesignSpace) -> DesignSpace:
    """The space without the closing-impact rule (P1's second column free), or `space` itself
    when it has none."""
    if not space.hzd_closing:
        return space
    step = space.step_length if space.free_configuration else space.step_name
    return DesignSpace(
        space.degree, step, space.impact, space.rules.hzd_invariance, space.rules.c1_at_stop, False
    )


def to_space(source: DesignSpace, target: DesignSpace, zs) -> jax.Array:
    """Map unconstrained vectors of `source` into `target` by parameter name (the parameters
    `target` does not have are dropped; every one it has must exist in `source`)."""
    missing = [name for name in target.names if name not in source.names]
    if missing:
        raise ValueError(f"`target` has parameters that `source` lacks: {missing[:4]}")
    idx = np.array([source.names.index(name) for name in target.names])
    x = jax.vmap(source.to_physical)(jnp.atleast_2d(zs))
    return jax.vmap(target.from_physical)(x[:, idx])


def closing_warm_start(
    space: DesignSpace,
    keys,
    objective_kind="energy",
    realisable: bool = False,
    params=None,
    weights: ObjectiveWeights | None = None,
    steps: int = 300,
    schedule=(10.0,),
    learning_rate: float = 0.03,
    chunk: int = 25,
    nodes: int = 33,
    verbose: bool = True,
) -> tuple[jax.Array, dict]:
    """Random starts (one per key) optimised with the closing invariance as a penalty, returned
    as unconstrained vectors of `space` (see the module docstring).

    Arguments:
        space: a space with ``hzd_closing``; keys: PRNG keys, one per start.
        steps: Adam steps in total, split evenly over the weights of `schedule`.
        schedule: invariance weights, one Adam stage each (increasing).

    Returns:
        (z in `space`, info dict with per-stage best and median losses and timings).

    Raises:
        ValueError: `space` has no closing rule, or an empty / non-positive schedule.
    """
    if not space.hzd_closing:
        raise ValueError("`space` has no closing-impact rule (hzd_closing=False): nothing to warm-start")
    schedule = tuple(float(w) for w in schedule)
    if not schedule or min(schedule) <= 0:
        raise ValueError(f"`schedule` must be a non-empty sequence of weights > 0, got {schedule}")
    weights = ObjectiveWeights() if weights is None else weights
    relaxed = relaxed_space(space)
    z = jax.vmap(relaxed.random_start)(keys)
    per_stage = max(chunk, int(math.ceil(steps / len(schedule) / chunk)) * chunk) if steps else 0
    info = dict(schedule=list(schedule), steps_per_stage=per_stage, stages=[])
    t0 = time.perf_counter()
    log = progress("design warm start", t0, verbose)
    for weight in schedule:
        if not per_stage:
            break
        loss_fn, _ = make_objective(
            relaxed,
            objective_kind,
            realisable,
            params,
            dataclasses.replace(weights, invariance=weight),
            nodes,
        )
        opt, run = _adam_runner(loss_fn, learning_rate, chunk)
        state = jax.vmap(opt.init)(z)
        best_z, best_loss = z, jnp.full((z.shape[0],), jnp.inf)
        for _ in range(per_stage // chunk):
            z, state, best_z, best_loss = jax.block_until_ready(run(z, state, best_z, best_loss))
        last, _ = jax.vmap(_sanitise)(jax.vmap(loss_fn)(z), jnp.zeros_like(z))
        better = last < best_loss
        z = jnp.where(better[:, None], z, best_z)
        best_loss = jnp.where(better, last, best_loss)
        bl = np.asarray(best_loss)
        info["stages"].append(
            dict(
                weight=weight,
                best_loss=float(np.min(bl)),
                median_loss=float(np.median(bl)),
                seconds=time.perf_counter() - t0,
            )
        )
        log(f"invariance weight {weight:g}: best {np.min(bl):.4g}, median {np.median(bl):.4g}")
    return to_space(relaxed, space, z), info
