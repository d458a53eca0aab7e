"""Sub-commands ``semiquad control`` and ``semiquad closedloop`` (registered by semiquad_jax.cli).

``control GAIT.json --out CTRL``: polish θ̇0 of the gait to the fixed point of the reduced return
map, linearise the orbit transversally, compute the open-loop multipliers, the periodic Riccati
reference, the SDP gain (plus one polishing sweep), a constant gain and the pointwise LQR, check
each gain's closed-loop spectral radius and write CTRL/controller.json (everything needed to rebuild
the transverse model and the TransverseFeedback laws) and CTRL/summary.txt.

``closedloop GAIT.json --controller CTRL``: run the full model under one of those laws (or the
constraint PD / open loop) from the nominal start plus errors, optionally over a bump in the floor.

``robustness GAIT.json --controller CTRL``: the same closed loop over a whole grid of initial errors
and floor steps in one batched run (control.robustness): the basin's half-widths per axis, the
surviving fraction, a survival map.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

__all__ = [
    "register",
    "polish_periodic",
    "build_controller",
    "load_controller",
    "cmd_control",
    "cmd_closedloop",
    "cmd_robustness",
    "robustness_run",
    "parse_errors",
    "LAWS",
]

from .controller import (  # noqa: F401  (re-exported: the CLI's names of the library's)
    DEFAULT_GRADING,
    FORMAT,
    GAIN_LAWS,
    LAWS,
    ControllerError,
    polish_periodic,
    resolve_law_name,
)
from .controller import build_controller as _build_controller
from .controller import load_controller as _load_controller
from .controller import make_law as _make_law


def _cli_error():
    """semiquad_jax.cli.CliError (that of __main__ when run as ``python -m semiquad_jax.cli``)."""
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    if spec is not None and spec.name == "semiquad_jax.cli" and hasattr(main, "CliError"):
        return main.CliError
    from ..cli import CliError

    return CliError


def _as_cli_error(fn, *args, **kwargs):
    """`fn(*args, **kwargs)`, a ControllerError raised as the CLI's one-line error."""
    try:
        return fn(*args, **kwargs)
    except ControllerError as err:
        raise _cli_error()(str(err)) from None


def build_controller(gait, impact: str = "thesis", **kwargs):
    """:func:`.controller.build_controller`, its ControllerError as the CLI's one-line error."""
    return _as_cli_error(_build_controller, gait, impact, **kwargs)


def load_controller(path):
    """:func:`.controller.load_controller`, its ControllerError as the CLI's one-line error."""
    return _as_cli_error(_load_controller, path)


def _basis_text(s: dict) -> str:
    if s.get("sdp_basis", "legendre") == "legendre":
        return f"Legendre degree {s['sdp_degree']}"
    return f"{s['sdp_basis_functions']} cubic B-splines/phase, grading {s['sdp_grading']:g}"


def _summary_text(s: dict) -> str:
    lines = [
        f"controller for gait {s['id']} ({s['impact']} impact)",
        f"  θ̇0 {s['thetadot0_input']:.8f} → {s['thetadot0']:.10f} rad/s (periodicity residual "
        f"{s['periodicity_residual_thetadot']:.2e})",
        "  open-loop |multipliers|: " + ", ".join(f"{m:.4g}" for m in s["multipliers_open_loop_abs"]),
        "  closed-loop spectral radius:",
    ]
    for name, key in (
        ("open loop", "open_loop"),
        ("reference (periodic Riccati)", "reference"),
        ("SDP", "sdp"),
        (f"SDP + {s.get('sdp_polish_sweeps', 1)} polishing sweep(s)", "sdp_polished"),
        ("pointwise LQR", "lqr"),
        ("constant gain", "constant"),
    ):
        lines.append(f"    {name:<30} {s['spectral_radius_' + key]:.6g}")
    placement = s.get("constant_gain_placement")
    if placement:
        lines.append(
            "  constant gain (a comparison only): poles of A(0) + B(0)K placed at −6…−10 to "
            f"{placement['max_pole_error']:.1e}"
            + (
                ""
                if placement["converged"]
                else " (scipy's place_poles stopped its robustness iteration early: the poles are placed, "
                "the eigenvectors are less well conditioned than it aims for)"
            )
        )
    sec = s["seconds"]
    lines += [
        f"  Riccati: {s['riccati_sweeps']} sweeps, residual {s['riccati_residual']:.2e}, {sec['reference']:.1f} s",
        f"  SDP: {s['sdp_variables']} variables, {s['sdp_cones']} PSD cones ({_basis_text(s)}, "
        f"{s['sdp_lmi_samples']} LMI samples/phase), {s['sdp_status']}, build {s['sdp_build_seconds']:.1f} s, "
        f"solve {s['sdp_solve_seconds']:.1f} s; polish sweep residual {s['sdp_polished_residual']:.2e} "
        f"({sec['sdp_polish_sweep']:.1f} s)",
        f"  linearisation {sec['linearise']:.1f} s, pointwise LQR {sec['lqr']:.2f} s, constant {sec['constant']:.3f} s",
    ]
    if "riccati_residual_reference_dense" in s:
        lines += [
            f"  dense check ({s['dense_grid_factor']}x the SDP's LMI samples, {s['dense_grid_points_per_phase']} points/phase, "
            f"{sec.get('dense_check', 0.0):.1f} s):",
            f"    Riccati residual, max (median): reference {s['riccati_residual_reference_dense']:.2e} "
            f"({s['riccati_residual_reference_dense_median']:.1e}), SDP {s['riccati_residual_sdp_dense']:.2e} "
            f"({s['riccati_residual_sdp_dense_median']:.1e})",
            f"      normalised as {s['riccati_residual_normalisation']}",
            f"    SDP LMI min eigenvalue: at the samples {s['lmi_min_eigenvalue_samples']:.3g} (relative "
            f"{s['lmi_min_eigenvalue_samples_relative']:.1e}), dense {s['lmi_min_eigenvalue_dense']:.3g} (relative "
            f"{s['lmi_min_eigenvalue_dense_relative']:.1e}; violated at {100 * s['lmi_violated_fraction_dense']:.0f}% "
            "of points)",
            "    jump LMI min eigenvalues: " + ", ".join(f"{v:.3g}" for v in s["jump_lmi_min_eigenvalue"]),
        ]
    lines += _choice_text(s)
    return "\n".join(lines)


def _choice_text(s: dict) -> list[str]:
    """The weights the controller was computed with (and how they were chosen), its default law."""
    lines = []
    sel = s.get("weight_selection")
    if sel:
        lines.append(
            f"  weights: {sel['chosen']} {tuple(sel['weights'])} (q_I, q_y, q_ydot, r), {sel['reason']}:"
        )
        for name, c in sel["candidates"].items():
            hw = c["half_widths"]
            parts = []
            for axis, unit, scale in (("thetadot", "rad/s", 1.0), ("floor", "mm", 1000.0)):
                if axis in hw:
                    parts.append(
                        f"{axis} {scale * hw[axis]['minus']:+.3g} … {scale * hw[axis]['plus']:+.3g} {unit}"
                    )
            lines.append(
                f"    {name:<7} {tuple(c['weights'])}: {', '.join(parts)}, surviving {c['surviving_fraction']:.2f} "
                f"({c['seconds']:.1f} s)"
            )
    elif s.get("weights_diagonal"):
        lines.append(f"  weights: {tuple(s['weights_diagonal'])} (q_I, q_y, q_ydot, r), given")
    if s.get("stance_limits"):
        mu, n_min = s["stance_limits"]
        lines.append(f"  gain laws contact-aware: friction ratio <= {mu:g}, normal force >= {n_min:g} N")
    if s.get("default_law"):
        lines.append(f"  default law: {s['default_law_reason']}")
    return lines


def cmd_control(args) -> int:
    from ..cli import _load

    gait = _load(args.file, args.id)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise _cli_error()(f"--out {out} exists and is not a directory")
    if args.samples < 4:
        raise _cli_error()(f"--samples must be >= 4, got {args.samples}")
    log = (lambda msg: None) if args.json else (lambda msg: print(msg, flush=True))
    if args.sdp_functions < 4:
        raise _cli_error()(f"--sdp-functions must be >= 4, got {args.sdp_functions}")
    if args.sdp_degree < 1:
        raise _cli_error()(f"--sdp-degree must be >= 1, got {args.sdp_degree}")
    if args.sdp_grading is not None and not (
        np.isfinite(args.sdp_grading) and 0.0 <= args.sdp_grading <= 6.0
    ):
        raise _cli_error()(f"--sdp-grading must be in [0, 6], got {args.sdp_grading}")
    if args.sdp_samples is not None:
        low, high = (
            (args.sdp_functions, 1000) if args.sdp_basis == "bspline" else (args.sdp_degree + 1, args.samples)
        )
        if not low <= args.sdp_samples <= high:
            raise _cli_error()(
                f"--sdp-samples must be in [{low}, {high}] for the {args.sdp_basis} basis, "
                f"got {args.sdp_samples}"
            )
    weights = None if args.weights is None else parse_weights(args.weights)
    summary, data, *_ = build_controller(
        gait,
        args.impact,
        samples=args.samples,
        log=log,
        sdp_basis=args.sdp_basis,
        sdp_functions=args.sdp_functions,
        sdp_degree=args.sdp_degree,
        sdp_samples=args.sdp_samples,
        sdp_grading=args.sdp_grading,
        polish_sweeps=args.polish_sweeps,
        weights=weights,
        contact_aware=not args.no_contact_aware,
    )
    out.mkdir(parents=True, exist_ok=True)
    (out / "controller.json").write_text(json.dumps(data))
    text = _summary_text(summary)
    (out / "summary.txt").write_text(text + "\n")
    summary["controller"] = str(out / "controller.json")
    if args.json:
        print(json.dumps(summary))
    else:
        print(text)
        print(f"wrote {out / 'controller.json'} and {out / 'summary.txt'}")
    return 0


def parse_weights(values):
    """riccati.Weights from (q_I, q_y, q_ẏ, r), each finite and > 0 (CliError otherwise)."""
    from .riccati import Weights

    names = ("Q_I", "Q_Y", "Q_YDOT", "R")
    for name, v in zip(names, values, strict=True):
        if not (np.isfinite(v) and v > 0):
            raise _cli_error()(f"--weights {name} must be finite and > 0, got {v}")
    q_i, q_y, q_ydot, r = (float(v) for v in values)
    return Weights(q=np.diag([q_i] + [q_y] * 4 + [q_ydot] * 4), r=r * np.eye(4))  # Q_J: the default 0


def parse_errors(items) -> dict:
    """{name: value} from NAME=VALUE strings; CliError on unknown names or malformed values."""
    from ..full import ERROR_NAMES

    errors = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep:
            raise _cli_error()(f"--error {item!r}: expected NAME=VALUE")
        if name not in ERROR_NAMES:
            raise _cli_error()(f"--error {item!r}: unknown name {name!r}; allowed: {', '.join(ERROR_NAMES)}")
        try:
            v = float(value)
        except ValueError:
            raise _cli_error()(f"--error {item!r}: {value!r} is not a number") from None
        if not np.isfinite(v):
            raise _cli_error()(f"--error {item!r}: the value must be finite")
        errors[name] = errors.get(name, 0.0) + v
    return errors


# Samples per phase at which a closed-loop run's stance force, friction and knee/hip heights are
# checked (closed_loop.verdict), the same for `closedloop` and `robustness`.
ROBUSTNESS_GRID_SAMPLES = 16


def make_law(name: str, tm, gains, data=None, contact_aware=None):
    """:func:`.controller.make_law`, its ControllerError as the CLI's one-line error."""
    return _as_cli_error(_make_law, name, tm, gains, data, contact_aware)


def controller_orbit(gait, data, tm):
    """The nominal reduced solution of `gait` at the controller's polished θ̇0, checked to be the
    orbit the controller `data` / `tm` was computed for (CliError otherwise)."""
    import jax.numpy as jnp

    from ..hybrid import SimConfig, simulate_reduced
    from ..params import RobotParams

    impact = data["impact"]
    gait = dataclasses.replace(gait, thetadot0=jnp.asarray(float(data["thetadot0"])))
    sol = simulate_reduced(gait, RobotParams(), SimConfig.for_impact(impact, grid=0))
    if int(sol.status) != 0:
        raise _cli_error()(f"gait {gait.name!r}: the nominal reduced cycle fails (status {int(sol.status)})")
    if not np.allclose(np.asarray(sol.phases.duration), np.asarray(tm.duration), rtol=1e-6, atol=1e-9):
        raise _cli_error()(
            "the gait does not match the controller (phase durations differ); "
            "was the controller computed for this gait and impact mode?"
        )
    return sol


def closedloop_run(
    gait, data, tm, gains, law_name="default", errors=None, floor_dh=None, cycles=3, lift_off_contact=True,
    contact_aware=None,
):  # fmt: skip
    """One full-model run (saturated at params.torque_limit); the dict of closed_loop.run_cycles."""
    from .. import full
    from ..hybrid import SimConfig
    from ..params import RobotParams
    from .closed_loop import run_cycles

    sol = controller_orbit(gait, data, tm)
    floor = None if floor_dh is None else full.bump_floor(float(floor_dh), cycles)
    law = make_law(law_name, tm, gains, data, contact_aware)
    config = SimConfig.for_impact(data["impact"], grid=ROBUSTNESS_GRID_SAMPLES)
    return run_cycles(
        sol,
        tm,
        law,
        RobotParams(),
        config,
        errors or {},
        cycles=cycles,
        floor=floor,
        saturate=True,
        lift_off_contact=lift_off_contact,
    )


def cmd_closedloop(args) -> int:
    from ..cli import _load
    from ..hybrid import Status
    from .closed_loop import MAX_SLIDE

    if args.cycles < 1:
        raise _cli_error()(f"--cycles must be >= 1, got {args.cycles}")
    errors = parse_errors(args.error)
    if args.floor is not None and not (np.isfinite(args.floor) and abs(args.floor) < 0.5):
        raise _cli_error()(f"--floor must be a finite height below 0.5 m in magnitude, got {args.floor}")
    data, tm, gains = load_controller(args.controller)
    if args.impact is not None and args.impact != data["impact"]:
        raise _cli_error()(
            f"--impact {args.impact} differs from the controller's impact mode {data['impact']}"
        )
    gait = _load(args.file, args.id if args.id is not None else data["id"])
    t0 = time.perf_counter()
    r = closedloop_run(
        gait, data, tm, gains, args.law, errors, args.floor, args.cycles, args.lift_off_contact,
        contact_aware=not args.no_contact_aware,
    )  # fmt: skip
    law_name = resolve_law_name(args.law, data)
    out = {
        "id": gait.name,
        "impact": data["impact"],
        "law": law_name,
        "contact_aware": _contact_aware(data, args),
        "errors": errors,
        "floor": args.floor,
        "cycles": args.cycles,
        "survived": r["survived"],
        "cycles_completed": r["cycles_completed"],
        "initial_transverse_error": r["initial_error"],
        "final_transverse_error": r["final_error"] if np.isfinite(r["final_error"]) else None,
        "max_abs_torque": r["max_abs_torque"],
        "status": r["verdict"],
        "failed_phase": r["verdict_phase"] or None,
        "simulator_status": Status(r["status"]).name.lower(),
        "initial_swing_foot_vy": r["initial_swing_foot_vy"],
        "lift_off_contact": bool(args.lift_off_contact),
        "max_contact_impulse": r["max_contact_impulse"],
        "contacts": r["contacts"],
        "max_slide_mm": 1000.0 * r["max_slide"],
        "seconds": time.perf_counter() - t0,
    }
    if args.json:
        print(json.dumps(out))
    else:
        err = ", ".join(f"{k}={v:+g}" for k, v in errors.items()) or "none"
        fin = "—" if out["final_transverse_error"] is None else f"{out['final_transverse_error']:.4g}"
        print(
            f"gait {gait.name} ({data['impact']} impact), law {law_name}"
            + (" (contact-aware)" if out["contact_aware"] else "")
            + f", errors {err}"
            + (f", floor bump {args.floor:+g} m" if args.floor is not None else "")
        )
        print(
            f"  {'survived' if out['survived'] else 'FELL'}: {out['cycles_completed']}/{args.cycles} cycles"
            + ("" if out["survived"] else f" (status {out['status']}, phase {out['failed_phase']})")
        )
        print(
            f"  ‖x⊥‖ initial {out['initial_transverse_error']:.4g}, final {fin}; "
            f"max |τ| {out['max_abs_torque']:.2f} N m (saturation 40 N m); stance foot's slide "
            f"{out['max_slide_mm']:.2f} mm (estimated; a fall at {1000 * MAX_SLIDE:g} mm)"
        )
        if out["initial_swing_foot_vy"] < 0 and not args.lift_off_contact:
            print(
                f"  note: the lifting foot starts moving down ({1000 * out['initial_swing_foot_vy']:.1f} mm/s); "
                "the law has to reverse that at once (the model has no double-support phase; "
                "without --no-lift-off-contact the floor stops it)"
            )
        if args.lift_off_contact:
            from ..summary import contact_line

            print("  " + contact_line(out["contacts"]))
    return 0


def _grid_from_args(args):
    """robustness.grid_axes from --errors / --floor (CliError naming the argument)."""
    from .robustness import DEFAULT_ERRORS, DEFAULT_FLOOR, grid_axes, parse_axis

    def parsed(flag, fn):
        try:
            return fn()
        except ValueError as err:
            raise _cli_error()(f"{flag}: {err}") from None

    def errors_axes():
        errors = {}
        for spec in args.errors:
            name, lo, hi, n = parse_axis(spec)
            if name == "floor":
                raise ValueError("use --floor LO:HI:N for floor steps")
            if name in errors:
                raise ValueError(f"axis {name!r} given twice")
            errors[name] = (lo, hi, n)
        return errors

    errors = parsed("--errors", errors_axes) if args.errors else DEFAULT_ERRORS
    floor = DEFAULT_FLOOR
    if args.floor is not None and args.floor.lower() == "none":
        floor = None
    elif args.floor is not None:
        floor = parsed("--floor", lambda: parse_axis(args.floor, "floor")[1:])
    return parsed("--errors", lambda: grid_axes(errors, floor))


def robustness_text(r: dict) -> str:
    """A few lines: the basin's half-widths per axis, the surviving fraction, the verdicts."""
    lines = [
        f"gait {r['id']} ({r['impact']} impact), law {r['law']}: {len(r['points'])} closed loops of "
        f"{r['cycles']} cycles in {r['seconds']:.1f} s",
        f"  surviving fraction {r['surviving_fraction']:.3f}",
    ]
    for name, hw in r["half_widths"].items():
        scale, unit = (
            (1000.0, "mm")
            if name == "floor"
            else (1.0, "rad/s" if name.startswith("d") or name == "thetadot" else "rad")
        )

        def side(key, hw=hw, scale=scale):
            v = hw[key]
            return "—" if v is None else ("" if hw[f"{key}_bounded"] else "≥ ") + f"{scale * v:+.4g}"

        lines.append(f"  basin along {name}: {side('minus')} … {side('plus')} {unit}")
    fell = {k: v for k, v in r["verdict_counts"].items() if k != "survived"}
    if fell:
        lines.append(
            "  fell: " + ", ".join(f"{k} {v}" for k, v in sorted(fell.items(), key=lambda kv: -kv[1]))
        )
    m = r.get("mujoco")
    if m:
        walked = sum(p["mujoco_survived"] for p in m["points"])
        lines.append(
            f"  MuJoCo ({m['steps']} steps): {walked}/{len(m['points'])} walked; the models agree on "
            f"{m['agreement']:.0%} of the points ({m['wall_time_s']:.0f} s)"
        )
        for p in m["disagreements"]:
            case = ", ".join(f"{k}={v:+g}" for k, v in p["case"].items()) or "nominal"
            full_side = (
                "survives" if p["full_survived"] else f"{p['full_verdict']} (phase {p['full_failed_phase']})"
            )
            mj_side = "walks" if p["mujoco_survived"] else f"fails: {p['failure']}"
            lines.append(f"    {case}: full model {full_side}, MuJoCo {mj_side}")
    return "\n".join(lines)


def _contact_aware(data, args) -> bool:
    """Whether the gain law of this run is contact-aware (the controller records stance limits,
    and --no-contact-aware was not given)."""
    law = resolve_law_name(args.law, data)
    return law in GAIN_LAWS and data.get("stance_limits") is not None and not args.no_contact_aware


def robustness_run(
    gait, data, tm, gains, law_name, axes, cycles, lift_off_contact=True, contact_aware=None
) -> dict:
    """robustness.measure of `gait` under law `law_name` of a loaded controller ("default": its
    default law); the dict plus the gait's id, the impact mode, the law and the controller's
    weights."""
    from ..hybrid import SimConfig
    from ..params import RobotParams
    from .robustness import measure

    sol = controller_orbit(gait, data, tm)
    law = make_law(law_name, tm, gains, data, contact_aware)
    config = SimConfig.for_impact(data["impact"], grid=ROBUSTNESS_GRID_SAMPLES)
    r = measure(sol, tm, law, axes, cycles, RobotParams(), config, lift_off_contact)
    name = resolve_law_name(law_name, data)
    return {
        "id": gait.name,
        "impact": data["impact"],
        "law": name,
        "contact_aware": bool(getattr(law, "stance_limits", None)),
        "weights": data.get("weights_diagonal") or data.get("weights"),
        **r,
    }


def cmd_robustness(args) -> int:
    from ..cli import _load

    if args.cycles < 1:
        raise _cli_error()(f"--cycles must be >= 1, got {args.cycles}")
    axes = _grid_from_args(args)
    if args.controller is None:
        raise _cli_error()(
            f"--law {args.law} needs --controller CTRL (the directory written by `semiquad control GAIT --out CTRL`)"
        )
    data, tm, gains = load_controller(args.controller)
    gait = _load(args.file, args.id if args.id is not None else data["id"])
    r = robustness_run(
        gait, data, tm, gains, args.law, axes, args.cycles, args.lift_off_contact,
        contact_aware=not args.no_contact_aware,
    )  # fmt: skip
    if args.mujoco:
        from ..engine.batch import walk_grid

        if args.mujoco_steps < 1:
            raise _cli_error()(f"--mujoco-steps must be >= 1, got {args.mujoco_steps}")
        if args.mujoco_points is not None and args.mujoco_points < 1:
            raise _cli_error()(f"--mujoco-points must be >= 1, got {args.mujoco_points}")
        r["mujoco"] = walk_grid(
            gait, str(args.controller), r, steps=args.mujoco_steps, workers=args.workers, law=args.law,
            contact_aware=not args.no_contact_aware, max_points=args.mujoco_points,
        )  # fmt: skip
    if args.plot:
        from .. import plots

        if len(axes) > 2:
            raise _cli_error()(f"--plot draws a 1-D or 2-D grid; this one has {len(axes)} axes")
        plots.survival_map(r, path=args.plot, title=None)
        r["plot"] = str(args.plot)
    if args.save:
        Path(args.save).parent.mkdir(parents=True, exist_ok=True)
        Path(args.save).write_text(json.dumps(r, indent=1))
    print(json.dumps(r) if args.json else robustness_text(r))
    return 0


def add_law_flags(p) -> None:
    """--law and --no-contact-aware, as closedloop, robustness and mujoco take them."""
    p.add_argument(
        "--law",
        choices=LAWS,
        default="default",
        help="torque law (default: the controller's default_law, see `semiquad control`)",
    )
    p.add_argument(
        "--no-contact-aware",
        action="store_true",
        help="the plain linear feedback, not scaled to keep the stance foot inside its friction cone",
    )


def register(sub) -> None:
    from ..cli import GAIT_FILE_HELP

    p = sub.add_parser("control", help="transverse linearisation and orbital-stabilising gains for a gait")
    p.add_argument("file", help=GAIT_FILE_HELP)
    p.add_argument(
        "--out", required=True, help="controller directory to write (controller.json, summary.txt)"
    )
    p.add_argument("--id", default=None, help="gait id inside the file (default: the first)")
    p.add_argument(
        "--impact", choices=("rigid", "thesis"), default="rigid", help="impact model (default rigid)"
    )
    p.add_argument("--samples", type=int, default=41, help="samples per phase of the transverse model")
    p.add_argument(
        "--sdp-basis",
        choices=("bspline", "legendre"),
        default="bspline",
        help="basis of H per phase in the SDP (default bspline; legendre is the thesis's)",
    )
    p.add_argument("--sdp-functions", type=int, default=12, help="B-splines per phase (default 12)")
    p.add_argument("--sdp-degree", type=int, default=4, help="Legendre degree (default 4)")
    p.add_argument(
        "--sdp-samples",
        type=int,
        default=None,
        help="LMI sample times per phase (default 21; graded for bspline)",
    )
    p.add_argument(
        "--sdp-grading",
        type=float,
        default=None,
        help="tanh stretching of the B-spline knots and LMI times towards the phase ends "
        "(default 3 in thesis mode, 0 = uniform in rigid mode)",
    )
    p.add_argument(
        "--polish-sweeps",
        type=int,
        default=2,
        help="Riccati sweeps from the SDP solution for the polished gain (default 2)",
    )
    p.add_argument(
        "--weights",
        type=float,
        nargs=4,
        default=None,
        metavar=("Q_I", "Q_Y", "Q_YDOT", "R"),
        help="weights of the transverse cost: Q = diag(q_I, q_y I4, q_ydot I4), R = r I4 "
        "(default in rigid mode: chosen on the gait, the candidate whose closed loop survives the "
        "widest grid of errors and floor steps, recorded in controller.json; thesis mode: 10 100 1 "
        "0.01); the constraint loop alone then behaves like kp = sqrt(q_y/r), kd = sqrt(q_ydot/r + 2 kp)",
    )
    p.add_argument(
        "--no-contact-aware",
        action="store_true",
        help="gain laws as the plain linear feedback (default in rigid mode: contact-aware, the "
        "feedback scaled down where it would take the stance foot out of its friction cone)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_control)

    p = sub.add_parser(
        "closedloop", help="full-model run of a gait under a controller from `semiquad control`"
    )
    p.add_argument("file", help=GAIT_FILE_HELP)
    p.add_argument("--controller", required=True, help="controller directory (or its controller.json)")
    p.add_argument("--id", default=None, help="gait id (default: the controller's)")
    p.add_argument(
        "--impact",
        choices=("rigid", "thesis"),
        default=None,
        help="impact model (default and only allowed value: the controller's)",
    )
    add_law_flags(p)
    p.add_argument(
        "--error",
        action="append",
        metavar="NAME=VALUE",
        help="initial-state error, NAME in theta, q2..q5, thetadot, dq2..dq5 (repeatable)",
    )
    p.add_argument(
        "--floor", type=float, default=None, metavar="DH", help="bump of height DH [m] at the first landing"
    )
    from ..cli import add_lift_off_flags

    add_lift_off_flags(p)
    p.add_argument("--cycles", type=int, required=True, help="number of cycles")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_closedloop)

    p = sub.add_parser(
        "robustness",
        help="the closed loop's basin over a grid of initial errors and floor steps (one batched run)",
    )
    p.add_argument("file", help="gait JSON")
    p.add_argument("--controller", default=None, help="controller directory (or its controller.json)")
    p.add_argument("--id", default=None, help="gait id (default: the controller's)")
    add_law_flags(p)
    p.add_argument(
        "--errors",
        nargs="+",
        metavar="NAME=LO:HI:N",
        help="error axes of the grid, NAME in theta, q2..q5, thetadot, dq2..dq5 "
        "(default thetadot=-0.4:0.4:17)",
    )
    p.add_argument(
        "--floor",
        default=None,
        metavar="LO:HI:N",
        help="floor steps [m] under the first front-foot landing (default -0.01:0.01:9; 'none': flat)",
    )
    p.add_argument("--cycles", type=int, default=10, help="cycles per closed loop (default 10)")
    add_lift_off_flags(p)
    p.add_argument(
        "--mujoco",
        action="store_true",
        help="also walk the grid's points in MuJoCo (worker processes) and report where the two models agree",
    )
    p.add_argument("--mujoco-steps", type=int, default=20, help="gait cycles per MuJoCo walk (default 20)")
    p.add_argument(
        "--mujoco-points",
        type=int,
        default=None,
        metavar="N",
        help="walk only N points, spread evenly over the grid (default all)",
    )
    p.add_argument("--workers", type=int, default=2, help="MuJoCo worker processes (default 2)")
    p.add_argument("--plot", default=None, metavar="FILE.png", help="draw the survival map there")
    p.add_argument("--save", default=None, metavar="FILE.json", help="write the whole result there")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_robustness)
