"""Sub-command ``semiquad library add | show`` (registered by semiquad_jax.cli).

``library add LIB GAIT --controller CTRL [--id ID]``: copy a gait and its controller into LIB
(created if absent) and index them (library.store.add_entry).

``library show LIB [--json] [--plot FILE.png]``: the index as a table (every entry's files read;
a broken entry is listed with its reason), optionally the figure of the gaits by speed and step
length (library.plot.library_figure).
"""

from __future__ import annotations

import json
import sys

__all__ = ["register", "cmd_add", "cmd_show", "cmd_closedloop_library", "show_rows", "table_text"]


def _error(msg: str):
    from ..control.cli import _cli_error

    return _cli_error()(msg)


def reject_single_gait_flags(args) -> None:
    """The one-line error of GAIT, --controller or --id given beside --library (closedloop, mujoco)."""
    for flag, value in (("GAIT", args.file), ("--controller", args.controller), ("--id", args.id)):
        if value is not None:
            raise _error(
                f"{flag}: --library LIB replaces GAIT, --controller and --id (each gait has its own)"
            )


def cmd_add(args) -> int:
    from .store import LibraryError, add_entry

    try:
        rec = add_entry(args.library, args.file, args.controller, args.id, args.gait_id, args.robustness)
    except LibraryError as err:
        raise _error(str(err)) from None
    if args.json:
        print(json.dumps(rec))
    else:
        print(
            f"added {rec['id']} to {args.library}: step {rec['step_length']:.4f} m, speed {rec['speed']:.4f} m/s, "
            f"T_tot {rec['T_tot']:.4f} s, CoT {rec['cost_of_transport']:.3f}"
            + ("" if rec["basin"] is None else f", basin from the {rec['basin_source']}")
        )
    return 0


def show_rows(lib) -> list[dict]:
    """One dict per entry: the index record plus ``status`` ("ok" or "broken") and ``error``."""
    lib.check()
    rows = []
    for e in lib.entries:
        rows.append({**e.record, "id": e.id, "status": "ok" if e.ok else "broken", "error": e.error})
    return rows


def _basin_text(rec: dict, axis: str, scale: float) -> str:
    hw = ((rec.get("basin") or {}).get("half_widths") or {}).get(axis)
    if not hw:
        return "—"

    def side(key):
        v = hw.get(key)
        return "—" if v is None else ("" if hw.get(f"{key}_bounded", True) else "≥") + f"{scale * v:+.3g}"

    return f"{side('minus')}…{side('plus')}"


def table_text(lib, rows: list[dict]) -> str:
    lines = [
        f"library {lib.root}: {len(rows)} entries ({sum(r['status'] == 'ok' for r in rows)} usable), "
        f"{lib.impact} impact, robot parameters {lib.robot_params_hash}",
        f"{'id':<28} {'step [m]':>8} {'speed [m/s]':>11} {'T_tot [s]':>9} {'CoT':>7} {'θ̇0':>8} "
        f"{'deg':>3} {'N':>3}  {'basin θ̇0 [rad/s]':<17} {'floor [mm]':<12}",
    ]
    for r in rows:
        if r["status"] != "ok":
            lines.append(f"{r['id']:<28} broken: {r['error']}")
            continue
        lines.append(
            f"{r['id']:<28} {r['step_length']:>8.4f} {r['speed']:>11.4f} {r['T_tot']:>9.4f} "
            f"{r['cost_of_transport']:>7.3f} {r['thetadot0']:>8.4f} {r['degree']:>3} {r['samples']:>3}  "
            f"{_basin_text(r, 'thetadot', 1.0):<17} {_basin_text(r, 'floor', 1000.0):<12}"
        )
    return "\n".join(lines)


def cmd_show(args) -> int:
    from .store import LibraryError, load_library

    try:
        lib = load_library(args.library)
    except LibraryError as err:
        raise _error(str(err)) from None
    rows = show_rows(lib)
    if args.plot:
        from .plot import library_figure

        library_figure([r for r in rows if r["status"] == "ok"], path=args.plot)
    if args.json:
        out = {
            "library": str(lib.root),
            "impact": lib.impact,
            "robot_params_hash": lib.robot_params_hash,
            "entries": rows,
            "usable": sum(r["status"] == "ok" for r in rows),
            "broken": sum(r["status"] != "ok" for r in rows),
        }
        if args.plot:
            out["plot"] = str(args.plot)
        print(json.dumps(out))
    else:
        print(table_text(lib, rows))
        if args.plot:
            print(f"wrote {args.plot}")
    return 0


def cmd_closedloop_library(args) -> int:
    """``semiquad closedloop --library LIB …``: a switching run (library.switching.run_library)."""
    import numpy as np

    from ..control.cli import parse_errors
    from .store import LibraryError, load_library
    from .switching import run_library

    reject_single_gait_flags(args)
    if args.cycles < 1:
        raise _error(f"--cycles must be >= 1, got {args.cycles}")
    if args.floor is not None and not (np.isfinite(args.floor) and abs(args.floor) < 0.5):
        raise _error(f"--floor must be a finite height below 0.5 m in magnitude, got {args.floor}")
    if not 0.0 <= args.hysteresis < 1.0:
        raise _error(f"--hysteresis must be in [0, 1), got {args.hysteresis}")
    if not 0.0 <= args.basin_margin < 1.0:
        raise _error(f"--basin-margin must be in [0, 1), got {args.basin_margin}")
    if not args.basin_unmeasured >= 0.0:
        raise _error(f"--basin-unmeasured must be >= 0, got {args.basin_unmeasured}")
    if args.lookahead_cycles is not None and args.decide != "predict":
        raise _error("--lookahead-cycles needs --decide predict")
    errors = parse_errors(args.error)
    try:
        lib = load_library(args.library)
        if args.impact is not None and args.impact != lib.impact:
            raise LibraryError(f"--impact {args.impact} differs from the library's impact mode {lib.impact}")
        out = run_library(
            lib, args.start, errors, args.floor, args.cycles, args.speed_schedule,
            hysteresis=args.hysteresis, margin=args.basin_margin, decide=args.decide,
            decide_at_start=not args.no_start_decision, lift_off_contact=args.lift_off_contact,
            law=args.law, contact_aware=not args.no_contact_aware, unmeasured=args.basin_unmeasured,
            lookahead=3 if args.lookahead_cycles is None else args.lookahead_cycles,
        )  # fmt: skip
    except LibraryError as err:
        raise _error(str(err)) from None
    out["law"] = args.law
    out["contact_aware"] = not args.no_contact_aware and args.law not in ("pd", "open")
    if args.plot:
        from .plot import speed_figure

        speed_figure(out, path=args.plot)
        out["plot"] = str(args.plot)
    if args.json:
        print(json.dumps(out))
        return 0
    err = ", ".join(f"{k}={v:+g}" for k, v in errors.items()) or "none"
    print(
        f"library {out['library']} ({out['library_size']} gaits, {out['impact']} impact), start {out['start']}, "
        f"errors {err}" + (f", floor bump {args.floor:+g} m" if args.floor is not None else "")
    )
    print(
        f"  {'survived' if out['survived'] else 'FELL'}: {out['cycles_completed']}/{args.cycles} cycles"
        + ("" if out["survived"] else f" (status {out['status']}, phase {out['failed_phase']})")
        + f"; {len(out['switches'])} switches; max |τ| {out['max_abs_torque']:.2f} N m"
    )
    for rec in (out["start_decision"] or {}).get("lookahead", []):
        print(
            f"  look-ahead {rec['id']}: "
            + (f"survives, ‖x⊥‖ {rec['transverse_error']:.3g}" if rec["survived"] else rec["status"])
        )
    for s in out["switches"]:
        print(f"  phase {s['phase']}: {s['from']} → {s['to']} ({s['reason']})")
    for row in out["per_cycle"]:
        cmd = f", command {row['commanded_speed']:.4f}" if "commanded_speed" in row else ""
        print(
            f"  cycle {row['cycle']:>3}: {'/'.join(dict.fromkeys(row['gaits']))}, speed {row['speed']:.4f} m/s{cmd}, "
            f"‖x⊥‖ {row['transverse_error']:.4g}"
        )
    if args.plot:
        print(f"wrote {args.plot}")
    return 0


def cmd_build(args) -> int:
    from .build import MARGIN_FLAGS, build_library

    margins = {name: getattr(args, name) for name in MARGIN_FLAGS}
    try:
        out = build_library(
            args.library, args.step_lengths, args.per_step, args.starts, args.seed, args.order,
            args.objective, margins, args.workers,
            log=lambda msg: print(msg, file=sys.stderr, flush=True),
            rank_errors=args.rank_errors, rank_floor=args.rank_floor,
        )  # fmt: skip
    except ValueError as err:
        raise _error(str(err)) from None
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"library {out['library']}: {len(out['added'])} gaits added ({', '.join(out['added']) or 'none'})"
        )
        for f in out["failed"]:
            print(
                f"  step {f['step_length']:g} m{'' if f['gait'] is None else ', ' + f['gait']}: {f['error']}"
            )
    return 0 if out["added"] else 2


def _extend_closedloop(sub) -> None:
    """`closedloop --library LIB`: the closedloop parser of control/cli.py takes the library's
    flags, its GAIT and --controller become optional (one or the other is required)."""
    p = sub.choices.get("closedloop")
    if p is None:
        return
    for action in p._actions:
        if action.dest == "file":
            action.nargs, action.required, action.default = "?", False, None
        elif action.dest == "controller":
            action.required = False
    single = p.get_default("func")
    p.add_argument(
        "--library",
        default=None,
        metavar="LIB",
        help="run a gait library under its switching supervisor instead of one gait (docs/library.md)",
    )
    p.add_argument(
        "--start",
        default=None,
        metavar="GAIT_ID",
        help="with --library: the gait at the start (default the first)",
    )
    p.add_argument(
        "--speed-schedule",
        default=None,
        metavar="0:V1,C:V2,…",
        help="with --library: commanded speed [m/s] from cycle C on; the gait nearest it whose basin holds the state",
    )
    p.add_argument(
        "--hysteresis",
        type=float,
        default=0.2,
        help="with --library: leave a gait for a nearer orbit only by this fraction (default 0.2)",
    )
    p.add_argument(
        "--basin-margin",
        type=float,
        default=0.0,
        help="with --library: shrink the measured basins by this fraction (default 0)",
    )
    p.add_argument(
        "--basin-unmeasured",
        type=float,
        default=float("inf"),
        metavar="BOUND",
        help="with --library: a basin holds a state only if its error on the axes the gait's robustness "
        "grid did not measure is within ±BOUND (default: unbounded, only the measured axes count)",
    )
    p.add_argument(
        "--decide",
        choices=("impact", "phase", "cycle", "predict"),
        default="impact",
        help="with --library: decide at each impact (default), each phase end, or the closing impact only "
        "(by basins and distances); or 'predict': at the start, by running each gait's closed loop "
        "--lookahead-cycles cycles from the start state, the chosen gait then kept",
    )
    p.add_argument(
        "--lookahead-cycles",
        type=int,
        default=None,
        metavar="N",
        help="with --library --decide predict: cycles of each gait's look-ahead (default 3)",
    )
    p.add_argument(
        "--no-start-decision", action="store_true", help="with --library: no decision from the initial state"
    )
    p.add_argument(
        "--plot", default=None, metavar="FILE.png", help="with --library: speed per cycle against the command"
    )

    def dispatch(args) -> int:
        if args.library is not None:
            return cmd_closedloop_library(args)
        for flag, value in (
            ("--start", args.start),
            ("--speed-schedule", args.speed_schedule),
            ("--plot", args.plot),
        ):
            if value is not None:
                raise _error(f"{flag} needs --library LIB")
        if args.file is None or args.controller is None:
            raise _error("GAIT and --controller CTRL are required (or --library LIB)")
        return single(args)

    p.set_defaults(func=dispatch)


def register(sub) -> None:
    from ..cli import GAIT_FILE_HELP

    _extend_closedloop(sub)

    p = sub.add_parser("library", help="a library of gaits with their controllers (add, build, show)")
    lsub = p.add_subparsers(dest="library_command", required=True)
    a = lsub.add_parser("add", help="copy a gait and its controller into a library (created if absent)")
    a.add_argument("library", metavar="LIB", help="the library directory (LIB/library.json is its index)")
    a.add_argument("file", metavar="GAIT", help=GAIT_FILE_HELP)
    a.add_argument(
        "--controller",
        required=True,
        help="the gait's controller directory (`semiquad control GAIT --out CTRL`)",
    )
    a.add_argument("--id", default=None, help="the entry's id (default the gait's id)")
    a.add_argument(
        "--gait-id", default=None, help="the gait inside a multi-gait file (default the controller's gait)"
    )
    a.add_argument(
        "--robustness",
        default=None,
        metavar="FILE",
        help="a `semiquad robustness --save FILE` result: its basin half-widths go into the index "
        "(default: the gait's or the controller's own robustness block, if any)",
    )
    a.add_argument("--json", action="store_true", help="print the new index entry as JSON")
    a.set_defaults(func=cmd_add)
    b = lsub.add_parser(
        "build",
        help="fill a library: a realisable search per step length, its K most robust gaits with "
        "their controllers and basins (semiquad design --rank robustness), each added",
    )
    b.add_argument("library", metavar="LIB", help="the library directory (created if absent)")
    b.add_argument(
        "--step-lengths", type=float, nargs="+", required=True, metavar="D", help="step lengths [m]"
    )
    b.add_argument(
        "--per-step", type=int, default=4, metavar="K", help="gaits kept per step length (default 4)"
    )
    b.add_argument("--starts", type=int, default=32, help="random starts per step length (default 32)")
    b.add_argument("--seed", type=int, default=0, help="random seed of the starts (default 0)")
    b.add_argument("--order", type=int, default=3, help="Bezier degree (default 3)")
    b.add_argument("--objective", choices=("energy", "speed", "torque", "mixed"), default="energy")
    b.add_argument("--workers", type=int, default=None, help="worker processes of the search and ranking")
    for flag, meta in (
        ("--lift-off-margin", "M/S"), ("--friction-margin", "F"), ("--torque-headroom", "FRACTION"),
        ("--normal-force-margin", "N"), ("--clearance-margin", "M"), ("--joint-height-margin", "M"),
        ("--joint-speed-limit", "RAD_S"),
    ):  # fmt: skip
        b.add_argument(flag, type=float, default=None, metavar=meta, help="as for `semiquad design`")
    b.add_argument(
        "--rank-errors", nargs="+", default=None, metavar="NAME=LO:HI:N",
        help="the ranking's error axes, as `semiquad design --rank-errors` (default the robustness grid's)",
    )  # fmt: skip
    b.add_argument(
        "--rank-floor",
        default=None,
        metavar="LO:HI:N|none",
        help="the ranking's floor steps, as `semiquad design --rank-floor`",
    )
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.set_defaults(func=cmd_build)
    s = lsub.add_parser("show", help="the library's gaits as a table (and a figure)")
    s.add_argument("library", metavar="LIB", help="the library directory")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument(
        "--plot",
        default=None,
        metavar="FILE.png",
        help="figure: step length against speed, colour the cost of transport, size the θ̇0 basin",
    )
    s.set_defaults(func=cmd_show)
