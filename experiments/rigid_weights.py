"""Riccati weights under saturation, rigid designed gait: survival of θ̇0 errors over 10 cycles.

The periodic Riccati reference is computed for several (q_I, q_y, q_ẏ, r) of
Q = diag(q_I, q_y I4, q_ẏ I4), R = r I4 and run in the full model with 40 N m saturation next to
the constraint PD, for θ̇0 errors ±0.02, ±0.05, ±0.1 rad/s (batched by vmap).  It also reports the
lifting foot's vertical velocity at the perturbed start: where it is negative the foot starts
moving into the floor and the law must reverse it at once (there is no double-support phase).

    python experiments/rigid_weights.py [--quick] [--gait FILE] --out DIR
"""

from __future__ import annotations

import numpy as np
from _common import RIGID_GAIT, Progress, parser, setup, write_json

WEIGHTS = [
    (10, 100, 1, 0.01),
    (0.1, 100, 1, 0.01),
    (1, 1600, 16, 0.01),
    (0.1, 1600, 16, 0.01),
    (10, 100, 1, 1.0),
    (1.0, 100, 1, 0.1),
]


def main(argv=None):
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--gait", default=str(RIGID_GAIT), help="rigid-mode gait JSON")
    args = p.parse_args(argv)
    out = setup(args)
    log = Progress("rigid_weights")
    import jax

    from semiquad_jax import model
    from semiquad_jax.control import riccati as ric
    from semiquad_jax.control import transverse as tr
    from semiquad_jax.control.closed_loop import feedback_law, tolerance_sweep
    from semiquad_jax.control.controller import polish_periodic
    from semiquad_jax.full import ConstraintPD, nominal_start, perturb_state
    from semiquad_jax.gait import load_gait
    from semiquad_jax.hybrid import SimConfig, simulate_reduced
    from semiquad_jax.params import RobotParams

    params, config = RobotParams(), SimConfig.for_impact("rigid", grid=0)
    gait, _ = polish_periodic(load_gait(args.gait), params, config)
    sol = simulate_reduced(gait, params, config)
    tm = tr.linearise_orbit(sol, params, config, samples=41)
    ph = sol.phases
    laws, rows = {"constraint PD": ConstraintPD()}, []
    for qi, qy, qd, r in WEIGHTS[:2] if args.quick else WEIGHTS:
        w = ric.Weights(q=np.diag([qi] + [qy] * 4 + [qd] * 4), r=r * np.eye(4))
        ref = ric.periodic_riccati(params, tm, ph.theta_end, ph.thetadot_end, weights=w)
        rho = tr.spectral_radius(tr.closed_loop_monodromy(params, tm, ref.gain))
        name = f"Riccati q_I={qi:g} q_y={qy:g} q_ydot={qd:g} r={r:g}"
        laws[name] = feedback_law(tm, ref.gain)
        rows.append(dict(law=name, spectral_radius=rho, max_abs_gain=float(np.max(np.abs(ref.gain)))))
        log(f"{name}: ρ {rho:.4g}, max |K| {rows[-1]['max_abs_gain']:.3g}")
    sizes = (0.02, 0.05, 0.1)
    sweep = tolerance_sweep(
        sol,
        tm,
        laws,
        sizes,
        ("thetadot",),
        params,
        SimConfig.for_impact("rigid", grid=8),
        cycles=5 if args.quick else 10,
    )
    x0 = nominal_start(sol)
    vy = {
        f"{s:+g}": float(
            model.swing_foot_velocity(params, *np.split(np.asarray(perturb_state(x0, {"thetadot": s})), 2))[1]
        )
        for s in (-0.1, -0.05, -0.02, 0.0, 0.02, 0.05, 0.1)
    }
    dvy = float(
        jax.jacfwd(lambda v: model.swing_foot_velocity(params, x0[:5], x0[5:].at[0].set(v))[1])(x0[5])
    )
    for name, entry in sweep["laws"].items():
        log(f"  {name:<44} " + ", ".join(f"±{e['size']:g}: {e['survival']:.2f}" for e in entry["per_size"]))
    log(
        f"lifting-foot v_y at the start: {vy} m/s; negative θ̇0 errors beyond {-vy['+0'] / dvy:.4f} rad/s start it downwards"
    )
    write_json(
        out / "rigid_weights.json",
        dict(
            gait=gait.name,
            weights=rows,
            tolerance=sweep,
            liftoff_vy=vy,
            critical_negative_thetadot_error=-vy["+0"] / dvy,
        ),
    )
    log(f"wrote {out / 'rigid_weights.json'}")


if __name__ == "__main__":
    main()
