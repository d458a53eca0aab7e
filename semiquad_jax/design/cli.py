"""``semiquad design``: the gait searches from the command line (parsing and printing; the runs
are :mod:`.runs`).

    semiquad design --order 3 --step-length 0.0636 --free-configuration --realisable \
        --lift-off-margin 0.01 --friction-margin 0.1 --torque-headroom 0.05 \
        --normal-force-margin 30 --starts 256 --out runs/realisable

With --realisable and a free configuration (--step-length, or --free-configuration) the
constrained search runs (:mod:`.constrained.search`: screened random starts, each solved on the
exact rows in worker processes, the simulator of record) with the margins of --lift-off-margin,
--friction-margin, --normal-force-margin, --torque-headroom (also --torque-margin),
--clearance-margin, --joint-height-margin and the limit of --joint-speed-limit; --save K saves the K best distinct gaits that the simulator confirms
realisable with those margins (each with the ``margins`` it achieves), ``summary.json`` counts
them under ``counts.realisable``, and --settings FILE.json tunes the search (docs/search.md,
"Settings of the constrained search").  --solver penalty runs the Adam search on the penalty
objective (:mod:`.penalty.multistart`; the margins become its weights) and also writes
``phase_portrait.png`` of the best gait.

Both write the gaits and ``summary.json`` to --out and a checkpoint (--checkpoint FILE; default
``OUT/checkpoint.jsonl`` constrained, ``OUT/checkpoint.npz`` penalty).  After an interruption the
same command with ``--resume`` continues from it; a checkpoint of another run is refused with
exit code 2.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

__all__ = ["register", "cmd_design"]

# The torque headroom when --torque-headroom (--torque-margin) is not given (34 N m of the 40): the default path
# (design, control, closed loop at +-0.1 rad/s) needs room for the feedback.
DEFAULT_TORQUE_MARGIN = 0.15
# The swing-foot clearance of the thesis-configuration (penalty) search when --clearance-margin is
# not given: a closed loop with a 0.1 rad/s error needs a few millimetres above the floor.  (The
# constrained path keeps the exact rows' default, 0.2 mm: its gaits reach more by themselves.)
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
    p.add_argument(
        "--realisable",
        action="store_true",
        help="gaits realisable on the floor (stance forces, friction, impacts, lift-off): with a "
        "free configuration the constrained search with the margins below, otherwise the "
        "penalty search with realisability penalties",
    )
    p.add_argument(
        "--torque-headroom",
        "--torque-margin",
        dest="torque_margin",
        type=float,
        default=None,
        metavar="FRACTION",
        help="the nominal torque stays this fraction of the 40 N m limit below it along the whole "
        "orbit, room for a controller, in [0, 0.9] (default "
        f"{DEFAULT_TORQUE_MARGIN}: a gait at the limit leaves the controller nothing, and its "
        "closed loop falls at a 0.1 rad/s error); --torque-margin is the same flag",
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
        "--joint-speed-limit",
        type=float,
        default=None,
        metavar="RAD_S",
        help="|dq_i/dt| <= this [rad/s] for the four actuated joints q2..q5 at every node of every "
        "phase, the instants before the impacts included (default: no limit); checked by the "
        "simulator of record on the constrained path, a soft margin on the penalty path",
    )
    p.add_argument(
        "--solver",
        choices=("auto", "constrained", "penalty"),
        default="auto",
        help="constrained: the exact rows solved from screened random starts, each start in a "
        "worker process, the gaits confirmed by the simulator with the margins; penalty: Adam on "
        "the penalty objective; auto (default): constrained for --realisable with a free "
        "configuration, penalty otherwise",
    )
    p.add_argument(
        "--settings",
        default=None,
        metavar="FILE.json",
        help="the constrained search's settings, a JSON object of SearchSettings fields "
        "(draws, cost_iterations, rows_solvers, ...; docs/search.md); those left out "
        "keep their defaults",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="workers of the constrained search's per-start solve and verification "
        "(default: the CPU count; with --executor ray, the cluster's)",
    )
    p.add_argument(
        "--executor",
        choices=("local", "ray"),
        default="local",
        help="where the constrained search's workers run: local (this machine's processes, "
        "default) or ray (actors of a Ray cluster, docs/cluster.md; pip install semiquad_jax[cluster])",
    )
    p.add_argument(
        "--address",
        default=None,
        help="with --executor ray, the cluster's address (default $RAY_ADDRESS; without either, "
        "a local Ray instance on this machine's cores)",
    )
    p.add_argument(
        "--objective",
        choices=tuple(_OBJECTIVES),
        default="energy",
        help="cost: energy (cost of transport, default), speed (cycle time), torque, mixed (energy + speed)",
    )
    p.add_argument("--starts", type=int, default=64, help="random starts K (default 64)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the starts (default 0)")
    p.add_argument(
        "--impact", choices=("rigid", "thesis"), default="rigid", help="impact model (default rigid)"
    )
    p.add_argument(
        "--steps",
        type=int,
        default=None,
        help="Adam steps of the penalty search (default 600, --quick 40); the constrained search takes none",
    )
    p.add_argument(
        "--save",
        type=int,
        default=3,
        help="how many gaits to save: feasible ones (penalty) or simulator-confirmed realisable ones "
        "with the margins (constrained); default 3",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="a fast smoke run (at most 4 starts constrained, 8 penalty; few steps)",
    )
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument(
        "--checkpoint",
        default=None,
        metavar="FILE",
        help="the run's checkpoint: constrained, a line a finished start (default OUT/checkpoint.jsonl); "
        "penalty, the Adam state after every chunk (default OUT/checkpoint.npz)",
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
    p.add_argument(
        "--rank",
        choices=("cost", "robustness"),
        default="cost",
        help="order of the confirmed gaits: cost (default), or robustness — the --top cheapest each "
        "get a controller (OUT/controllers/NAME/) and a robustness measurement (the default "
        "grid of `semiquad robustness` or --rank-errors/--rank-floor, one gait after another) and are ranked by basin: θ̇0 "
        "half-widths, then the floor's, then cost (constrained search only)",
    )
    p.add_argument(
        "--top", type=int, default=8, help="gaits ranked by robustness with --rank robustness (default 8)"
    )
    p.add_argument(
        "--rank-errors",
        nargs="+",
        default=None,
        metavar="NAME=LO:HI:N",
        help="the ranking's grid of initial errors, as `semiquad robustness --errors` (default thetadot=-0.4:0.4:17)",
    )
    p.add_argument(
        "--rank-floor",
        default=None,
        metavar="LO:HI:N",
        help="the ranking's floor steps [m], as `semiquad robustness --floor` (default -0.01:0.01:9; 'none': flat)",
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
    from .problem.constraints import Margins

    flags = dict(
        lift_off=("--lift-off-margin", args.lift_off_margin),
        friction=("--friction-margin", args.friction_margin),
        normal_force=("--normal-force-margin", args.normal_force_margin),
        torque=("--torque-headroom", args.torque_margin),
        clearance=("--clearance-margin", args.clearance_margin),
        joint_height=("--joint-height-margin", args.joint_height_margin),
        joint_speed=("--joint-speed-limit", args.joint_speed_limit),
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


def cmd_design(args) -> int:
    from .runs import search_of

    space = _space(args)
    margins, given = _margins(args)
    if (search_of(space, args.realisable) if args.solver == "auto" else args.solver) == "constrained":
        return _cmd_constrained(args, space, margins)
    if "clearance" not in given:
        given["clearance"] = DEFAULT_PENALTY_CLEARANCE
        margins = dataclasses.replace(margins, clearance=DEFAULT_PENALTY_CLEARANCE)
    return _cmd_penalty(args, space, margins, given)


def _rank_axes(args):
    """The ranking's grid from --rank-errors / --rank-floor (None: the default grid)."""
    from ..cli import CliError
    from ..control.robustness import DEFAULT_ERRORS, DEFAULT_FLOOR, grid_axes, parse_axis

    if args.rank_errors is None and args.rank_floor is None:
        return None
    if args.rank != "robustness":
        raise CliError("--rank-errors and --rank-floor need --rank robustness")
    try:
        errors = DEFAULT_ERRORS
        if args.rank_errors is not None:
            errors = {}
            for spec in args.rank_errors:
                name, lo, hi, n = parse_axis(spec)
                errors[name] = (lo, hi, n)
        floor = DEFAULT_FLOOR
        if args.rank_floor is not None:
            floor = None if args.rank_floor == "none" else parse_axis(args.rank_floor, "floor")[1:]
        return grid_axes(errors, floor)
    except ValueError as err:
        flag = "--rank-floor" if args.rank_floor is not None and "floor" in str(err) else "--rank-errors"
        raise CliError(f"{flag}: {err}") from None


def _cmd_constrained(args, space, margins) -> int:
    from ..cli import CliError
    from ..ranking import RankingError
    from .checkpoint import CheckpointError
    from .runs import constrained_run, constrained_settings

    out = _out(args)
    if args.save < 0:
        raise CliError(f"--save must be >= 0, got {args.save}")
    if args.seed_gait:
        raise CliError("--seed-gait works with --solver penalty only")
    if args.workers is not None and args.workers < 1:
        raise CliError(f"--workers must be >= 1, got {args.workers}")
    executor = _executor(args)
    starts = min(args.starts, 4) if args.quick else args.starts
    rank_top = None
    if args.rank == "robustness":
        if not 1 <= args.top <= starts:
            raise CliError(f"--top must be in [1, --starts = {starts}], got {args.top}")
        rank_top = args.top
    rank_axes = _rank_axes(args)
    try:
        settings = constrained_settings(args.settings, args.quick, args.workers)
    except ValueError as err:
        raise CliError(f"--settings {args.settings}: {err}" if args.settings else str(err)) from None
    checkpoint = Path(args.checkpoint) if args.checkpoint else out / "checkpoint.jsonl"
    try:
        with executor:
            summary = constrained_run(
                space, _OBJECTIVES[args.objective], args.objective, margins, starts=starts, seed=args.seed,
                settings=settings, out=out, save=args.save, checkpoint=checkpoint, resume=args.resume,
                command=_command(args), rank_top=rank_top, rank_axes=rank_axes, executor=executor,
            )  # fmt: skip
    except CheckpointError as err:
        raise CliError(f"{err} (start afresh without --resume, or give another --checkpoint)") from None
    except RankingError as err:  # --top beyond the confirmed gaits (found only after the search)
        raise CliError(f"--top: {err} (the search is in the checkpoint: rerun with --resume)") from None
    saved = summary["saved"]
    _print_result(summary, saved[:5] + (["..."] if len(saved) > 5 else []))
    return 0


def _executor(args):
    """The executor of --executor and --address (:mod:`.executor`), or a one-line CliError (an
    address without --executor ray, Ray not installed)."""
    from ..cli import CliError
    from .executor import RayMissing, make_executor

    if args.address is not None and args.executor != "ray":
        raise CliError("--address needs --executor ray")
    try:
        return make_executor(args.executor, args.address, args.workers)
    except RayMissing as err:
        raise CliError(f"--executor ray: {err}") from None


def _cmd_penalty(args, space, margins, given) -> int:
    from ..cli import CliError
    from ..gait import load_gaits
    from .checkpoint import CheckpointError
    from .runs import margin_weights, penalty_run, penalty_settings

    out = _out(args)
    if args.settings is not None:
        raise CliError("--settings works with the constrained search only")
    if args.rank != "cost":
        raise CliError("--rank robustness works with the constrained search only")
    if args.executor != "local" or args.address is not None:
        raise CliError("--executor ray and --address work with the constrained search only")
    starts = min(args.starts, 8) if args.quick else args.starts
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
    checkpoint = Path(args.checkpoint) if args.checkpoint else out / "checkpoint.npz"
    try:
        summary = penalty_run(
            space, _OBJECTIVES[args.objective], args.objective, starts=starts, seed=args.seed,
            settings=penalty_settings(starts, args.steps, args.quick), realisable=args.realisable,
            weights=margin_weights(margins, given), out=out, save=args.save, checkpoint=checkpoint,
            resume=args.resume, seed_gaits=seed_gaits, command=_command(args),
        )  # fmt: skip
    except CheckpointError as err:
        raise CliError(f"{err} (start afresh without --resume, or give another --checkpoint)") from None
    _print_result(summary, summary["saved"])
    return 0


def _print_result(summary: dict, saved: list) -> None:
    """The command's one line on stdout: the counts, the wall time, the best cost, `saved`."""
    best = summary["best"]
    print(
        json.dumps(
            dict(
                counts=summary["counts"],
                wall_s=round(summary["wall_s"], 1),
                best_cost=best and best["cost"],
                saved=saved,
            ),
            default=float,
        )
    )


def _out(args) -> Path:
    """The --out folder, created."""
    from ..cli import CliError

    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise CliError(f"cannot create --out {args.out}: {err}") from None
    return out


def _command(args) -> str:
    """The command line of this run, for the saved gaits' metadata."""
    if sys.argv and "semiquad" in sys.argv[0]:
        return "semiquad " + " ".join(sys.argv[1:])
    return f"semiquad design {vars(args)}"
