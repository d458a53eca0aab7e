"""``semiquad design``: batched multi-start gait design from the command line.

    semiquad design --order 3 --step medium --objective energy --starts 256 --seed 0 \
        --impact rigid --out runs/rigid_medium_deg3

Writes to --out: the best gaits (gait JSON, simulator-verified; realisable ones first),
``summary.json`` (success rate, best metrics, wall time, evaluations/s; with nothing feasible the
best violation and the binding constraint), ``phase_portrait.png`` of the best gait
(simulator of record, default grid) and ``checkpoint.npz`` (or --checkpoint FILE), the optimiser
state after every Adam chunk.  After an interruption the same command with ``--resume``
continues from the checkpoint; a checkpoint of another run (other space, objective, seed, starts
or settings) is refused with exit code 2.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

__all__ = ["register", "cmd_design"]

_OBJECTIVES = {
    "energy": "energy",
    "speed": "speed",
    "torque": "torque",
    "mixed": {"energy": 1.0, "speed": 1.0},
}


def register(sub) -> None:
    p = sub.add_parser("design", help="multi-start gait design (fast path, verified by the simulator)")
    p.add_argument("--order", type=int, default=3, help="Bezier degree n >= 2 (default 3)")
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--step",
        choices=("small", "medium", "long"),
        default=None,
        help="the thesis's fixed configurations (default medium)",
    )
    g.add_argument("--step-length", type=float, default=None, help="step length d [m] (free configuration)")
    p.add_argument(
        "--free-configuration",
        action="store_true",
        help="free start / front-impact configurations (step length of --step as a constraint)",
    )
    p.add_argument("--realisable", action="store_true", help="add the realisability penalties")
    p.add_argument(
        "--torque-margin",
        type=float,
        default=None,
        help="fraction of the 40 N m limit kept free for a controller, in [0, 0.9] (default 0.02)",
    )
    p.add_argument("--objective", choices=tuple(_OBJECTIVES), default="energy")
    p.add_argument("--starts", type=int, default=64, help="random starts K")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--impact", choices=("rigid", "thesis"), default="rigid")
    p.add_argument("--steps", type=int, default=None, help="Adam steps (default 600, --quick 40)")
    p.add_argument("--save", type=int, default=3, help="how many feasible gaits to save (default 3)")
    p.add_argument("--quick", action="store_true", help="a fast smoke run (few starts and steps)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument(
        "--checkpoint",
        default=None,
        metavar="FILE",
        help="checkpoint written after every Adam chunk (default OUT/checkpoint.npz)",
    )
    p.add_argument(
        "--seed-gait",
        action="append",
        default=[],
        metavar="GAIT.json",
        help="a gait (degree <= --order, e.g. one this command saved, or a thesis gait) that "
        "replaces one random start, elevated to --order and with its lift phases ending at "
        "their stops, the same curves; repeatable",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue from the checkpoint if it exists (it must come from the same command)",
    )
    p.set_defaults(func=cmd_design)


def _space(args):
    from ..cli import CliError
    from .space import STEP_LENGTHS, DesignSpace

    if args.order < 2 or args.order > 12:
        raise CliError(f"--order must be in 2..12, got {args.order}")
    if args.starts < 1:
        raise CliError(f"--starts must be >= 1, got {args.starts}")
    if args.steps is not None and args.steps < 0:
        raise CliError(f"--steps must be >= 0, got {args.steps}")
    if args.step_length is not None:
        if not (0 < args.step_length < 0.5):
            raise CliError(f"--step-length must be in (0, 0.5) m, got {args.step_length}")
        step = args.step_length
    elif args.free_configuration:
        step = STEP_LENGTHS[args.step or "medium"]
    else:
        step = args.step or "medium"
    try:
        return DesignSpace(args.order, step, args.impact)
    except ValueError as err:
        raise CliError(str(err)) from None


def cmd_design(args) -> int:

    from .. import plots
    from ..cli import CliError
    from ..gait import load_gaits
    from ..hybrid import simulate_reduced
    from .multistart import CheckpointError, DesignSettings, design, gait_of_record, verify_config
    from .objective import ObjectiveWeights

    space = _space(args)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise CliError(f"cannot create --out {args.out}: {err}") from None
    starts = min(args.starts, 8) if args.quick else args.starts
    steps = args.steps if args.steps is not None else (40 if args.quick else 600)
    settings = DesignSettings(
        steps=steps, polish=min(starts, 4 if args.quick else 32), polish_iterations=8 if args.quick else 20
    )
    t0 = time.perf_counter()
    command = "semiquad " + " ".join(sys.argv[1:]) if sys.argv and "semiquad" in sys.argv[0] else None
    checkpoint = Path(args.checkpoint) if args.checkpoint else out / "checkpoint.npz"
    weights = None
    if args.torque_margin is not None:
        if not 0.0 <= args.torque_margin <= 0.9:
            raise CliError(f"--torque-margin must be in [0, 0.9], got {args.torque_margin}")
        weights = ObjectiveWeights(torque_margin=args.torque_margin)
    seed_gaits = []
    for path in args.seed_gait:
        try:
            seed_gaits.extend(load_gaits(path))
        except ValueError as err:
            raise CliError(f"--seed-gait {path}: {err}") from None
    bad = [g.name for g in seed_gaits if g.degree > space.degree]
    if bad:
        raise CliError(f"--seed-gait: gaits {bad} have a degree above --order {space.degree}")
    if len(seed_gaits) > starts:
        raise CliError(f"--seed-gait gives {len(seed_gaits)} gaits, more than --starts {starts}")
    try:
        res = design(
            space,
            _OBJECTIVES[args.objective],
            starts=starts,
            seed=args.seed,
            realisable=args.realisable,
            weights=weights,
            settings=settings,
            save_dir=out,
            save_best=args.save,
            verbose=True,
            command=command or f"semiquad design {vars(args)}",
            checkpoint=checkpoint,
            resume=args.resume,
            seed_gaits=seed_gaits or None,
        )
    except CheckpointError as err:
        raise CliError(f"{err} (start afresh without --resume, or give another --checkpoint)") from None
    wall = time.perf_counter() - t0
    feas = [r for r in res["results"] if r["feasible"]]
    best = feas[0] if feas else (res["results"][0] if res["results"] else None)
    summary = dict(
        space=res["space"],
        objective=args.objective,
        realisable_penalties=args.realisable,
        seed=args.seed,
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
        try:
            gait = gait_of_record(space, best, "best")
            sol = simulate_reduced(gait, config=verify_config(space.impact))
            plots.phase_portrait(
                sol,
                labels=["best"],
                path=out / "phase_portrait.png",
                title=f"{space.impact}, {space.step_name}, degree {space.degree}",
            )
            summary["figure"] = str(out / "phase_portrait.png")
        except Exception as err:  # noqa: BLE001 - the figure is optional
            summary["figure_error"] = repr(err)
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float) + "\n")
    print(
        json.dumps(
            dict(
                counts=res["counts"],
                wall_s=round(wall, 1),
                best_cost=summary["best"] and summary["best"]["cost"],
                saved=res["saved"],
            ),
            default=float,
        )
    )
    return 0
