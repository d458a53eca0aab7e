"""Thesis ch. 9: orbital-stabilising gains — constant gain, pointwise LQR, periodic Riccati reference, SDP.

For the polished (periodic) gait: the open-loop multipliers, and for each gain schedule the
closed-loop spectral radius of the linear hybrid monodromy; the SDP's size (variables, PSD cones)
and Clarabel solve time (degree 4, plus degrees 2 and 6 without --quick), and the SDP after two
polishing sweeps of the periodic Riccati equation.  Figures: the I-column of K(t) (the gain on the
integral-of-motion error) per output over the cycle for each law, and tr H(t) of the reference
against the SDP.  Thesis-mode gait 2_velocity_small by default; in rigid mode
semiquad_jax/data/rigid_medium_deg3.json if it exists.

    python experiments/ch09_controllers.py [--quick] [--gait ID] --out DIR
"""

from __future__ import annotations

import numpy as np
from _common import Progress, parser, run_studies, setup

LAW_LABELS = {
    "constant": "constant gain",
    "lqr": "pointwise LQR",
    "reference": "periodic Riccati",
    "sdp": "SDP",
    "sdp_polished": "SDP + 2 sweeps",
}


def study(gait, impact, quick, out, log):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from semiquad_jax.control import sdp
    from semiquad_jax.control import transverse as tr
    from semiquad_jax.control.controller import build_controller
    from semiquad_jax.params import RobotParams

    summary, data, tm, sol, gains = build_controller(gait, impact, samples=41, log=log)
    params = RobotParams()
    degrees = []
    for degree in () if quick else (2, 6):
        r = sdp.solve_sdp(tm, degree=degree, samples=21)
        rho = tr.spectral_radius(tr.closed_loop_monodromy(params, tm, r.gain))
        degrees.append(
            dict(
                degree=degree,
                variables=r.unknowns,
                cones=r.cones,
                status=r.status,
                build_seconds=r.build_time,
                solve_seconds=r.solve_time,
                spectral_radius=rho,
            )
        )
        log(
            f"{impact} SDP degree {degree}: {r.unknowns} variables, {r.cones} cones, solve {r.solve_time:.1f} s, "
            f"ρ = {rho:.4g}"
        )
    for name in ("constant", "lqr", "reference", "sdp", "sdp_polished"):
        log(
            f"{impact} {gait.name}: spectral radius {LAW_LABELS[name]:<18} {summary['spectral_radius_' + name]:.5g}"
        )
    log(
        f"{impact} open loop {summary['spectral_radius_open_loop']:.5g}; SDP {summary['sdp_variables']} variables, "
        f"{summary['sdp_cones']} cones, solve {summary['sdp_solve_seconds']:.1f} s"
    )

    t = np.asarray(tm.t)
    offsets = np.concatenate([[0.0], np.cumsum(np.asarray(tm.duration))[:-1]])
    time = np.concatenate([t[k] + offsets[k] for k in range(4)])
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    for j, ax in enumerate(axes.flat):
        for name, style in (("constant", ":"), ("lqr", "-."), ("reference", "-"), ("sdp", "--")):
            g = np.concatenate([gains[name][k, :, j, 0] for k in range(4)])
            ax.plot(time, g, style, lw=1.2, label=LAW_LABELS[name])
        for o in offsets[1:]:
            ax.axvline(o, color="0.7", lw=0.6)
        ax.set_ylabel(f"K[{j + 2}, I]")
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time in cycle [s]")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"gain on the I error, per output ({gait.name}, {impact} impact)")
    fig.savefig(out / f"ch09_gains_{impact}_{gait.name}.png", dpi=150, bbox_inches="tight")
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for name, style in (("reference", "-"), ("sdp", "--"), ("sdp_polished", ":")):
        h = np.asarray(data["h"][name])
        ax.semilogy(
            time,
            np.concatenate([np.trace(h[k], axis1=-2, axis2=-1) for k in range(4)]),
            style,
            label=LAW_LABELS[name],
        )
    for o in offsets[1:]:
        ax.axvline(o, color="0.7", lw=0.6)
    ax.set_xlabel("time in cycle [s]")
    ax.set_ylabel("tr H(t)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"Riccati H: reference vs SDP ({gait.name}, {impact} impact)")
    fig.savefig(out / f"ch09_traceH_{impact}_{gait.name}.png", dpi=150, bbox_inches="tight")
    plt.close(fig)
    return dict(gait=gait.name, impact=impact, summary=summary, sdp_degrees=degrees)


def main(argv=None):
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--gait", default="2_velocity_small", help="published gait id for the thesis-mode study")
    args = p.parse_args(argv)
    out = setup(args)
    log = Progress("ch09")
    run_studies(
        "ch09_controllers",
        lambda gait, impact: study(gait, impact, args.quick, out, log),
        args.gait,
        out,
        log,
        quick=args.quick,
    )


if __name__ == "__main__":
    main()
