"""Continuation of a feasible gait along a one-parameter family of design problems.

Continuation of a feasible gait (:func:`continuation`): a one-parameter family of design problems
λ ∈ (0, 1], each stage a small multi-start design seeded with the previous stage's best feasible
gait (:func:`.multistart.seed_starts`, smaller Adam steps for the seed), a failing stage split in
two.  :func:`step_continuation` moves the thesis's fixed front-impact configuration towards that
of another step length; :func:`margin_continuation` raises one margin of
:class:`..problem.objective.ObjectiveWeights`, e.g. the trailing-foot lift-off velocity.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..problem.objective import ObjectiveWeights
from ..progress import progress
from ..results import gait_of_record
from ..space import DesignSpace
from . import multistart
from .multistart import DesignSettings

__all__ = ["continuation", "margin_continuation", "step_continuation"]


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

    if int(stages) < 1:
        raise ValueError(f"`stages` must be >= 1, got {stages}")
    settings = DesignSettings(steps=150, closing_warmup=0, polish=starts) if settings is None else settings
    t0 = time.perf_counter()
    log = progress(label, t0, verbose)
    lam, step_size, current, rows, res, refinements = 0.0, 1.0 / int(stages), gait, [], None, 0
    record, failed_at = None, None
    while lam < 1.0 - 1e-12:
        nxt = 1.0 if lam + step_size > 1.0 - 1e-12 else lam + step_size
        space, weights = stage(nxt)
        t_s = time.perf_counter()
        res = multistart.design(  # through the module, so a test can substitute the stage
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
        state = (
            f"{len(feas)} feasible, best cost {best['cost']:.4g}, |τ| {best['metrics']['max_abs_torque']:.1f} N m"
            if best
            else f"none feasible (binding {res['binding']})"
        )
        log(f"λ = {nxt:.3f} ({space.step_name}, d = {space.step_length:.4f} m): {state}")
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
    from ..space import STEP_CONFIGURATIONS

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
    """:func:`continuation` in one margin of :class:`..problem.objective.ObjectiveWeights` (e.g.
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
