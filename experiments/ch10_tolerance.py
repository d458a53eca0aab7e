"""Thesis ch. 10: tolerance of the closed loop to initial errors and to an uneven floor.

θ̇0 errors of several sizes (both signs) from the nominal start of the polished (periodic) gait,
batched by vmap (closed_loop.tolerance_sweep), for open loop (nominal torques), the constraint PD,
the pointwise-LQR, the SDP and the periodic Riccati transverse feedback (the gains of
``semiquad control``), with 40 N m saturation: survival fraction over
10 cycles (5 with --quick) and the median final ‖x⊥‖ of the survivors.  Then the SDP law over a
bump/step of ±5 mm, ±1 cm, ±5 cm at the first front-foot landing (full.bump_floor).  Thesis-mode
gait 2_velocity_small by default; in rigid mode semiquad_jax/data/rigid_medium_deg3.json if it exists
(or --rigid-gait FILE).  Rigid mode uses the full model's default lift-off contact (a lifting foot
that starts moving into the floor is stopped there by an inelastic contact impulse,
full.simulate_full) and writes ch10_tolerance_lift_off_contact.json; --no-lift-off-contact gives the
bare single-foot impact model (such a start fails) and ch10_tolerance.json.  (--lift-off-contact,
the default, is accepted.)  The figure: survival against error size, a line per law.

    python experiments/ch10_tolerance.py [--quick] [--gait ID] [--rigid-gait FILE] [--no-lift-off-contact] --out DIR
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
from _common import Progress, parser, run_studies, setup

FLOORS = (0.005, -0.005, 0.01, -0.01, 0.05, -0.05)


def tolerance_figure(sweep: dict, gait_name: str, impact: str, cycles: int, contact: bool, path):
    """Survival against |θ̇0 error|, a line per law (plots.tolerance_map), from a sweep's dict."""
    from semiquad_jax import plots

    maps = {
        name: {
            "sizes": sweep["sizes"],
            "directions": sweep["directions"],
            "survival": [[e["survival"] for e in entry["per_size"]]],
        }
        for name, entry in sweep["laws"].items()
    }
    return plots.tolerance_map(
        maps,
        path=path,
        title=f"survival over {cycles} cycles, θ̇0 errors\n({gait_name}, {impact} impact"
        f"{', lift-off contact' if contact else ''})",
    )


def redraw(results: Path, out: Path) -> list:
    """The figures of a results JSON of this experiment again, without simulating."""
    import json

    import matplotlib.pyplot as plt

    data = json.loads(Path(results).read_text())
    paths = []
    for st in data["studies"]:
        if "tolerance" not in st:
            continue
        tag = "_lift_off_contact" if st.get("lift_off_contact") else ""
        path = out / f"ch10_tolerance_{st['impact']}_{st['gait']}{tag}.png"
        plt.close(
            tolerance_figure(
                st["tolerance"], st["gait"], st["impact"], st["cycles"], st.get("lift_off_contact"), path
            )
        )
        paths.append(path)
    return paths


def study(gait, impact, quick, out, log, contact=False):
    import matplotlib.pyplot as plt

    from semiquad_jax import full
    from semiquad_jax.control import closed_loop as cl
    from semiquad_jax.control.controller import build_controller
    from semiquad_jax.hybrid import SimConfig
    from semiquad_jax.params import RobotParams

    params = RobotParams()
    # The gains of `semiquad control` (graded B-spline SDP, periodic Riccati reference, LQR).
    summary, _, tm, sol, gains = build_controller(gait, impact, samples=41, log=log)
    gait = dataclasses.replace(gait, thetadot0=summary["thetadot0"])
    rho = {name: summary[f"spectral_radius_{name}"] for name in ("lqr", "sdp", "reference")}
    log(
        f"{impact} {gait.name}: gains ready; ρ LQR {rho['lqr']:.4g}, ρ SDP {rho['sdp']:.4g}, "
        f"ρ Riccati {rho['reference']:.4g} (SDP solve {summary['sdp_solve_seconds']:.1f} s)"
    )
    laws = {
        "open loop": full.NominalTorque(),
        "constraint PD": full.ConstraintPD(),
        "pointwise LQR": cl.feedback_law(tm, gains["lqr"]),
        "SDP": cl.feedback_law(tm, gains["sdp"]),
        "Riccati reference": cl.feedback_law(tm, gains["reference"]),
    }
    cycles = 5 if quick else 10
    sizes = (0.05, 0.1, 0.2, 0.4) if quick else (0.02, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.7)
    run_config = SimConfig.for_impact(impact, grid=4)
    t0 = time.perf_counter()
    contact = bool(contact) and impact == "rigid"
    tag = "_lift_off_contact" if contact else ""
    sweep = cl.tolerance_sweep(
        sol, tm, laws, sizes, ("thetadot",), params, run_config, cycles=cycles, lift_off_contact=contact
    )
    log(
        f"{impact}: tolerance sweep of {4 * 2 * len(sizes)} runs × {cycles} cycles in {time.perf_counter() - t0:.1f} s"
    )
    for name, entry in sweep["laws"].items():
        cells = ", ".join(
            f"{e['size']:g}: {e['survival']:.2f}"
            + ("" if e["final_error_median"] is None else f" ({e['final_error_median']:.2g})")
            for e in entry["per_size"]
        )
        log(f"  {name:<14} survival (median final ‖x⊥‖) per |θ̇0 error|: {cells}")
    plt.close(
        tolerance_figure(
            sweep, gait.name, impact, cycles, contact, out / f"ch10_tolerance_{impact}_{gait.name}{tag}.png"
        )
    )
    floors = []
    floor_laws = (
        {"SDP": laws["SDP"]} if quick else {"SDP": laws["SDP"], "constraint PD": laws["constraint PD"]}
    )
    for name, law in floor_laws.items():
        for dh in FLOORS:
            r = cl.run_cycles(
                sol,
                tm,
                law,
                params,
                run_config,
                {},
                cycles=cycles,
                floor=full.bump_floor(dh, cycles),
                lift_off_contact=contact,
            )
            floors.append(dict(law=name, dh=dh, **r))
            fin = "—" if not np.isfinite(r["final_error"]) else f"{r['final_error']:.3g}"
            log(
                f"  floor {dh * 100:+5.1f} cm, {name}: {'survives' if r['survived'] else 'falls'} "
                f"({r['cycles_completed']}/{cycles} cycles), final ‖x⊥‖ {fin}, max |τ| {r['max_abs_torque']:.1f} N m"
            )
    return dict(
        gait=gait.name,
        impact=impact,
        thetadot0=float(gait.thetadot0),
        cycles=cycles,
        lift_off_contact=contact,
        spectral_radius=rho,
        sdp_solve_seconds=summary["sdp_solve_seconds"],
        tolerance=sweep,
        floor=floors,
        floor_note=(
            "thesis impact: the switch is at θ = θ_b, so the floor height has no effect"
            if impact == "thesis"
            else "rigid impact: the swing foot lands at the floor height"
        ),
    )


def main(argv=None):
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--gait", default="2_velocity_small", help="published gait id for the thesis-mode study")
    p.add_argument(
        "--rigid-gait", default=None, help="gait file of the rigid-mode study (default the bundled gait)"
    )
    p.add_argument(
        "--no-lift-off-contact",
        dest="lift_off_contact",
        action="store_false",
        help="rigid mode: the bare single-foot impact model (default: the floor stops a lifting foot "
        "that starts moving into it)",
    )
    p.add_argument("--lift-off-contact", dest="lift_off_contact", action="store_true", help="the default")
    p.set_defaults(lift_off_contact=True)
    p.add_argument("--rigid-only", action="store_true", help="skip the thesis-mode study")
    p.add_argument(
        "--redraw",
        default=None,
        metavar="JSON",
        help="only redraw the figures of a results file of this experiment",
    )
    args = p.parse_args(argv)
    out = setup(args)
    if args.redraw:
        for path in redraw(Path(args.redraw), out):
            print(path)
        return
    log = Progress("ch10")
    name = "ch10_tolerance" + ("_lift_off_contact" if args.lift_off_contact else "")
    run_studies(
        name,
        lambda gait, impact: study(gait, impact, args.quick, out, log, args.lift_off_contact),
        args.gait,
        out,
        log,
        rigid_gait=args.rigid_gait,
        thesis=not args.rigid_only,
        quick=args.quick,
        saturation="40 N m",
        lift_off_contact=args.lift_off_contact,
    )


if __name__ == "__main__":
    main()
