"""Gait design over Bezier degrees × steps × objectives × impact modes (thesis ch. 6).

    python benchmarks/orders.py [--quick] --out benchmarks/results/orders.json

For every combination it runs :func:`semiquad_jax.design.design` and records the success rate
(feasible and realisable members of the K starts, after polish and verification), the best cost
of transport and T_tot among feasible members, their max |τ|, and the wall time (compile
included: each combination compiles its own functions; a persistent compilation cache is used).
Writes the JSON and a markdown table beside it.  --quick: degrees 2–3, medium step, energy,
rigid, 8 starts, 20 steps.  --elevate G: the degrees of a setting run in increasing order and
up to G feasible gaits of degree n − 1 replace random starts of degree n, elevated exactly
(:meth:`~semiquad_jax.gait.Gait.elevated`: the same curves; from degree 3 on, where the rules
are the same at every degree, a seeded feasible gait stays feasible, so degree n is never worse
than degree n − 1; a degree-2 gait lacks the closing-impact rule of degree ≥ 3 and is only a
start there); the table splits the feasible members into random and seeded.  The design runs
on the θ-domain fast path and every reported gait is verified by the event-based simulator
(rtol 1e-12).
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

from semiquad_jax.cli import simulate_summary  # noqa: E402
from semiquad_jax.design import DesignSettings, DesignSpace, design  # noqa: E402
from semiquad_jax.design.results import gait_of_record  # noqa: E402
from semiquad_jax.gait import atomic_write_text, save_gait  # noqa: E402


def run(args, out: Path | None = None) -> dict:
    if args.quick:
        degrees, steps, objectives, impacts, starts, n_steps = (
            [2, 3],
            ["medium"],
            ["energy"],
            ["rigid"],
            8,
            20,
        )
    else:
        degrees, steps, objectives, impacts = args.degrees, args.step_lengths, args.objectives, args.impacts
        starts, n_steps = args.starts, args.steps
    degrees = sorted(degrees)
    settings = dict(
        quick=args.quick,
        starts=starts,
        steps=n_steps,
        seed=args.seed,
        degrees=degrees,
        step_lengths=steps,
        objectives=objectives,
        impacts=impacts,
        elevate=args.elevate,
        seed_gaits=list(getattr(args, "seed_gaits", None) or []),
    )
    rows = []
    for step, objective, impact in itertools.product(steps, objectives, impacts):
        # Seeds: feasible gaits of the previous degree of this setting (--elevate), then the
        # --seed-gaits of the step that fit the degree; at most G (--elevate) or 8 of them.
        external, previous = _seed_gaits(args, step, impact), []
        for degree in degrees:
            t0 = time.perf_counter()
            space = DesignSpace(degree, step, impact)
            seeds = (previous + [g for g in external if g.degree <= degree])[: args.elevate or 8]
            res = design(
                space,
                objective,
                starts=starts,
                seed=args.seed,
                settings=DesignSettings(steps=n_steps, polish=min(max(8, len(seeds) + 4), starts)),
                verbose=args.verbose,
                seed_gaits=seeds or None,
            )
            feas = [r for r in res["results"] if r["feasible"]]
            best_cot = min(feas, key=lambda r: r["metrics"]["cost_of_transport"], default=None)
            best_t = min(feas, key=lambda r: r["metrics"]["T_tot"], default=None)
            best = best_cot if objective == "energy" else best_t
            c = res["counts"]
            row = dict(
                degree=degree,
                step=step,
                objective=objective,
                impact=impact,
                starts=c["starts"],
                feasible=c["feasible"],
                realisable=c["realisable"],
                success_rate=c["feasible"] / c["starts"],
                seeded=c.get("seeded", 0),
                feasible_random=c.get("feasible_random", c["feasible"]),
                feasible_seeded=c.get("feasible_seeded", 0),
                best_from_seed=bool(best["seeded"]) if best else None,
                best_cost_of_transport=best_cot["metrics"]["cost_of_transport"] if best_cot else None,
                best_T_tot=best_t["metrics"]["T_tot"] if best_t else None,
                max_abs_torque=best["metrics"]["max_abs_torque"] if best else None,
                wall_s=time.perf_counter() - t0,
                value_and_grad_per_s=res["value_and_grad_per_s"],
            )
            if not feas:
                row.update(best_violation=res["best_violation"], binding=res["binding"])
            else:  # the best gait through `semiquad simulate --full` (reduced and 10-state model)
                best_gait = gait_of_record(space, best, f"deg{degree}_{step}_{objective}_{impact}")
                if out is not None:  # saved beside the table: <out stem>_gaits/<name>.json
                    path = out.parent / f"{out.stem}_gaits" / f"{best_gait.name}.json"
                    path.parent.mkdir(parents=True, exist_ok=True)
                    save_gait(
                        best_gait,
                        path,
                        dict(space=space.describe(), objective=objective, metrics=best["metrics"]),
                    )
                    row["gait_file"] = str(path)
                check = simulate_summary(best_gait, impact, full=True, cycles=2, lift_off_contact=False)
                fm = check["full"]
                row.update(
                    simulate_feasible=check["feasible"],
                    full_status=fm.get("status"),
                    full_cycles=fm.get("cycles_completed"),
                    full_residual_per_cycle=fm.get("periodicity_residual_norm_per_cycle"),
                    invariance_residual=check["invariance_residual"],
                    trailing_foot_vy=check["trailing_foot_vy"],
                )
                if impact == "rigid" and min(check["trailing_foot_vy"]) < 0:
                    # The lifting foot starts into the floor: the single-foot impact model lets
                    # it sink (µm; the swing-foot event may or may not see it), the complementary
                    # contact (the full model's default) stops it there.
                    fc = simulate_summary(best_gait, impact, full=True, cycles=2, lift_off_contact=True)[
                        "full"
                    ]
                    row.update(
                        full_contact_status=fc.get("status"),
                        full_contact_residual_per_cycle=fc.get("periodicity_residual_norm_per_cycle"),
                    )
            # Feasible gaits of this degree, best first, seed the next degree (same curves).
            previous = (
                [
                    gait_of_record(space, r, f"deg{degree}_{r['start']}")
                    for r in sorted(feas, key=lambda r: r["cost"] if r["cost"] is not None else float("inf"))
                ]
                if args.elevate
                else []
            )
            rows.append(row)
            print(json.dumps(row), flush=True)
            if out is not None:  # partial results survive an interruption
                _write(
                    out,
                    dict(
                        settings=settings, devices=[str(d) for d in jax.devices()], rows=rows, complete=False
                    ),
                )
    return dict(settings=settings, devices=[str(d) for d in jax.devices()], rows=rows, complete=True)


def _seed_gaits(args, step: str, impact: str) -> list:
    """The --seed-gaits of `step`: gait JSON files, or design result JSON files (benchmarks/
    run_design.py --out) whose feasible results are taken, cheapest first."""
    from semiquad_jax.gait import load_gaits

    gaits = []
    for item in getattr(args, "seed_gaits", None) or []:
        name, _, path = item.partition("=")
        if name != step:
            continue
        data = json.loads(Path(path).read_text())
        if isinstance(data, dict) and "results" in data:
            if data["space"]["impact"] != impact:
                continue
            space = DesignSpace(data["space"]["degree"], data["space"]["step"], impact)
            feas = sorted((r for r in data["results"] if r["feasible"]), key=lambda r: r["cost"])
            gaits += [gait_of_record(space, r, f"seed_{r['start']}") for r in feas]
        else:
            gaits += load_gaits(path)
    return gaits


def _write(out: Path, result: dict) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, json.dumps(result, indent=1) + "\n")
    atomic_write_text(out.with_suffix(".md"), markdown(result))


def markdown(result: dict) -> str:
    head = (
        "| degree | step | objective | impact | feasible/K (random + seeded) | realisable | best CoT | "
        "best T_tot [s] | max abs τ [N m] | full model, 2 cycles (‖Δx‖ per cycle) | wall [s] | "
        "binding (none feasible) |"
    )
    lines = [head, "|" + "---|" * 12]

    def fmt(v, spec=".4g"):
        return "—" if v is None else format(v, spec)

    for r in result["rows"]:
        binding = f"{r['binding']} ({r['best_violation']:.3g})" if r.get("binding") else ""
        full = "—"
        if r.get("full_status"):
            per = ", ".join(f"{v:.0e}" for v in r.get("full_residual_per_cycle") or [])
            full = f"{r['full_status']} ({per})"
            if r.get("full_contact_status"):
                per = ", ".join(f"{v:.0e}" for v in r.get("full_contact_residual_per_cycle") or [])
                full += f"; with lift-off contact {r['full_contact_status']} ({per})"
        feasible = f"{r['feasible']}/{r['starts']}"
        if r.get("seeded"):
            star = " (best: seeded)" if r.get("best_from_seed") else ""
            feasible += f" ({r['feasible_random']} + {r['feasible_seeded']} of {r['seeded']}){star}"
        lines.append(
            f"| {r['degree']} | {r['step']} | {r['objective']} | {r['impact']} | {feasible} | "
            f"{r['realisable']} | {fmt(r['best_cost_of_transport'])} | {fmt(r['best_T_tot'])} | "
            f"{fmt(r['max_abs_torque'])} | {full} | {r['wall_s']:.0f} | {binding} |"
        )
    s = result["settings"]
    lines.append("")
    if s.get("elevate"):
        lines.append(
            f"--elevate {s['elevate']}: up to {s['elevate']} feasible gaits of the degree before (same "
            "setting) replace random starts, elevated exactly (same curves); 'random + seeded' splits "
            "the feasible members by origin."
        )
    for item in s.get("seed_gaits") or []:
        lines.append(
            f"--seed-gaits {item}: feasible gaits of that search are seeds of the step (after the "
            "elevated ones)."
        )
    if any(r.get("full_contact_status") for r in result["rows"]):
        lines.append(
            "Full model: constraint PD from the nominal start, single-foot impacts; where the lifting "
            "foot starts into the floor (trailing-foot v_y < 0 after an impact) also with the "
            "complementary lift-off contact, which stops it there (‖Δx‖ then measures the departure "
            "from the reduced orbit that this causes)."
        )
    lines.append(
        f"K = {s['starts']} starts, {s['steps']} Adam steps, seed {s['seed']}; "
        f"devices {', '.join(result['devices'])}{'' if result.get('complete', True) else ' (partial)'}"
    )
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--starts", type=int, default=64)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--degrees", type=int, nargs="+", default=[2, 3, 4, 5, 6])
    ap.add_argument("--step-lengths", nargs="+", default=["small", "medium", "long"])
    ap.add_argument("--objectives", nargs="+", default=["energy", "speed"])
    ap.add_argument("--impacts", nargs="+", default=["rigid", "thesis"])
    ap.add_argument(
        "--elevate",
        type=int,
        default=0,
        metavar="G",
        help="seed each degree with up to G feasible gaits of the degree before (exact degree "
        "elevation); 0 = random starts only (default)",
    )
    ap.add_argument(
        "--seed-gaits",
        action="append",
        default=[],
        metavar="STEP=FILE",
        help="gaits that replace random starts of a step at every degree >= theirs (after the "
        "elevated ones): a gait JSON or a design result JSON of benchmarks/run_design.py (its "
        "feasible results); repeatable",
    )
    ap.add_argument("--verbose", action="store_true")
    ap.add_argument("--cache", default="/tmp/semiquad_jax_cache")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "orders.json"))
    args = ap.parse_args(argv)
    jax.config.update("jax_compilation_cache_dir", args.cache)
    out = Path(args.out)
    result = run(args, out)
    _write(out, result)
    print(markdown(result))


if __name__ == "__main__":
    main()
