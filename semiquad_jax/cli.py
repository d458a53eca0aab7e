"""Command line: ``semiquad simulate | design | control | closedloop | demo | library``.

The library modules have no side effects; this thin entry point parses arguments, turns on
JAX's persistent compilation cache (compiles of 10–40 s are then paid once per machine) and
prints readable summaries or JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from pathlib import Path

from .summary import simulate_summary

__all__ = ["main", "simulate_summary"]


# The help of every command's gait-file argument (the short names are resolved in gait.py).
GAIT_FILE_HELP = (
    "gait JSON (our format or the thesis format), or a gait that ships with the package: "
    "thesis:ID (a published gait, e.g. thesis:2_velocity_small) or bundled:NAME (semiquad_jax/data/NAME.json)"
)


class CliError(Exception):
    """A user error: printed as one line, exit code 2."""


def _enable_cache() -> None:
    import jax

    cache = os.environ.get("SEMIQUAD_JAX_CACHE", str(Path.home() / ".cache" / "semiquad_jax" / "xla"))
    try:
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    except Exception:  # noqa: BLE001 - the cache is an optimisation only
        pass


def _load(path: str, gait_id: str | None):
    from .gait import load_gait

    try:
        return load_gait(path, gait_id)
    except (ValueError, KeyError, TypeError) as err:
        raise CliError(str(err)) from None


def _print_summary(out: dict) -> None:
    from .metrics import MARGIN_KEYS, MARGIN_UNITS
    from .summary import contact_line

    print(f"gait {out['id']} (degree {out['degree']}, {out['impact']} impact): {out['message']}")
    if out["status"] != "ok":
        print(
            f"  failed in phase {out['failed_phase']}: {out['status']} (metrics of a failed cycle are not reported)"
        )

    def num(key, spec, scale=1.0):
        v = out.get(key)
        return "—" if v is None else format(scale * v, spec)

    def seq(key):
        v = out.get(key)
        return "—" if v is None else ", ".join(f"{t:.4f}" for t in v)

    def joint_speeds():
        v = out.get("max_joint_speed")
        return "—" if v is None else ", ".join(f"{k} {s:.2f}" for k, s in v.items()) + " rad/s"

    per = out.get("periodicity_residual") or {}
    rows = [
        ("cycle time T_tot", f"{num('T_tot', '.4f')} s  (phases {seq('phase_times')})"),
        (
            "periodicity residual",
            f"Δθ = {per.get('theta', float('nan')):.3e} rad, "
            f"Δθ̇ = {per.get('thetadot', float('nan')):.3e} rad/s",
        ),
        ("max |torque|", f"{num('max_abs_torque', '.2f')} N m"),
        ("max joint speed", joint_speeds()),
        ("min swing-foot clearance", f"{num('min_clearance', '.2f', 1000.0)} mm"),
        ("step length", f"{num('step_length', '.4f')} m"),
        ("speed / Froude", f"{num('speed', '.4f')} m/s / {num('froude', '.4f')}"),
        ("cost of transport", f"{num('cost_of_transport', '.4f')} (positive work)"),
        ("∫‖τ‖²dt / d", f"{num('torque_squared_per_distance', '.1f')} N² m s"),
        ("θ̇ after impacts", f"{seq('thetadot_after_impacts')} rad/s"),
        ("impact invariance residual", f"{num('invariance_residual', '.3e')} rad/s (0: HZD-invariant)"),
        ("feasible / realisable", f"{out['feasible']} / {out['realisable']}"),
    ]
    for name, value in rows:
        print(f"  {name:<26} {value}")
    margins = out.get("margins")
    if margins:
        cells = []
        for key in MARGIN_KEYS:
            v = margins[key]
            unit = MARGIN_UNITS[key]
            cells.append(f"{key} " + ("—" if v is None else f"{v:+.4g}" + (f" {unit}" if unit else "")))
        print(f"  {'margins (> 0: inside)':<26} " + ", ".join(cells))
    if out["status"] == "ok" and out.get("min_clearance") is not None and out["min_clearance"] < 0:
        print(
            f"  warning: the swing foot dips {-1000.0 * out['min_clearance']:.3f} mm below the floor "
            f"(within the floor tolerance {1000.0 * out['floor_tolerance']:.3g} mm, so the cycle is kept)"
        )
    if "full" in out:
        f = out["full"]
        if f.get("status") == "skipped":
            print(f"  full model: skipped ({f['reason']})")
        else:
            per = ", ".join(f"{v:.2e}" for v in f["periodicity_residual_norm_per_cycle"])
            print(
                f"  full model (constraint PD): {f['status']}, {f['cycles_completed']}/{f['cycles']} cycles, "
                f"T_tot {f['T_tot']:.4f} s, max |τ| {f['max_abs_torque']:.2f} N m, |x − x0| after each cycle: {per}"
            )
            if f["lift_off_contact"]:
                print("  " + contact_line(f["contacts"]))
            else:
                print("  lift-off contact: off (--no-lift-off-contact)")


def _print_table(rows: list) -> None:
    """One line per gait of a multi-gait file."""
    print(f"{'id':<22} {'status':<20} {'T_tot [s]':>10} {'Δθ̇ [rad/s]':>14}  feasible / realisable")
    for r in rows:
        if r["status"] == "invalid":
            print(f"{r['id']:<22} {'invalid':<20} {'—':>10} {'—':>14}  —   ({r['message']})")
            continue
        status = r["status"] if r["status"] == "ok" else f"{r['status']} (ph {r['failed_phase']})"
        t_tot = "—" if r.get("T_tot") is None else f"{r['T_tot']:.4f}"
        per = r["periodicity_residual"]["thetadot"]
        per = "—" if per is None or r["status"] != "ok" else f"{per:+.1e}"
        flags = f"{r['feasible']} / {r['realisable']}"
        if r["status"] == "ok" and r.get("min_clearance") is not None and r["min_clearance"] < 0:
            flags += f"   (swing foot dips {-1000.0 * r['min_clearance']:.2f} mm, within ε)"
        print(f"{r['id']:<22} {status:<20} {t_tot:>10} {per:>14}  {flags}")


def cmd_simulate(args) -> int:
    from .summary import simulate_file

    if args.cycles < 1:
        raise CliError(f"--cycles must be >= 1, got {args.cycles}")
    try:
        out = simulate_file(
            args.file,
            args.id,
            args.impact,
            args.full,
            args.cycles,
            lift_off_contact=args.lift_off_contact,
            floor_tolerance=args.floor_tolerance,
        )
    except (ValueError, KeyError, TypeError) as err:
        raise CliError(str(err)) from None
    if args.json:
        print(json.dumps(out))
    elif isinstance(out, list):
        _print_table(out)
    else:
        _print_summary(out)
    return 0


def add_lift_off_flags(p) -> None:
    """--no-lift-off-contact (and the old --lift-off-contact, now the default, accepted as a no-op)."""
    p.add_argument(
        "--no-lift-off-contact",
        dest="lift_off_contact",
        action="store_false",
        help="turn off the floor's contact at a lifting foot (default on: a lifting foot that starts "
        "moving into the floor is stopped by an inelastic contact impulse; off, such a start fails "
        "as foot_through_floor)",
    )
    p.add_argument(
        "--lift-off-contact",
        dest="lift_off_contact",
        action="store_true",
        help="the default; accepted so that older scripts keep working",
    )
    p.set_defaults(lift_off_contact=True)


def build_parser(extra: bool = True) -> argparse.ArgumentParser:
    """The parser of every command; without `extra`, of ``simulate`` only (the design, control,
    demo and engine layers, whose modules import diffrax, optax, cvxpy and mujoco, are then not
    imported)."""
    parser = argparse.ArgumentParser(prog="semiquad", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("simulate", help="simulate one gait cycle and print its metrics")
    p.add_argument("file", help=GAIT_FILE_HELP)
    p.add_argument(
        "--id",
        default=None,
        help="gait id inside the file (default: every gait of a multi-gait file, one line each)",
    )
    p.add_argument(
        "--impact",
        choices=("rigid", "thesis"),
        default="rigid",
        help="impact model: rigid (physical, default) or thesis (velocity-preserving)",
    )
    p.add_argument("--full", action="store_true", help="also run the 10-state model under constraint control")
    p.add_argument("--cycles", type=int, default=3, help="cycles of the --full run (default 3)")
    p.add_argument(
        "--floor-tolerance",
        type=float,
        default=None,
        metavar="M",
        help="how far [m] the swing foot may dip below the floor before the cycle fails "
        "(thesis default 0.01, the thesis's ε; rigid default and maximum 1e-6, numerical)",
    )
    add_lift_off_flags(p)
    p.add_argument("--json", action="store_true", help="print one JSON object (a list for a multi-gait file)")
    p.set_defaults(func=cmd_simulate)

    if extra:
        for register in _extra_commands():
            register(sub)
    return parser


def _extra_commands():
    """Sub-commands of the design, control and demo layers (registered if importable)."""
    registers = []
    for module, name in (
        ("semiquad_jax.design.cli", "register"),
        ("semiquad_jax.control.cli", "register"),
        ("semiquad_jax.demo", "register"),
        ("semiquad_jax.engine.cli", "register"),
        ("semiquad_jax.library.cli", "register"),
    ):
        try:
            mod = __import__(module, fromlist=[name])
        except ImportError:
            continue
        registers.append(getattr(mod, name))
    return registers


# A grid range that starts below zero ("-0.01:0.01:9") is not a number to argparse, which would
# take it for an option: after these flags it is joined to its flag ("--floor=-0.01:0.01:9").
_RANGE_FLAGS = ("--floor", "--rank-floor")
_NEGATIVE_RANGE = re.compile(r"^-\d*\.?\d+(e-?\d+)?:")


def _join_negative_ranges(argv: list) -> list:
    out, i = [], 0
    while i < len(argv):
        if argv[i] in _RANGE_FLAGS and i + 1 < len(argv) and _NEGATIVE_RANGE.match(argv[i + 1]):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def main(argv=None) -> int:
    argv = _join_negative_ranges(sys.argv[1:] if argv is None else list(argv))
    # `simulate` is parsed by the core parser alone: building the others' would import their layers.
    parser = build_parser(extra=not argv or argv[0] != "simulate")
    args = parser.parse_args(argv)
    _enable_cache()
    try:
        return int(args.func(args) or 0)
    except CliError as err:
        print(f"semiquad {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
