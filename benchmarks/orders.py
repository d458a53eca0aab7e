"""Gait design over Bezier degrees × steps × objectives × impact modes (thesis ch. 6).

    python benchmarks/orders.py [--quick] --out benchmarks/results/orders.json

For every combination it runs :func:`semiquad_jax.design.design` and records the success rate
(feasible and realisable members of the K starts, after polish and verification), the best cost
of transport and T_tot among feasible members, their max |τ|, and the wall time (compile
included: each combination compiles its own functions; a persistent compilation cache is used).
Writes the JSON and a markdown table beside it.  --quick: degrees 2–3, medium step, energy,
rigid, 8 starts, 20 steps.  The design runs on the θ-domain fast path and every
reported gait is verified by the event-based simulator (rtol 1e-12).
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import jax  # noqa: E402

from semiquad_jax.design import DesignSettings, DesignSpace, design  # noqa: E402


def run(args) -> dict:
    if args.quick:
        degrees, steps, objectives, impacts, starts, n_steps = [2, 3], ["medium"], ["energy"], ["rigid"], 8, 20
    else:
        degrees, steps, objectives, impacts = [2, 3, 4, 5, 6], ["small", "medium", "long"], ["energy", "speed"], [
            "rigid", "thesis"]
        starts, n_steps = args.starts, args.steps
    rows = []
    for degree, step, objective, impact in itertools.product(degrees, steps, objectives, impacts):
        t0 = time.perf_counter()
        res = design(DesignSpace(degree, step, impact), objective, starts=starts, seed=args.seed,
                     settings=DesignSettings(steps=n_steps, polish=min(8, starts)), verbose=args.verbose)
        feas = [r for r in res["results"] if r["feasible"]]
        best_cot = min(feas, key=lambda r: r["metrics"]["cost_of_transport"], default=None)
        best_t = min(feas, key=lambda r: r["metrics"]["T_tot"], default=None)
        row = dict(degree=degree, step=step, objective=objective, impact=impact, starts=res["counts"]["starts"],
                   feasible=res["counts"]["feasible"], realisable=res["counts"]["realisable"],
                   success_rate=res["counts"]["feasible"] / res["counts"]["starts"],
                   best_cost_of_transport=best_cot["metrics"]["cost_of_transport"] if best_cot else None,
                   best_T_tot=best_t["metrics"]["T_tot"] if best_t else None,
                   max_abs_torque=best_cot["metrics"]["max_abs_torque"] if best_cot else None,
                   wall_s=time.perf_counter() - t0, value_and_grad_per_s=res["value_and_grad_per_s"])
        rows.append(row)
        print(json.dumps(row), flush=True)
    return dict(settings=dict(quick=args.quick, starts=starts, steps=n_steps, seed=args.seed),
                devices=[str(d) for d in jax.devices()], rows=rows)


def markdown(result: dict) -> str:
    head = "| degree | step | objective | impact | feasible/K | realisable | best CoT | best T_tot [s] | max abs τ [N m] | wall [s] |"
    lines = [head, "|" + "---|" * 10]

    def fmt(v, spec=".4g"):
        return "—" if v is None else format(v, spec)

    for r in result["rows"]:
        lines.append(f"| {r['degree']} | {r['step']} | {r['objective']} | {r['impact']} | {r['feasible']}/{r['starts']} | "
                     f"{r['realisable']} | {fmt(r['best_cost_of_transport'])} | {fmt(r['best_T_tot'])} | "
                     f"{fmt(r['max_abs_torque'])} | {r['wall_s']:.0f} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--starts", type=int, default=64)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--verbose", action="store_true")
    ap.add_argument("--cache", default="/tmp/semiquad_jax_cache")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "orders.json"))
    args = ap.parse_args(argv)
    jax.config.update("jax_compilation_cache_dir", args.cache)
    result = run(args)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    out.with_suffix(".md").write_text(markdown(result))
    print(markdown(result))


if __name__ == "__main__":
    main()
