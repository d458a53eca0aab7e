"""Command line: ``semiquad simulate | design | control | closedloop | demo``.

The library modules have no side effects; this thin entry point parses arguments, turns on
JAX's persistent compilation cache (compiles of 10–40 s are then paid once per machine) and
prints readable summaries or JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

__all__ = ["main"]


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


def _config(impact: str):
    """The simulator of record for verification: tight tolerances, so that the 1e-9 periodicity
    test of a feasible gait measures the gait, not the solver."""
    from .hybrid import SimConfig

    return SimConfig.for_impact(impact, rtol=1e-12, atol=1e-12)


def simulate_summary(
    gait, impact: str = "rigid", full: bool = False, cycles: int = 1, lift_off_contact: bool = False
) -> dict:
    """Simulate a gait (reduced model; optionally the full model under constraint control for
    `cycles` cycles from the nominal start, with the 10-state periodicity residual of each cycle;
    `lift_off_contact`: the full model's complementary contact of the lifting foot, see
    :func:`~semiquad_jax.full.simulate_full`)."""
    import jax.numpy as jnp
    import numpy as np

    from .full import ConstraintPD, nominal_start, simulate_full
    from .hybrid import simulate_reduced
    from .metrics import gait_metrics, metrics_to_json

    config = _config(impact)
    sol = simulate_reduced(gait, config=config)
    out = metrics_to_json(gait_metrics(sol))
    out = {"id": gait.name, "impact": impact, "degree": gait.degree, **out}
    if full:
        if out["status"] != "ok":
            out["full"] = {"status": "skipped", "reason": "the reduced cycle failed"}
        else:
            x0 = nominal_start(sol)
            fs = simulate_full(
                sol, x0, ConstraintPD(), config=config, cycles=cycles, lift_off_contact=lift_off_contact
            )
            final = np.asarray(fs.x_final)
            # State at the start of every completed cycle (after its closing impact).
            starts = np.asarray(fs.x_start)[4::4]
            per_cycle = [float(np.linalg.norm(x - np.asarray(x0))) for x in starts] + [
                float(np.linalg.norm(final - np.asarray(x0)))
            ]
            out["full"] = {
                "status": "ok" if int(fs.status) == 0 else _status_name(fs.status),
                "failed_phase": int(fs.failed_phase) or None,
                "cycles": int(cycles),
                "lift_off_contact": bool(lift_off_contact),
                "cycles_completed": int(fs.cycles_completed),
                "T_tot": float(jnp.sum(fs.duration[:4])),
                "phase_times": np.asarray(fs.duration).tolist(),
                "max_abs_torque": float(fs.max_abs_torque),
                "periodicity_residual_state": (final - np.asarray(x0)).tolist(),
                "periodicity_residual_norm": float(np.linalg.norm(final - np.asarray(x0))),
                "periodicity_residual_norm_per_cycle": per_cycle[: int(fs.cycles_completed)],
            }
    return out


def _status_name(code) -> str:
    from .hybrid import Status

    return Status(int(code)).name.lower()


def _print_summary(out: dict) -> None:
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

    per = out.get("periodicity_residual") or {}
    rows = [
        ("cycle time T_tot", f"{num('T_tot', '.4f')} s  (phases {seq('phase_times')})"),
        (
            "periodicity residual",
            f"Δθ = {per.get('theta', float('nan')):.3e} rad, "
            f"Δθ̇ = {per.get('thetadot', float('nan')):.3e} rad/s",
        ),
        ("max |torque|", f"{num('max_abs_torque', '.2f')} N m"),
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


def cmd_simulate(args) -> int:
    gait = _load(args.file, args.id)
    if args.cycles < 1:
        raise CliError(f"--cycles must be >= 1, got {args.cycles}")
    out = simulate_summary(gait, args.impact, args.full, args.cycles)
    if args.json:
        print(json.dumps(out))
    else:
        _print_summary(out)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="semiquad", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("simulate", help="simulate one gait cycle and print its metrics")
    p.add_argument("file", help="gait JSON (our format or the thesis format)")
    p.add_argument("--id", default=None, help="gait id inside the file (default: the first)")
    p.add_argument(
        "--impact",
        choices=("rigid", "thesis"),
        default="rigid",
        help="impact model: rigid (physical, default) or thesis (velocity-preserving)",
    )
    p.add_argument("--full", action="store_true", help="also run the 10-state model under constraint control")
    p.add_argument("--cycles", type=int, default=3, help="cycles of the --full run (default 3)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_simulate)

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
    ):
        try:
            mod = __import__(module, fromlist=[name])
        except ImportError:
            continue
        registers.append(getattr(mod, name))
    return registers


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _enable_cache()
    try:
        return int(args.func(args) or 0)
    except CliError as err:
        print(f"semiquad {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
