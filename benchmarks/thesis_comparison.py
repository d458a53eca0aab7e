"""Fair comparison with the published gaits, in thesis mode (the thesis's own impact model).

    python benchmarks/thesis_comparison.py [--quick] [--starts K] --out benchmarks/results/thesis_comparison.json

For every published gait of ``semiquad_jax/data/thesis_gaits.json``: the same degree, step, start
and impact configurations and the same model (``--impact thesis``); our design from random starts
with the gait's own objective —

* energy gaits: minimise the cost of transport with T_tot no longer than the published gait's
  (a penalty T_tot ≤ 0.999·T_pub);
* velocity gaits: minimise T_tot with |τ| ≤ 40 N m (the default torque constraint);

and both the published and the designed gait evaluated by the same function as
``semiquad simulate FILE --impact thesis --json`` (:func:`semiquad_jax.cli.simulate_summary`,
rtol = atol = 1e-12).  Writes the JSON, a markdown table beside it, and the designed gaits under
``<out stem>_gaits/``.  Our design additionally imposes C¹ continuity at the θ̇ = 0 switches,
which the published gaits do not satisfy: a restriction on our side, not an advantage.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import jax  # noqa: E402

from semiquad_jax.cli import simulate_summary  # noqa: E402
from semiquad_jax.design import DesignSettings, DesignSpace, design  # noqa: E402
from semiquad_jax.design.problem.objective import ObjectiveWeights  # noqa: E402
from semiquad_jax.gait import THESIS_GAITS_FILE, load_gait, load_gaits  # noqa: E402

KEYS = (
    "status",
    "T_tot",
    "cost_of_transport",
    "max_abs_torque",
    "min_clearance",
    "periodicity_residual",
    "feasible",
    "realisable",
)


def _pick(summary: dict) -> dict:
    return {k: summary.get(k) for k in KEYS}


def compare_one(entry: dict, gait, args, out_dir: Path) -> dict:
    t0 = time.perf_counter()
    published = simulate_summary(gait, "thesis")
    kind = "energy" if entry["objective"] == "energy" else "speed"
    space = DesignSpace(int(entry["order"]), entry["step"], "thesis", c1=not args.no_c1)
    weights = None
    if kind == "energy" and published["T_tot"] is not None:
        weights = ObjectiveWeights(max_cycle_time=0.999 * published["T_tot"])
    settings = DesignSettings(steps=args.steps, polish=min(16, args.starts))
    # --seed-published: the published gait replaces one random start (a local improvement of
    # the published design; with the C¹ rule its second columns of P2/P4 are re-derived).  Its
    # lift phases stop before their interval ends; the design space identifies the two, so
    # design() first re-writes it with the same curves ending at the stops
    # (`seed_starts`, `stops_at_interval_ends`).
    seed_gaits = [gait] if args.seed_published else None
    res = design(
        space,
        kind,
        starts=args.starts,
        seed=args.seed,
        settings=settings,
        weights=weights,
        save_dir=out_dir / entry["id"],
        save_best=1,
        verbose=args.verbose,
        command=" ".join(sys.argv),
        seed_gaits=seed_gaits,
    )
    row = dict(
        id=entry["id"],
        degree=space.degree,
        step=space.step_name,
        objective=kind,
        c1=space.rules.c1_at_stop,
        published=_pick(published),
        starts=res["counts"]["starts"],
        feasible=res["counts"]["feasible"],
        design_wall_s=res["timings"]["total_s"],
        seeded_with_published=bool(args.seed_published),
    )
    if res["saved"]:
        best = next(r for r in res["results"] if r["feasible"])
        row["best_from_published_seed"] = bool(best.get("seeded"))
    if res["saved"]:
        designed = simulate_summary(load_gait(res["saved"][0]), "thesis")
        row["designed"] = _pick(designed)
        row["designed_file"] = os.path.relpath(res["saved"][0], ROOT)
        p, d = published, designed
        if kind == "energy":
            row["better"] = bool(
                d["feasible"] and d["cost_of_transport"] < p["cost_of_transport"] and d["T_tot"] <= p["T_tot"]
            )
        else:
            row["better"] = bool(d["feasible"] and d["T_tot"] < p["T_tot"] and d["max_abs_torque"] <= 40.0)
    else:
        row.update(designed=None, better=False, best_violation=res["best_violation"], binding=res["binding"])
    row["wall_s"] = time.perf_counter() - t0
    return row


def markdown(result: dict) -> str:
    lines = [
        "| published gait | objective | C¹ rule | published CoT | ours CoT | published T_tot [s] | ours T_tot [s] | "
        "published max abs τ [N m] | ours max abs τ [N m] | ours better | feasible/K |",
        "|" + "---|" * 11,
    ]

    def fmt(v):
        return "—" if v is None else f"{v:.4g}"

    for r in result["rows"]:
        p, d = r["published"], r["designed"] or {}
        lines.append(
            f"| {r['id']} | {r['objective']} | {'yes' if r.get('c1', True) else 'no'} | {fmt(p['cost_of_transport'])} | {fmt(d.get('cost_of_transport'))} | "
            f"{fmt(p['T_tot'])} | {fmt(d.get('T_tot'))} | {fmt(p['max_abs_torque'])} | "
            f"{fmt(d.get('max_abs_torque'))} | {'yes' if r['better'] else 'no'} | {r['feasible']}/{r['starts']}"
            f"{' (best from the published seed)' if r.get('best_from_published_seed') else ''} |"
        )
    lines.append("")
    lines.append(f"Machine: {result['machine']}; {result['settings']}")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="8 starts, 40 steps, first two gaits")
    ap.add_argument("--starts", type=int, default=64)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--gaits", default=str(THESIS_GAITS_FILE))
    ap.add_argument("--ids", nargs="+", default=None, help="only these published gaits")
    ap.add_argument(
        "--no-c1",
        action="store_true",
        help="no C¹ rule at the θ̇ = 0 switches (the published gaits' own freedom)",
    )
    ap.add_argument(
        "--seed-published",
        action="store_true",
        help="the published gait replaces one random start (reported per row)",
    )
    ap.add_argument("--verbose", action="store_true")
    ap.add_argument("--cache", default="/tmp/semiquad_jax_cache")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "thesis_comparison.json"))
    args = ap.parse_args(argv)
    if args.quick:
        args.starts, args.steps = 8, 40
    jax.config.update("jax_compilation_cache_dir", args.cache)
    entries = json.loads(Path(args.gaits).read_text())["gaits"]
    gaits = load_gaits(args.gaits)
    if args.ids:
        unknown = set(args.ids) - {e["id"] for e in entries}
        if unknown:
            ap.error(f"--ids: unknown gaits {sorted(unknown)}")
        keep = [i for i, e in enumerate(entries) if e["id"] in args.ids]
        entries, gaits = [entries[i] for i in keep], [gaits[i] for i in keep]
    if args.quick:
        entries, gaits = entries[:2], gaits[:2]
    out = Path(args.out)
    gait_dir = out.parent / f"{out.stem}_gaits"
    rows = []
    for entry, gait in zip(entries, gaits, strict=True):
        row = compare_one(entry, gait, args, gait_dir)
        rows.append(row)
        print(json.dumps(row, default=float), flush=True)
    result = dict(
        machine=f"{platform.platform()}, {os.cpu_count()} CPUs, {jax.devices()[0].platform}",
        settings=dict(
            starts=args.starts,
            steps=args.steps,
            seed=args.seed,
            quick=args.quick,
            seed_published=args.seed_published,
            c1=not args.no_c1,
        ),
        rows=rows,
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1, default=float) + "\n")
    out.with_suffix(".md").write_text(markdown(result))
    print(markdown(result))


if __name__ == "__main__":
    main()
