"""Run one multi-start design and write its result JSON (used for the numbers in the report)."""

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import jax  # noqa: E402
from _weights import add_weight_argument, weight_overrides  # noqa: E402  (same folder)

from semiquad_jax.design import DesignSettings, DesignSpace, design  # noqa: E402
from semiquad_jax.design.problem.objective import ObjectiveWeights  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--degree", type=int, default=3)
ap.add_argument("--step", default="medium")
ap.add_argument("--impact", default="rigid")
ap.add_argument("--objective", default="energy")
ap.add_argument("--starts", type=int, default=64)
ap.add_argument("--steps", type=int, default=300)
ap.add_argument("--seed", type=int, default=0)
ap.add_argument("--polish", type=int, default=32)
ap.add_argument("--lr", type=float, default=0.03)
ap.add_argument("--screen", type=int, default=1)
ap.add_argument("--realisable", action="store_true")
ap.add_argument("--torque-margin", type=float, default=None, help="fraction of 40 N m kept free for control")
ap.add_argument(
    "--invariance", type=float, default=None, help="weight of the closing-impact invariance residual"
)
ap.add_argument("--clearance-margin", type=float, default=None, help="swing-foot clearance kept free [m]")
ap.add_argument(
    "--trailing-margin", type=float, default=None, help="trailing-foot lift-off velocity kept [m/s]"
)
ap.add_argument(
    "--lift-off-margin",
    type=float,
    default=None,
    help="trailing-foot lift-off velocity kept [m/s] without --realisable",
)
ap.add_argument("--objective-weights", default=None, help="JSON dict of cost weights (a mixed objective)")
add_weight_argument(ap)
ap.add_argument("--out", required=True)
ap.add_argument("--save-dir", default=None)
ap.add_argument("--cache", default="/tmp/semiquad_jax_cache")
a = ap.parse_args()
jax.config.update("jax_compilation_cache_dir", a.cache)
step = a.step if a.step in ("small", "medium", "long") else float(a.step)
space = DesignSpace(a.degree, step, a.impact)
overrides = {
    k: v
    for k, v in (
        ("torque_margin", a.torque_margin),
        ("invariance", a.invariance),
        ("clearance_margin", a.clearance_margin),
        ("trailing_margin", a.trailing_margin),
        ("lift_off_margin", a.lift_off_margin),
    )
    if v is not None
}
overrides.update(weight_overrides(ap, a.weight))
res = design(
    space,
    json.loads(a.objective_weights) if a.objective_weights else a.objective,
    starts=a.starts,
    seed=a.seed,
    realisable=a.realisable,
    weights=ObjectiveWeights(**overrides) if overrides else None,
    settings=DesignSettings(steps=a.steps, polish=a.polish, learning_rate=a.lr, screen=a.screen),
    save_dir=a.save_dir,
    command=" ".join(sys.argv),
)
Path(a.out).parent.mkdir(parents=True, exist_ok=True)
Path(a.out).write_text(json.dumps(res, indent=1))
print(
    json.dumps(
        {k: res[k] for k in ("counts", "timings", "value_and_grad_per_s", "best_violation", "binding")},
        indent=1,
    )
)
for r in res["results"][:10]:
    m = r["metrics"]
    print(
        r["start"],
        r["feasible"],
        r["realisable"],
        m["status"],
        "CoT",
        m["cost_of_transport"],
        "T",
        m["T_tot"],
        "per",
        m["periodicity_residual"],
        "tau",
        m["max_abs_torque"],
        "clr",
        m["min_clearance"],
        "fastres",
        r["fast_residual"],
        "bind",
        r["binding"],
        r["penalty_total"],
    )
