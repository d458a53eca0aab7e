"""``semiquad design``: batched multi-start gait design from the command line.

    semiquad design --order 3 --step medium --objective energy --starts 256 --seed 0 \
        --impact rigid --out runs/rigid_medium_deg3

With --realisable and a free configuration (--step-length, or --free-configuration) the
constrained solver runs (``design/search.py``: warm start, batched augmented Lagrangian, IPOPT
polish, simulator of record) with the margins of --lift-off-margin, --friction-margin,
--normal-force-margin, --torque-margin, --clearance-margin, --joint-height-margin; --save K saves
the K best distinct gaits that the simulator confirms realisable with those margins (each with the
``margins`` it achieves) and ``summary.json`` counts them under ``counts.realisable``.
--solver penalty keeps the Adam search on the penalty objective (the margins become its weights).

Writes to --out (penalty path): the best gaits (gait JSON, simulator-verified; realisable ones first),
``summary.json`` (success rate, best metrics, wall time, evaluations/s; with nothing feasible the
best violation and the binding constraint), ``phase_portrait.png`` of the best gait
(simulator of record, default grid) and ``checkpoint.npz`` (or --checkpoint FILE), the optimiser
state after every Adam chunk.  After an interruption the same command with ``--resume``
continues from the checkpoint; a checkpoint of another run (other space, objective, seed, starts
or settings) is refused with exit code 2.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["register", "cmd_design"]

# The torque margin when --torque-margin is not given (34 N m of the 40): the default path
# (design, control, closed loop at +-0.1 rad/s) needs room for the feedback.
DEFAULT_TORQUE_MARGIN = 0.15
# The swing-foot clearance of the thesis-configuration (penalty) search when --clearance-margin is
# not given: at 0.2 mm a 0.1 rad/s error put the swing foot through the floor in the first cycles;
# at 5 mm the default path's closed loop survived 10 cycles at +-0.1 rad/s.  (The constrained
# path keeps the exact rows' default, 0.2 mm: its gaits reach 2-3 mm by themselves.)
DEFAULT_PENALTY_CLEARANCE = 0.005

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
        help="fraction of the 40 N m limit kept free for a controller, in [0, 0.9] (default "
        f"{DEFAULT_TORQUE_MARGIN}: a gait at the limit leaves the controller nothing, and its "
        "closed loop falls at a 0.1 rad/s error)",
    )
    p.add_argument(
        "--lift-off-margin",
        type=float,
        default=None,
        metavar="M/S",
        help="trailing-foot v_y after both impacts >= this [m/s] (default 0)",
    )
    p.add_argument(
        "--friction-margin", type=float, default=None, metavar="F", help="mu used = mu - F (default 0)"
    )
    p.add_argument(
        "--normal-force-margin",
        type=float,
        default=None,
        metavar="N",
        help="stance normal force >= this [N] in every phase (default 0)",
    )
    p.add_argument(
        "--clearance-margin",
        type=float,
        default=None,
        metavar="M",
        help=f"swing-foot clearance [m] (default {DEFAULT_PENALTY_CLEARANCE} for the thesis-configuration "
        "search, 2e-4 on the constrained path)",
    )
    p.add_argument(
        "--joint-height-margin",
        type=float,
        default=None,
        metavar="M",
        help="knees and hips above the floor by this [m] (default 0.02)",
    )
    p.add_argument(
        "--solver",
        choices=("auto", "constrained", "penalty"),
        default="auto",
        help="constrained: the exact rows solved by --method; penalty: Adam on the penalty "
        "objective; auto (default): constrained for --realisable with a free configuration, "
        "penalty otherwise",
    )
    p.add_argument(
        "--method",
        choices=("ipopt", "al"),
        default="ipopt",
        help="the constrained solver: ipopt (default): screened random starts, each solved by IPOPT "
        "(rows, then cost) in --workers processes; al: Adam warm start, the batched augmented "
        "Lagrangian, IPOPT polish of the best 32",
    )
    p.add_argument(
        "--draws",
        type=int,
        default=None,
        help="random draws per start; the one nearest to feasible is kept (--method ipopt; default 64)",
    )
    p.add_argument(
        "--workers", type=int, default=None, help="IPOPT processes (--method ipopt; default: the CPU count)"
    )
    p.add_argument(
        "--feasibility-steps",
        type=int,
        default=None,
        help="batched Levenberg–Marquardt steps on the rows from every screened start before the "
        "per-start solve (--method ipopt; default 0: none; 10 was the default before the elastic "
        "method)",
    )
    p.add_argument(
        "--cost-iterations",
        type=int,
        default=None,
        help="SLSQP iterations on rows and cost after a start reaches the rows (--method ipopt; "
        "default 30; fewer: cheaper starts, higher costs; 0: the rows' solution projected)",
    )
    p.add_argument(
        "--rows-handoff",
        type=float,
        default=None,
        help="the rows phase hands its point to the cost phase at the first iterate whose "
        "largest scaled violation is within this (--method ipopt; default 0.6, the elastic "
        "method within 0.01 at most; 0: only a point that satisfies every row)",
    )
    p.add_argument(
        "--rows-solvers",
        default=None,
        help="the rows phase's solvers, comma-separated, each tried from the start where the one "
        "before failed: elastic, interior, ipopt (--method ipopt; default elastic,interior)",
    )
    p.add_argument(
        "--ipopt-only",
        action="store_true",
        help="the rows phase by IPOPT alone (the same as --rows-solvers ipopt; --method ipopt)",
    )
    p.add_argument("--objective", choices=tuple(_OBJECTIVES), default="energy")
    p.add_argument("--starts", type=int, default=64, help="random starts K")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--impact", choices=("rigid", "thesis"), default="rigid")
    p.add_argument("--steps", type=int, default=None, help="Adam steps (default 600, --quick 40)")
    p.add_argument(
        "--save",
        type=int,
        default=3,
        help="how many gaits to save: feasible ones (penalty) or simulator-confirmed realisable ones "
        "with the margins (constrained); default 3",
    )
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


def _margins(args):
    """Margins of the flags (None where not given) as a Margins, or a CliError naming the flag."""
    from ..cli import CliError
    from .constraints import Margins

    flags = dict(
        lift_off=("--lift-off-margin", args.lift_off_margin),
        friction=("--friction-margin", args.friction_margin),
        normal_force=("--normal-force-margin", args.normal_force_margin),
        torque=("--torque-margin", args.torque_margin),
        clearance=("--clearance-margin", args.clearance_margin),
        joint_height=("--joint-height-margin", args.joint_height_margin),
    )
    given = {k: v for k, (_, v) in flags.items() if v is not None}
    given.setdefault("torque", DEFAULT_TORQUE_MARGIN)
    for key, (flag, value) in flags.items():
        if value is None:
            continue
        try:
            Margins(**{key: value})
        except ValueError as err:
            raise CliError(f"{flag}: {err}") from None
    return Margins(**given), given


def _solver(args, space) -> str:
    if args.solver != "auto":
        return args.solver
    return "constrained" if args.realisable and space.free_configuration else "penalty"


def cmd_design(args) -> int:
    space = _space(args)
    margins, given = _margins(args)
    if _solver(args, space) == "constrained":
        return _cmd_constrained(args, space, margins)
    if "clearance" not in given:
        given["clearance"] = DEFAULT_PENALTY_CLEARANCE
        margins = dataclasses.replace(margins, clearance=DEFAULT_PENALTY_CLEARANCE)
    return _cmd_penalty(args, space, margins, given)


def _cmd_constrained(args, space, margins) -> int:
    from ..cli import CliError
    from .multistart import CheckpointError
    from .search import MARGIN_KEYS, SearchSettings, constrained_design

    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise CliError(f"cannot create --out {args.out}: {err}") from None
    if args.save < 0:
        raise CliError(f"--save must be >= 0, got {args.save}")
    if args.seed_gait:
        raise CliError("--seed-gait works with --solver penalty only")
    starts = min(args.starts, 4) if args.quick else args.starts
    for flag, value in (("--draws", args.draws), ("--workers", args.workers)):
        if value is not None and value < 1:
            raise CliError(f"{flag} must be >= 1, got {value}")
    for flag, value in (
        ("--feasibility-steps", args.feasibility_steps),
        ("--cost-iterations", args.cost_iterations),
    ):
        if value is not None and value < 0:
            raise CliError(f"{flag} must be >= 0, got {value}")
    given = dict(method=args.method, workers=args.workers)
    if args.feasibility_steps is not None:
        given["feasibility_iterations"] = args.feasibility_steps
    if args.cost_iterations is not None:
        given["cost_iterations"] = args.cost_iterations
    if args.rows_handoff is not None:
        if not 0.0 <= args.rows_handoff <= 1.0:
            raise CliError(f"--rows-handoff must be in [0, 1], got {args.rows_handoff}")
        given["rows_handoff"] = args.rows_handoff
    if args.ipopt_only and args.rows_solvers is not None:
        raise CliError("--ipopt-only and --rows-solvers: give one of them")
    if args.ipopt_only:
        given["rows_solvers"] = ("ipopt",)
    if args.rows_solvers is not None:
        from .pool import check_rows_solvers

        try:
            given["rows_solvers"] = check_rows_solvers(args.rows_solvers.split(","))
        except ValueError as err:
            raise CliError(f"--rows-solvers: {err}") from None
    if args.draws is not None:
        given["draws"] = args.draws
    if args.steps is not None:
        given["warm_steps"] = args.steps
    if args.quick:
        from .alsolver import ALSettings

        given.update(polish=starts, polish_iterations=50, ipopt_iterations=50)
        given.setdefault("warm_steps", 25)
        given["al"] = ALSettings(outer_iterations=3, inner_iterations=3)
    settings = SearchSettings(**given)
    t0 = time.perf_counter()
    command = "semiquad " + " ".join(sys.argv[1:]) if sys.argv and "semiquad" in sys.argv[0] else None
    default_ck = "checkpoint.jsonl" if args.method == "ipopt" else "checkpoint.npz"  # a line a start
    checkpoint = Path(args.checkpoint) if args.checkpoint else out / default_ck
    try:
        res = constrained_design(
            space,
            _OBJECTIVES[args.objective],
            margins,
            starts=starts,
            seed=args.seed,
            settings=settings,
            save_dir=out,
            save=args.save,
            checkpoint=checkpoint,
            resume=args.resume,
            command=command or f"semiquad design {vars(args)}",
        )
    except CheckpointError as err:
        raise CliError(f"{err} (start afresh without --resume, or give another --checkpoint)") from None
    wall = time.perf_counter() - t0
    gaits = res["results"]

    def spread(key):
        vals = [r["margins"][key] for r in gaits]
        if not vals:
            return None
        q = np.quantile(vals, [0.0, 0.25, 0.5, 0.75, 1.0])
        return dict(min=q[0], q25=q[1], median=q[2], q75=q[3], max=q[4])

    best = gaits[0] if gaits else None
    summary = dict(
        space=res["space"],
        objective=args.objective,
        solver="constrained",
        margins=res["margins"],
        seed=args.seed,
        starts=res["counts"]["starts"],
        counts=res["counts"],
        realisable_rate=res["counts"]["realisable"] / res["counts"]["starts"],
        wall_s=wall,
        timings=res["timings"],
        margins_achieved={k: spread(k) for k in MARGIN_KEYS},
        best=None
        if best is None
        else dict(cost=best["cost"], metrics=best["metrics"], margins=best["margins"], start=best["start"]),
        failures=res["failures"],
        saved=res["saved"],
        devices=res["devices"],
        command=res["command"],
    )
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float) + "\n")
    print(
        json.dumps(
            dict(
                counts=res["counts"],
                wall_s=round(wall, 1),
                best_cost=best and best["cost"],
                saved=res["saved"][:5] + (["..."] if len(res["saved"]) > 5 else []),
            ),
            default=float,
        )
    )
    return 0


def _cmd_penalty(args, space, margins, given) -> int:

    from .. import plots
    from ..cli import CliError
    from ..gait import load_gaits
    from ..hybrid import simulate_reduced
    from .multistart import CheckpointError, DesignSettings, design, gait_of_record, verify_config
    from .objective import ObjectiveWeights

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
    if given:
        from .search import penalty_weights

        full = penalty_weights(margins)
        names = dict(
            torque="torque_margin",
            clearance="clearance_margin",
            joint_height="joint_margin",
            normal_force="normal_margin",
            friction="friction_margin",
            lift_off="trailing_margin",
        )
        kw = {names[k]: getattr(full, names[k]) for k in given}
        if "lift_off" in given:
            kw["lift_off_margin"] = margins.lift_off
        weights = ObjectiveWeights(**kw)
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
