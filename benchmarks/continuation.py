"""Carry a designed gait to another design problem by continuation (step length, or a margin).

    python benchmarks/continuation.py [--gait FILE] --target long [--stages 4] \
        --out benchmarks/results/continuation_medium_to_long.json
    python benchmarks/continuation.py --step-length 0.0636 --margin lift_off_margin=0.045 \
        --out benchmarks/results/continuation_lift_off.json

--target: the front-impact configuration moves in `--stages` steps from the gait's own to the
target's (:func:`semiquad_jax.design.penalty.continuation.step_continuation`).  --margin FIELD=VALUE with
--step-length D: in the free-configuration space of step D, the ObjectiveWeights field grows in
`--stages` steps to VALUE (:func:`~semiquad_jax.design.penalty.continuation.margin_continuation`).  Each
stage is a multi-start design seeded with the previous stage's best feasible gait.  The final gait is saved beside the JSON
(``<out stem>.gait.json``) and checked by the function behind ``semiquad simulate --full``
(reduced and 10-state model).  The default gait is the bundled degree-3 medium gait, itself found
from random starts (``benchmarks/results/design_rigid_medium_deg3_torque_invariant_256.json``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
from _weights import add_weight_argument, weight_overrides  # noqa: E402  (same folder)

from semiquad_jax.cli import simulate_summary  # noqa: E402
from semiquad_jax.design import DesignSettings, DesignSpace, ObjectiveWeights  # noqa: E402
from semiquad_jax.design.penalty.continuation import margin_continuation, step_continuation  # noqa: E402
from semiquad_jax.gait import atomic_write_text, load_gait, save_gait  # noqa: E402

BUNDLED = ROOT / "semiquad_jax" / "data" / "rigid_medium_deg3.json"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gait", default=str(BUNDLED))
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--target", choices=("small", "medium", "long"))
    mode.add_argument(
        "--margin", metavar="FIELD=VALUE", help="an ObjectiveWeights margin to reach (with --step-length)"
    )
    ap.add_argument(
        "--step-length", type=float, default=None, help="free-configuration step length [m] (--margin)"
    )
    ap.add_argument("--realisable", action="store_true", help="stages must be realisable (penalties on)")
    ap.add_argument(
        "--degree", type=int, default=None, help="Bezier degree of the stages (default the gait's)"
    )
    ap.add_argument("--stages", type=int, default=4)
    ap.add_argument("--starts", type=int, default=4, help="members per stage (one is the seed)")
    ap.add_argument(
        "--max-refinements", type=int, default=2, help="halvings of a failing stage before giving up"
    )
    ap.add_argument("--steps", type=int, default=150, help="Adam steps per stage")
    ap.add_argument("--objective", default="torque", choices=("torque", "energy", "speed"))
    ap.add_argument("--torque-margin", type=float, default=0.25)
    ap.add_argument("--clearance-margin", type=float, default=0.003)
    add_weight_argument(ap)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache", default="/tmp/semiquad_jax_cache")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    jax.config.update("jax_compilation_cache_dir", args.cache)
    t0 = time.perf_counter()
    gait = load_gait(args.gait)
    extra = weight_overrides(ap, args.weight)
    weights = ObjectiveWeights(
        torque_margin=args.torque_margin, clearance_margin=args.clearance_margin, **extra
    )
    settings = DesignSettings(steps=args.steps, closing_warmup=0, polish=args.starts)
    common = dict(
        stages=args.stages,
        objective_kind=args.objective,
        starts=args.starts,
        seed=args.seed,
        settings=settings,
        realisable=args.realisable,
        max_refinements=args.max_refinements,
    )
    if args.target:
        res = step_continuation(gait, args.target, degree=args.degree, weights=weights, **common)
        impact = "rigid"
    else:
        field, _, value = args.margin.partition("=")
        if args.step_length is None:
            ap.error("--margin needs --step-length")
        space = DesignSpace(args.degree or gait.degree, args.step_length, "rigid")
        try:
            res = margin_continuation(gait, space, field, float(value), weights=weights, **common)
        except ValueError as err:
            ap.error(f"--margin: {err}")
        impact = space.impact
    out = Path(args.out)
    report = dict(
        command=" ".join(sys.argv),
        gait=args.gait,
        target=args.target,
        margin=args.margin,
        step_length=args.step_length,
        stages=res["stages"],
        success=res["success"],
        failed_at=res.get("failed_at"),
        continuation_s=res["seconds"],
    )
    if res["success"]:
        path = out.with_suffix(".gait.json")
        best = res["record"]
        save_gait(
            res["gait"],
            path,
            metadata=dict(command=report["command"], metrics=best["metrics"], space=res["result"]["space"]),
        )
        check = simulate_summary(res["gait"], impact, full=True, cycles=2, lift_off_contact=False)
        report.update(
            saved=str(path),
            metrics=best["metrics"],
            simulate=dict(
                feasible=check["feasible"],
                T_tot=check["T_tot"],
                cost_of_transport=check["cost_of_transport"],
                max_abs_torque=check["max_abs_torque"],
                invariance_residual=check["invariance_residual"],
                realisable=check["realisable"],
                trailing_foot_vy=check.get("trailing_foot_vy"),
                full=check["full"],
            ),
        )
    report["wall_s"] = time.perf_counter() - t0
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, json.dumps(report, indent=1, default=float) + "\n")
    print(json.dumps({k: report.get(k) for k in ("success", "failed_at", "saved", "wall_s")}, default=float))
    for row in res["stages"]:
        print(json.dumps(row, default=float))
    return 0 if res["success"] else 1


if __name__ == "__main__":
    sys.exit(main())
