"""The two searches as ``semiquad design`` runs them: each search called with the command's
values, and its ``summary.json`` (counts, timings, the best gait, the margins achieved) written
beside the gaits it saves; the penalty search also draws the best gait's phase portrait."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .problem.constraints import Margins, penalty_weights
from .problem.objective import ObjectiveWeights

__all__ = [
    "search_of", "constrained_settings", "constrained_run", "penalty_run", "penalty_settings", "margin_weights",
]  # fmt: skip

# The ObjectiveWeights field of each Margins field (the penalty search's soft margins).
_WEIGHT_OF_MARGIN = dict(
    torque="torque_margin",
    clearance="clearance_margin",
    joint_height="joint_margin",
    normal_force="normal_margin",
    friction="friction_margin",
    lift_off="trailing_margin",
    joint_speed="joint_speed_limit",
)


def _write_summary(out: Path, summary: dict) -> None:
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float) + "\n")


def _spread(values) -> dict | None:
    """Min, quartiles and max of `values` (None without any)."""
    if not values:
        return None
    q = np.quantile(values, [0.0, 0.25, 0.5, 0.75, 1.0])
    return dict(min=q[0], q25=q[1], median=q[2], q75=q[3], max=q[4])


def robustness_reranker(
    space, top: int, cycles: int = 10, workers: int | None = None, controllers=None, axes=None,
    reuse: bool = False,
):  # fmt: skip
    """The ranking stage of ``--rank robustness``: the `top` cheapest confirmed gaits get a
    controller (written under `controllers`/NAME/ when given) and a robustness block on the grid
    `axes` (default :func:`semiquad_jax.control.robustness.grid_axes`'s), one gait a worker
    process, and are reordered by basin (:func:`semiquad_jax.ranking.rank_by_robustness`);
    `reuse` (``--resume``) loads a controller written there before instead of building it."""
    from .constrained.search import record_name
    from .progress import progress
    from .results import gait_of_record

    def rerank(ranking):
        from ..ranking import rank_by_robustness

        gaits = [gait_of_record(space, r, record_name(space, r)) for r in ranking]
        return rank_by_robustness(
            ranking, gaits, space.impact, top=top, cycles=cycles, workers=workers,
            controller_root=controllers, log=progress(), axes=axes, reuse=reuse,
        )  # fmt: skip

    return rerank


def search_of(space, realisable: bool) -> str:
    """The search that ``--solver auto`` runs: "constrained" for realisable gaits of a free
    configuration (the exact rows need the configuration free), "penalty" otherwise."""
    return "constrained" if realisable and space.free_configuration else "penalty"


def constrained_settings(path=None, quick: bool = False, workers: int | None = None):
    """The constrained search's settings of the command: those of the JSON file `path` (its
    fields over the defaults, :func:`.constrained.search.load_settings`) or the defaults, with
    `workers` where given, and with `quick` the projection's and IPOPT's limits at 50.

    Raises:
        ValueError: as :func:`.constrained.search.load_settings`, or a field out of its range.
    """
    from .constrained.search import SearchSettings, load_settings

    overrides = {} if workers is None else dict(workers=workers)
    if quick:
        overrides.update(polish_iterations=50, ipopt_iterations=50)
    return load_settings(path, **overrides) if path is not None else SearchSettings(**overrides)


def constrained_run(
    space, kind, objective_name: str, margins: Margins, *, starts, seed, settings, out: Path, save,
    checkpoint, resume, command, rank_top: int | None = None, rank_axes=None, executor=None,
) -> dict:  # fmt: skip
    """:func:`.constrained.search.constrained_design` with these values (the per-start solve and
    the verification on `executor`'s workers, :mod:`.executor`), its ``summary.json`` written to
    `out`; with `rank_top` the confirmed gaits ranked by robustness on the grid `rank_axes`
    (default the robustness command's; :func:`robustness_reranker`,
    controllers in OUT/controllers/) and the summary's ``robustness`` the distribution of their
    blocks and ``ranked`` their table; returns the summary.

    Raises:
        CheckpointError: `resume` with a checkpoint of another run.
        ValueError: `rank_top` larger than the number of confirmed gaits.
    """
    from .constrained import search
    from .constrained.margins import MARGIN_KEYS

    t0 = time.perf_counter()
    rerank = None
    if rank_top is not None:
        rerank = robustness_reranker(
            # In this process, one gait after another: in the pool's worker processes the
            # ranking's closed-loop kernels have hung waiting for their result (to be found).
            space, int(rank_top), workers=1, controllers=out / "controllers", axes=rank_axes,
            reuse=resume,
        )  # fmt: skip
    res = search.constrained_design(
        space, kind, margins, starts=starts, seed=seed, settings=settings, save_dir=out, save=save,
        checkpoint=checkpoint, resume=resume, command=command, rerank=rerank, executor=executor,
    )  # fmt: skip
    wall = time.perf_counter() - t0
    gaits = res["results"]
    best = gaits[0] if gaits else None
    keys = MARGIN_KEYS + (() if margins.joint_speed is None else ("joint_speed",))
    summary = dict(
        space=res["space"],
        objective=objective_name,
        solver="constrained",
        margins=res["margins"],
        seed=seed,
        starts=res["counts"]["starts"],
        counts=res["counts"],
        realisable_rate=res["counts"]["realisable"] / res["counts"]["starts"],
        wall_s=wall,
        timings=res["timings"],
        margins_achieved={k: _spread([r["margins"][k] for r in gaits]) for k in keys},
        best=None
        if best is None
        else dict(cost=best["cost"], metrics=best["metrics"], margins=best["margins"], start=best["start"]),
        failures=res["failures"],
        saved=res["saved"],
        devices=res["devices"],
        executor=res["executor"],
        command=res["command"],
    )
    if rank_top is not None:
        from ..ranking import ranked_table, robustness_distribution

        summary["robustness"] = robustness_distribution(gaits)
        summary["ranked"] = ranked_table(gaits[: int(rank_top)])
    _write_summary(out, summary)
    return summary


def penalty_settings(starts: int, steps: int | None, quick: bool):
    """The penalty search's settings of the command: `steps` Adam steps (default 600, 40 with
    `quick`), the best min(`starts`, 32) members polished (4 with `quick`)."""
    from .penalty.multistart import DesignSettings

    steps = steps if steps is not None else (40 if quick else 600)
    return DesignSettings(
        steps=steps, polish=min(starts, 4 if quick else 32), polish_iterations=8 if quick else 20
    )


def margin_weights(margins: Margins, given) -> ObjectiveWeights | None:
    """The penalty objective's weights that ask for the margins named in `given` (the others at
    their defaults); None when none is named."""
    if not given:
        return None
    full = penalty_weights(margins)
    kw = {_WEIGHT_OF_MARGIN[k]: getattr(full, _WEIGHT_OF_MARGIN[k]) for k in given}
    if "lift_off" in given:
        kw["lift_off_margin"] = margins.lift_off
    return ObjectiveWeights(**kw)


def penalty_run(
    space, kind, objective_name: str, *, starts, seed, settings, realisable, weights, out: Path, save,
    checkpoint, resume, seed_gaits, command,
) -> dict:  # fmt: skip
    """:func:`.penalty.multistart.design` with these values, its ``summary.json`` and the best
    gait's ``phase_portrait.png`` written to `out`; returns the summary.

    Raises:
        CheckpointError: `resume` with a checkpoint of another run.
    """
    from ..hybrid import simulate_reduced
    from .penalty import multistart
    from .results import gait_of_record
    from .verify import verify_config

    t0 = time.perf_counter()
    res = multistart.design(
        space, kind, starts=starts, seed=seed, realisable=realisable, weights=weights, settings=settings,
        save_dir=out, save_best=save, verbose=True, command=command, checkpoint=checkpoint,
        resume=resume, seed_gaits=seed_gaits or None,
    )  # fmt: skip
    wall = time.perf_counter() - t0
    feas = [r for r in res["results"] if r["feasible"]]
    best = feas[0] if feas else (res["results"][0] if res["results"] else None)
    summary = dict(
        space=res["space"],
        objective=objective_name,
        realisable_penalties=realisable,
        seed=seed,
        starts=res["counts"]["starts"],
        counts=res["counts"],
        success_rate=res["counts"]["feasible"] / res["counts"]["starts"],
        realisable_rate=res["counts"]["realisable"] / res["counts"]["starts"],
        wall_s=wall,
        value_and_grad_per_s=res["value_and_grad_per_s"],
        timings=res["timings"],
        best=None
        if best is None
        else dict(
            feasible=best["feasible"],
            realisable=best["realisable"],
            cost=best["cost"],
            metrics=best["metrics"],
        ),
        saved=res["saved"],
        devices=res["sharding"]["devices"],
        checkpoint=res["checkpoint"],
    )
    if not feas:
        bv = list(res["results"])
        summary["best_violation"] = res["best_violation"]
        summary["binding"] = res["binding"]
        if bv:
            summary["best_verified_violation"] = dict(
                penalty_total=bv[0]["penalty_total"],
                binding=bv[0]["binding"],
                status=bv[0]["metrics"]["status"],
            )
    if best is not None:
        from .. import plots

        try:
            sol = simulate_reduced(gait_of_record(space, best, "best"), config=verify_config(space.impact))
            plots.phase_portrait(
                sol,
                labels=["best"],
                path=out / "phase_portrait.png",
                title=f"{space.impact}, {space.step_name}, degree {space.degree}",
            )
            summary["figure"] = str(out / "phase_portrait.png")
        except Exception as err:  # noqa: BLE001 - the figure is optional
            summary["figure_error"] = repr(err)
    _write_summary(out, summary)
    return summary
