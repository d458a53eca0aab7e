"""Warm starts for the closing-impact invariance rule by penalty continuation.

With ``DesignSpace.hzd_closing`` (rigid mode, degree ≥ 3, the default) P1's second column is
fixed by the geometry of the closing impact, so that both impacts are HZD-invariant and the
reduced orbit is an exact orbit of the full model.  Optimising directly in that space from random
starts succeeds rarely: the rule couples the start of phase 1 to the end of phase 4 before any
of the other constraints are near satisfied.  The warm start relaxes the rule into a penalty
first: Adam runs in the same space without the rule (P1's second column free) with the invariance
residual penalised by each weight of `weights` in turn, and the best iterates are then mapped
into the rule space (drop the free column: the rule recomputes it), where :func:`.multistart.design`
goes on.  Every weight compiles its own objective (about 15 s on 2 cores).

Continuation of a feasible gait (:func:`continuation`): a one-parameter family of design problems
λ ∈ (0, 1], each stage a small multi-start design seeded with the previous stage's best feasible
gait (:func:`.multistart.seed_starts`, smaller Adam steps for the seed), a failing stage split in
two.  :func:`step_continuation` moves the thesis's fixed front-impact configuration towards that
of another step length (measured: the bundled medium gait carried to the long step in 4 stages,
where 256 random starts found nothing); :func:`margin_continuation` raises one margin of
:class:`.objective.ObjectiveWeights`, e.g. the trailing-foot lift-off velocity.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from .objective import ObjectiveWeights, make_objective
from .space import DesignSpace

__all__ = ["closing_warm_start", "continuation", "margin_continuation", "step_continuation", "to_space"]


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
    # Lazy import: multistart imports this module.
    from .multistart import _adam_runner, _sanitise

    if not space.hzd_closing:
        raise ValueError("`space` has no closing-impact rule (hzd_closing=False): nothing to warm-start")
    schedule = tuple(float(w) for w in schedule)
    if not schedule or min(schedule) <= 0:
        raise ValueError(f"`schedule` must be a non-empty sequence of weights > 0, got {schedule}")
    weights = ObjectiveWeights() if weights is None else weights
    relaxed = DesignSpace(
        space.degree,
        space.step_name if not space.free_configuration else space.step_length,
        space.impact,
        hzd=space.rules.hzd_invariance,
        c1=space.rules.c1_at_stop,
        hzd_closing=False,
    )
    z = jax.vmap(relaxed.random_start)(keys)
    per_stage = max(chunk, int(math.ceil(steps / len(schedule) / chunk)) * chunk) if steps else 0
    info = dict(schedule=list(schedule), steps_per_stage=per_stage, stages=[])
    t0 = time.perf_counter()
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
        if verbose:
            print(
                f"[design warm start {time.perf_counter() - t0:7.1f} s] invariance weight {weight:g}: "
                f"best {np.min(bl):.4g}, median {np.median(bl):.4g}",
                file=sys.stderr,
                flush=True,
            )
    return to_space(relaxed, space, z), info


def continuation(
    gait,
    stage,
    stages: int = 4,
    objective_kind="torque",
    starts: int = 4,
    seed: int = 0,
    settings=None,
    realisable: bool = False,
    params=None,
    max_refinements: int = 2,
    verbose: bool = True,
    label: str = "continuation",
    accept=None,
) -> dict:
    """Carry a feasible gait along a one-parameter family of design problems.

    `stage(λ)` gives the problem at λ ∈ (0, 1] as (DesignSpace, ObjectiveWeights or None); λ = 1
    is the target.  Stage k of `stages` solves the problem at λ = k/`stages` with
    :func:`.multistart.design`, the current gait replacing one random start
    (:func:`.multistart.seed_starts`; the other `starts` − 1 members are random), and takes its
    best feasible gait (simulator-verified) as the next seed.  A stage without a feasible gait
    is split in two (at most `max_refinements` times in a row) before the continuation gives up.

    Arguments:
        gait: a feasible gait (the effective points, as saved by the design).
        settings: :class:`.multistart.DesignSettings` of every stage (default 150 Adam steps, no
            closing warm start: the seed is already in the rule space).
        accept: ``accept(record, λ) -> bool``, what a feasible design record must also satisfy
            to end the stage (a stage's own soft constraint, e.g. a margin); default none.

    Returns:
        A JSON-able dict but for ``gait``: ``stages`` (per stage λ, the space's step and length,
        feasible count, whether the best came from the seed, its cost and max |τ|, wall time),
        ``success``, ``failed_at`` (λ, on failure), ``result`` (the :func:`.multistart.design`
        result of the last stage run), ``record`` (its accepted result record) and ``gait`` (the
        final gait; both None on failure).

    Raises:
        ValueError: `stages` < 1.
    """
    from .multistart import DesignSettings, design, gait_of_record

    if int(stages) < 1:
        raise ValueError(f"`stages` must be >= 1, got {stages}")
    settings = DesignSettings(steps=150, closing_warmup=0, polish=starts) if settings is None else settings
    t0 = time.perf_counter()
    lam, step_size, current, rows, res, refinements = 0.0, 1.0 / int(stages), gait, [], None, 0
    record, failed_at = None, None
    while lam < 1.0 - 1e-12:
        nxt = 1.0 if lam + step_size > 1.0 - 1e-12 else lam + step_size
        space, weights = stage(nxt)
        t_s = time.perf_counter()
        res = design(
            space,
            objective_kind,
            starts=starts,
            seed=seed + len(rows),
            settings=settings,
            weights=weights,
            realisable=realisable,
            params=params,
            verbose=False,
            seed_gaits=[current],
        )
        feas = [
            r
            for r in res["results"]
            if r["feasible"] and (r["realisable"] or not realisable) and (accept is None or accept(r, nxt))
        ]
        best = feas[0] if feas else None
        rows.append(
            dict(
                lam=nxt,
                step=space.step_name,
                step_length=space.step_length,
                feasible=len(feas),
                best_from_seed=None if best is None else bool(best["seeded"]),
                cost=None if best is None else best["cost"],
                max_abs_torque=None if best is None else best["metrics"]["max_abs_torque"],
                trailing_foot_vy=None if best is None else best["metrics"].get("trailing_foot_vy"),
                binding=None if best else res["binding"],
                wall_s=time.perf_counter() - t_s,
            )
        )
        if verbose:
            state = (
                f"{len(feas)} feasible, best cost {best['cost']:.4g}, |τ| {best['metrics']['max_abs_torque']:.1f} N m"
                if best
                else f"none feasible (binding {res['binding']})"
            )
            print(
                f"[{label} {time.perf_counter() - t0:7.1f} s] λ = {nxt:.3f} ({space.step_name}, d = "
                f"{space.step_length:.4f} m): {state}",
                file=sys.stderr,
                flush=True,
            )
        if best is None:
            if refinements >= max_refinements:
                failed_at = nxt
                break
            step_size /= 2.0
            refinements += 1
            continue
        current, lam, refinements, record = gait_of_record(space, best, f"{label}_{nxt:.3f}"), nxt, 0, best
    success = failed_at is None
    return dict(
        success=success,
        stages=rows,
        result=res,
        gait=current if success else None,
        record=record if success else None,
        failed_at=failed_at,
        seconds=time.perf_counter() - t0,
    )


def step_continuation(
    gait,
    target: str,
    degree: int | None = None,
    source_front=None,
    impact: str = "rigid",
    weights: ObjectiveWeights | None = None,
    **kwargs,
) -> dict:
    """:func:`continuation` in the front-impact configuration: at λ it is (1 − λ)·`source_front`
    (default the last column of the gait's phase 2) + λ·that of `target` ("small" | "medium" |
    "long", ``STEP_CONFIGURATIONS``), fixed; λ = 1 is the named space of `target` itself.
    Keyword arguments go to :func:`continuation`.

    Raises:
        ValueError: an unknown `target` or a gait of higher degree than `degree`.
    """
    from .space import STEP_CONFIGURATIONS

    if target not in STEP_CONFIGURATIONS:
        raise ValueError(f"`target` must be one of {tuple(STEP_CONFIGURATIONS)}, got {target!r}")
    degree = gait.degree if degree is None else int(degree)
    if gait.degree > degree:
        raise ValueError(f"`gait` has degree {gait.degree} > `degree` {degree}")
    a = np.asarray(gait.points)[1, :, -1] if source_front is None else np.asarray(source_front, float)
    b = np.asarray(STEP_CONFIGURATIONS[target], float)

    def stage(lam):
        if lam >= 1.0:
            return DesignSpace(degree, target, impact), weights
        return DesignSpace(degree, target, impact, front=(1.0 - lam) * a + lam * b), weights

    return continuation(gait, stage, label=f"continuation to {target}", **kwargs)


def margin_continuation(
    gait, space: DesignSpace, field: str, target: float, weights: ObjectiveWeights | None = None, **kwargs
) -> dict:
    """:func:`continuation` in one margin of :class:`.objective.ObjectiveWeights` (e.g.
    ``"lift_off_margin"``): at λ the field is λ·`target`, in the fixed `space` (e.g. a free
    configuration, where the seed's configurations are variables).  For ``"lift_off_margin"`` a
    stage ends only with a gait whose trailing-foot lift-off velocities (simulator of record) are
    at least 0.9 of the stage's margin (the penalty is soft); other fields need feasibility only.
    Keyword arguments go to :func:`continuation`.

    Raises:
        ValueError: `field` is not a field of ObjectiveWeights.
    """
    weights = ObjectiveWeights() if weights is None else weights
    if field not in {f.name for f in dataclasses.fields(ObjectiveWeights)}:
        raise ValueError(f"`field` must be a field of ObjectiveWeights, got {field!r}")

    def stage(lam):
        return space, dataclasses.replace(weights, **{field: lam * float(target)})

    def lift_off(record, lam):
        vy = record["metrics"].get("trailing_foot_vy")
        return vy is not None and min(vy) >= 0.9 * lam * float(target)

    kwargs.setdefault("accept", lift_off if field == "lift_off_margin" else None)
    return continuation(gait, stage, label=f"{field} continuation", **kwargs)
