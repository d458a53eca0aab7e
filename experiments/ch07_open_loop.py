"""Thesis ch. 7: full-order (10-state) open-loop runs from perturbed initial states.

The nominal torques of the reduced cycle are replayed against time within each phase
(:class:`semiquad_jax.NominalTorque`, saturated at 40 N m) on the full model from the nominal
start with errors: θ̇0 + 0.02, 0.05, 0.2, 0.7 rad/s (thesis §7.2.1) and q2 + δ1, q5 + δ2 with
(δ1, δ2) = (0.01, 0.055) (and (0.02, 0.11) without --quick; §7.2.2).  For each run: where it fails
(cycle and phase, counting phases 1..4 within a cycle), how many cycles it completes, and the
state error at the start of every completed cycle.  Thesis-mode gait: a published one
(default 2_velocity_small, the short-step gait closest to the thesis's ch. 7 gait); in rigid mode
the designed gait semiquad_jax/data/rigid_medium_deg3.json if it exists.

    python experiments/ch07_open_loop.py [--quick] [--gait ID] --out DIR
"""

from __future__ import annotations

import numpy as np
from _common import Progress, parser, run_studies, setup

THETADOT_ERRORS = (0.02, 0.05, 0.2, 0.7)
CONSTRAINT_ERRORS = ((0.01, 0.055), (0.02, 0.11))


def error_cases(quick: bool):
    cases = [("nominal", {})]
    cases += [(f"thetadot+{d:g}", {"thetadot": d}) for d in THETADOT_ERRORS]
    for d1, d2 in CONSTRAINT_ERRORS[: 1 if quick else None]:
        cases.append((f"q2+{d1:g},q5+{d2:g}", {"q2": d1, "q5": d2}))
    return cases


def describe_run(fs, x0_nominal, cycles):
    from semiquad_jax.hybrid import status_message

    failed = int(fs.failed_phase)
    x_start = np.asarray(fs.x_start)
    done = int(fs.cycles_completed)
    starts = [x_start[4 * c] for c in range(min(done + 1, cycles))]
    if done == cycles:
        starts.append(np.asarray(fs.x_final))
    errors = [np.asarray(x) - np.asarray(x0_nominal) for x in starts]
    return dict(
        status=status_message(int(fs.status), 0).split(":")[0] if failed else "ok",
        message=status_message(int(fs.status), (failed - 1) % 4 + 1 if failed else 0),
        failed_cycle=(failed - 1) // 4 + 1 if failed else None,
        failed_phase_in_cycle=(failed - 1) % 4 + 1 if failed else None,
        cycles_completed=done,
        phase_durations=np.asarray(fs.duration)[: failed or None].tolist(),
        max_abs_torque=float(fs.max_abs_torque),
        cycle_start_thetadot_error=[float(e[5]) for e in errors],
        cycle_start_state_error_norm=[float(np.linalg.norm(e)) for e in errors],
    )


def study(gait, impact, cycles, quick, out, log):
    import matplotlib.pyplot as plt

    import semiquad_jax as sq
    from semiquad_jax import full, plots

    config = sq.SimConfig.for_impact(impact)
    sol = sq.simulate_reduced(gait, config=config)
    if int(sol.status) != 0:
        log(f"{gait.name} ({impact}): the nominal reduced cycle fails ({int(sol.status)}); skipped")
        return dict(gait=gait.name, impact=impact, skipped="nominal reduced cycle fails")
    x0 = full.nominal_start(sol)
    runs, sols = {}, {}
    for name, errors in error_cases(quick):
        fs = full.simulate_full(
            sol, full.perturb_state(x0, errors), full.NominalTorque(), config=config, cycles=cycles
        )
        runs[name] = dict(errors=errors, **describe_run(fs, x0, cycles))
        sols[name] = fs
        r = runs[name]
        where = (
            f"fails in cycle {r['failed_cycle']} phase {r['failed_phase_in_cycle']} ({r['status']})"
            if r["failed_cycle"]
            else f"completes {cycles} cycles"
        )
        err = ", ".join(f"{e:+.3f}" for e in r["cycle_start_thetadot_error"])
        log(f"{impact:6s} {gait.name}: {name:16s} {where}; θ̇ error at cycle starts [{err}] rad/s")
    tag = f"{impact}_{gait.name}"
    td = [n for n in sols if n == "nominal" or n.startswith("thetadot")]
    plt.close(
        plots.phase_portrait(
            [sols[n] for n in td],
            td,
            path=out / f"ch07_phase_thetadot_{tag}.png",
            title=f"open loop, θ̇0 errors ({gait.name}, {impact} impact)",
        )
    )
    qc = [n for n in sols if n == "nominal" or n.startswith("q2")]
    plt.close(
        plots.phase_portrait(
            [sols[n] for n in qc],
            qc,
            path=out / f"ch07_phase_q2q5_{tag}.png",
            title=f"open loop, q2/q5 errors ({gait.name}, {impact} impact)",
        )
    )
    plt.close(plots.joint_trajectories(sol, sols[qc[1]], path=out / f"ch07_joints_q2q5_{tag}.png"))
    plt.close(plots.torques(sol, sols[qc[1]], path=out / f"ch07_torques_q2q5_{tag}.png"))
    log(f"{impact}: figures written")
    return dict(gait=gait.name, impact=impact, cycles=cycles, nominal_T_tot=float(sol.total_time), runs=runs)


def main(argv=None):
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--gait", default="2_velocity_small", help="published gait id for the thesis-mode study")
    p.add_argument("--cycles", type=int, default=None, help="cycles per run (default 2 quick, 3 otherwise)")
    args = p.parse_args(argv)
    out = setup(args)
    log = Progress("ch07")
    cycles = args.cycles or (2 if args.quick else 3)
    run_studies(
        "ch07_open_loop",
        lambda gait, impact: study(gait, impact, cycles, args.quick, out, log),
        args.gait,
        out,
        log,
        quick=args.quick,
        law="NominalTorque (saturated at 40 N m)",
    )


if __name__ == "__main__":
    main()
