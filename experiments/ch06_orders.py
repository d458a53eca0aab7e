"""Thesis ch. 6: the published gaits (Appendix A) re-simulated, and optionally re-designed.

For each gait of ``semiquad_jax/data/thesis_gaits.json``: one reduced cycle in thesis mode
(velocity-preserving impact, docs/model.md §4) and in rigid mode; T_tot against the published value,
status, the metrics of :func:`semiquad_jax.gait_metrics`; phase portraits per mode.
With ``--design`` the multi-start search of :mod:`semiquad_jax.design` is run for the orders and
step lengths asked for, and its best gaits are summarised.

    python experiments/ch06_orders.py [--quick] [--design] --out DIR

--quick keeps the order-2 gaits only (one compilation per mode).
"""

from __future__ import annotations

import json

from _common import THESIS_GAITS, Progress, parser, setup, write_json

METRIC_KEYS = (
    "T_tot",
    "phase_times",
    "periodicity_residual",
    "max_abs_torque",
    "min_clearance",
    "step_length",
    "speed",
    "froude",
    "cost_of_transport",
    "torque_squared_per_distance",
    "thetadot_after_impacts",
    "feasible",
    "realisable",
)


def simulate_published(gaits, published, impact, log):
    import equinox as eqx

    import semiquad_jax as sq
    from semiquad_jax.metrics import gait_metrics, metrics_to_json

    config = sq.SimConfig.for_impact(impact)
    metrics_fn = eqx.filter_jit(gait_metrics)
    rows, sols = [], []
    for gait in gaits:
        sol = sq.simulate_reduced(gait, config=config)
        m = metrics_to_json(metrics_fn(sol))
        t_pub = published[gait.name]["T_tot"]
        row = dict(
            id=gait.name,
            order=gait.degree,
            impact=impact,
            status=m["status"],
            failed_phase=m["failed_phase"],
            message=m["message"],
            T_tot_published=t_pub,
            T_tot_relative_error=(m["T_tot"] - t_pub) / t_pub if m["status"] == "ok" else None,
            f_published=published[gait.name].get("f"),
            **{k: m[k] for k in METRIC_KEYS},
        )
        rows.append(row)
        sols.append(sol)
        err = f"{100 * row['T_tot_relative_error']:+.2f}%" if row["T_tot_relative_error"] is not None else "—"
        log(
            f"{impact:6s} {gait.name:18s} {m['status']:18s} phase {m['failed_phase'] or '-'}  "
            f"T_tot {m['T_tot']:.4f} s (published {t_pub:.4f}, {err})"
        )
    return rows, sols


def run_design(args, log):
    try:
        from semiquad_jax.design import DesignSpace, design
    except ImportError as err:
        log(f"--design skipped: semiquad_jax.design not importable ({err})")
        return None
    out = []
    for degree in args.orders:
        for step in args.steps:
            space = DesignSpace(degree=degree, step=step, impact=args.design_impact)
            log(
                f"design: order {degree}, step {step}, {args.design_impact} impact, "
                f"{args.starts} starts × {args.adam_steps} Adam steps, objective {args.objective}"
            )
            res = design(space, args.objective, starts=args.starts, steps=args.adam_steps, verbose=True)
            best = next((r for r in res["results"] if r["feasible"]), None)
            summary = dict(
                order=degree,
                step=step,
                impact=args.design_impact,
                objective=args.objective,
                counts=res["counts"],
                best=None if best is None else {k: best["metrics"].get(k) for k in METRIC_KEYS},
            )
            out.append(summary)
            log(
                f"  counts {res['counts']}; best feasible: "
                + (
                    "none"
                    if best is None
                    else f"T_tot {best['metrics']['T_tot']:.4f} s, CoT {best['metrics']['cost_of_transport']}"
                )
            )
    return out


def main(argv=None):
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--design", action="store_true", help="also run the multi-start gait design")
    p.add_argument("--orders", type=int, nargs="+", default=[2, 3], help="design: Bezier orders")
    p.add_argument("--steps", nargs="+", default=["medium"], help="design: small | medium | long")
    p.add_argument("--objective", default="energy", help="design: energy | torque | speed | periodicity")
    p.add_argument("--design-impact", default="thesis", choices=("thesis", "rigid"))
    p.add_argument("--starts", type=int, default=16, help="design: random starts")
    p.add_argument("--adam-steps", type=int, default=100, help="design: Adam steps")
    args = p.parse_args(argv)
    out = setup(args)
    log = Progress("ch06")

    import matplotlib.pyplot as plt

    import semiquad_jax as sq
    from semiquad_jax import plots

    published = {g["id"]: g for g in json.loads(THESIS_GAITS.read_text())["gaits"]}
    gaits = sq.load_gaits(THESIS_GAITS)
    if args.quick:
        gaits = [g for g in gaits if g.degree == 2]
    log(f"{len(gaits)} published gaits: {', '.join(g.name for g in gaits)}")

    result = dict(experiment="ch06_orders", quick=args.quick, gaits=[g.name for g in gaits], runs={})
    for impact in ("thesis", "rigid"):
        rows, sols = simulate_published(gaits, published, impact, log)
        result["runs"][impact] = rows
        fig = plots.phase_portrait(
            sols,
            [g.name for g in gaits],
            path=out / f"ch06_phase_portraits_{impact}.png",
            title=f"published gaits, {impact} impact",
        )
        plt.close(fig)
        for gait, sol in zip(gaits, sols, strict=False):
            if impact == "thesis" and int(sol.status) == 0:
                plt.close(
                    plots.phase_portrait(
                        sol,
                        [gait.name],
                        path=out / f"ch06_phase_{gait.name}.png",
                        title=f"{gait.name} (thesis impact)",
                    )
                )
                if gait.name == "2_velocity_small" or not args.quick:
                    plt.close(plots.stick_animation(sol, out / f"ch06_walk_{gait.name}.gif", frames=40))
        log(f"{impact}: figures written")
    ok = [r for r in result["runs"]["thesis"] if r["T_tot_relative_error"] is not None]
    result["summary"] = dict(
        thesis_ok=len(ok),
        thesis_max_abs_T_tot_relative_error=max((abs(r["T_tot_relative_error"]) for r in ok), default=None),
        rigid_ok=sum(r["status"] == "ok" for r in result["runs"]["rigid"]),
        rigid_failures={
            r["id"]: f"{r['status']} in phase {r['failed_phase']}"
            for r in result["runs"]["rigid"]
            if r["status"] != "ok"
        },
    )
    if args.design:
        result["design"] = run_design(args, log)
    write_json(out / "ch06_orders.json", result)
    log(f"summary: {result['summary']}")
    log(f"wrote {out / 'ch06_orders.json'}")


if __name__ == "__main__":
    main()
