"""Sub-command ``semiquad library add | show`` (registered by semiquad_jax.cli).

``library add LIB GAIT --controller CTRL [--id ID]``: copy a gait and its controller into LIB
(created if absent) and index them (library.store.add_entry).

``library show LIB [--json] [--plot FILE.png]``: the index as a table (every entry's files read;
a broken entry is listed with its reason), optionally the figure of the gaits by speed and step
length (library.plot.library_figure).
"""

from __future__ import annotations

import json

__all__ = ["register", "cmd_add", "cmd_show", "show_rows", "table_text"]


def _error(msg: str):
    from ..control.cli import _cli_error

    return _cli_error()(msg)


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


def register(sub) -> None:
    from ..cli import GAIT_FILE_HELP

    p = sub.add_parser("library", help="a library of gaits with their controllers (add, show)")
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
