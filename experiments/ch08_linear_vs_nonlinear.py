"""Thesis ch. 8: the transverse linearisation against the nonlinear full model.

From the nominal start plus a small θ̇0 error the full (10-state) model runs under ÿ = 0
(ConstraintPD with zero gains, i.e. v = 0 as in the open-loop linearisation) over the first two
phases; its transverse coordinates x⊥(t) (computed from the state, projection by θ) are compared
with the linear prediction Φ1(t) x⊥(0) in phase 1 and Φ2(t) J1 Φ1(T1) x⊥(0) in phase 2.  θ̇0 is first
polished to the fixed point of the reduced return map.  Thesis-mode gait: a published one (default
2_velocity_small); in rigid mode semiquad_jax/data/rigid_medium_deg3.json if it exists.

    python experiments/ch08_linear_vs_nonlinear.py [--quick] [--gait ID] --out DIR
"""

from __future__ import annotations

import numpy as np
from _common import Progress, parser, run_studies, setup

LABELS = ["I"] + [f"y{j}" for j in range(2, 6)] + [f"ẏ{j}" for j in range(2, 6)]


def study(gait, impact, errors, grid, out, log):
    import jax
    import jax.numpy as jnp
    import matplotlib.pyplot as plt

    from semiquad_jax import full, plots
    from semiquad_jax.control import transverse as tr
    from semiquad_jax.control.controller import polish_periodic
    from semiquad_jax.hybrid import SimConfig, simulate_reduced
    from semiquad_jax.params import RobotParams

    params = RobotParams()
    config = SimConfig.for_impact(impact, grid=0)
    gait, res = polish_periodic(gait, params, config)
    sol = simulate_reduced(gait, params, config)
    if int(sol.status) != 0:
        log(f"{gait.name} ({impact}): nominal cycle fails; skipped")
        return dict(gait=gait.name, impact=impact, skipped="nominal reduced cycle fails")
    tm = tr.linearise_orbit(sol, params, config, samples=41)
    log(f"{impact} {gait.name}: θ̇0 = {float(gait.thetadot0):.8f} (residual {res:.1e}), linearised")
    ph = sol.phases
    run_config = SimConfig.for_impact(impact, grid=grid, rtol=1e-11, atol=1e-11)
    x_nom = full.nominal_start(sol)
    law = full.ConstraintPD(kp=0.0, kd=0.0)
    durations = np.asarray(ph.duration)
    ts = [jnp.linspace(0.0, ph.duration[k], grid) for k in range(2)]
    phis = [
        np.asarray(
            tr.phase_transition(
                params, ph.curve(k), ph.theta_start[k], ph.thetadot_start[k], ph.duration[k], ts[k]
            )[2]
        )
        for k in range(2)
    ]
    runs = []
    for err in errors:
        x0 = full.perturb_state(x_nom, {"thetadot": err})
        fs = full.simulate_full(sol, x0, law, params, run_config, 1, False)
        xp0 = np.asarray(
            tr.transverse_coordinates(params, ph.curve(0), ph.theta_start[0], ph.thetadot_start[0], x0)
        )
        lin, non, times = [], [], []
        start = xp0
        for k in range(2):
            coords = jax.vmap(
                lambda x, k=k: tr.transverse_coordinates(
                    params, ph.curve(k), ph.theta_start[k], ph.thetadot_start[k], x
                )
            )(fs.x_grid[k])
            coords = np.asarray(coords)
            t_real = np.asarray(fs.t_grid[k])
            tk = np.asarray(ts[k])
            non.append(np.stack([np.interp(tk, t_real, coords[:, i]) for i in range(9)], axis=1))
            lin.append(np.einsum("nij,j->ni", phis[k], start))
            times.append(tk + (durations[0] if k else 0.0))
            start = np.asarray(tm.jumps[k]) @ np.asarray(tm.transitions[k]) @ start
        end_nonlinear = np.asarray(
            tr.transverse_coordinates(
                params, ph.curve(1), ph.theta_start[1], ph.thetadot_start[1], fs.x_end[1]
            )
        )
        end_linear = np.asarray(tm.transitions[1] @ tm.jumps[0] @ tm.transitions[0]) @ xp0
        rel = float(np.linalg.norm(end_nonlinear - end_linear) / np.linalg.norm(end_linear))
        lin, non, times = np.concatenate(lin), np.concatenate(non), np.concatenate(times)
        scale = np.maximum(np.max(np.abs(lin), axis=0), 1e-300)
        rel_traj = float(np.max(np.abs(lin - non) / scale))
        runs.append(
            dict(
                thetadot_error=err,
                status=int(fs.status),
                xperp_start=xp0,
                xperp_end_phase2_linear=end_linear,
                xperp_end_phase2_nonlinear=end_nonlinear,
                relative_error_end_phase2=rel,
                max_relative_error_along_path=rel_traj,
                phase_durations_nonlinear=np.asarray(fs.duration)[:2],
                phase_durations_nominal=durations[:2],
            )
        )
        log(
            f"{impact} θ̇0 error {err:g}: ‖x⊥lin − x⊥nonlin‖/‖x⊥lin‖ at the end of phase 2 = {rel:.2e} "
            f"(max along the path, per component scaled: {rel_traj:.2e})"
        )
        plt.close(
            plots.transverse_plot(
                times,
                lin,
                non,
                path=out / f"ch08_xperp_{impact}_{gait.name}_{err:g}.png",
                labels=LABELS,
                title=f"θ̇0 error {err:g} rad/s, phases 1–2 ({gait.name}, {impact} impact)",
            )
        )
    return dict(
        gait=gait.name,
        impact=impact,
        thetadot0=float(gait.thetadot0),
        grid=grid,
        multipliers_abs=np.abs(tr.multipliers(tr.monodromy(tm.jumps, tm.transitions))),
        runs=runs,
    )


def main(argv=None):
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--gait", default="2_velocity_small", help="published gait id for the thesis-mode study")
    args = p.parse_args(argv)
    out = setup(args)
    log = Progress("ch08")
    errors = (0.01,) if args.quick else (0.01, 0.05)
    grid = 24 if args.quick else 64
    run_studies(
        "ch08_linear_vs_nonlinear",
        lambda gait, impact: study(gait, impact, errors, grid, out, log),
        args.gait,
        out,
        log,
        quick=args.quick,
        law="ÿ = 0 (v = 0), unsaturated",
    )


if __name__ == "__main__":
    main()
