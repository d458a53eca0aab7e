"""The constrained solver beside the penalty path on the same random starts and margins.

    python benchmarks/solver_comparison.py --starts 256 --out benchmarks/results/solver_comparison_256.json

Both start from the same PRNG seed (the same random starts): the penalty path is
:func:`semiquad_jax.design.penalty.multistart.design` with the margins as penalty weights
(:func:`~semiquad_jax.design.problem.constraints.penalty_weights`), its `--polish` best members verified; the
constrained path is :func:`~semiquad_jax.design.constrained.search.constrained_design`.  Every verified gait
of either is checked against the same margins with the simulator of record
(:func:`~semiquad_jax.design.constrained.margins.confirmed`).  Writes feasible and realisable counts, best cost,
wall time and the load average.
"""

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))
import jax  # noqa: E402
from _machine import load_average, machine_info  # noqa: E402

from semiquad_jax import metrics  # noqa: E402
from semiquad_jax.design import DesignSettings, DesignSpace, design  # noqa: E402
from semiquad_jax.design.constrained.margins import confirmed  # noqa: E402
from semiquad_jax.design.constrained.search import constrained_design  # noqa: E402
from semiquad_jax.design.problem.constraints import Margins, penalty_weights  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--degree", type=int, default=3)
ap.add_argument("--step-length", type=float, default=0.0636)
ap.add_argument("--starts", type=int, default=256)
ap.add_argument("--seed", type=int, default=0)
ap.add_argument("--steps", type=int, default=300, help="Adam steps of the penalty path")
ap.add_argument("--polish", type=int, default=32, help="members the penalty path verifies")
ap.add_argument("--lift-off", type=float, default=0.01)
ap.add_argument("--friction", type=float, default=0.1)
ap.add_argument("--torque", type=float, default=0.05)
ap.add_argument("--normal-force", type=float, default=30.0)
ap.add_argument("--skip", choices=("penalty", "constrained"), default=None)
ap.add_argument("--out", required=True)
ap.add_argument("--cache", default=str(Path.home() / ".cache" / "semiquad_jax" / "xla"))
a = ap.parse_args()
jax.config.update("jax_compilation_cache_dir", a.cache)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

space = DesignSpace(a.degree, a.step_length, "rigid")
margins = Margins(lift_off=a.lift_off, friction=a.friction, torque=a.torque, normal_force=a.normal_force)


def margins_of(mj: dict) -> dict | None:
    """Simulator margins from a metrics_to_json record (those of margins.simulator_margins)."""
    if mj.get("status") != "ok":
        return None
    return metrics.margins_to_json(metrics.margins_from_metrics(mj))


report = dict(machine=machine_info(), margins=margins.__dict__, starts=a.starts, seed=a.seed, degree=a.degree,
              step_length=a.step_length)  # fmt: skip
if a.skip != "penalty":
    load0 = load_average()
    t0 = time.perf_counter()
    res = design(space, "energy", starts=a.starts, seed=a.seed, realisable=True, weights=penalty_weights(margins),
                 settings=DesignSettings(steps=a.steps, polish=a.polish), verbose=True)  # fmt: skip
    wall = time.perf_counter() - t0
    ok = [r for r in res["results"] if confirmed(margins_of(r["metrics"]), margins, r["realisable"])[0]]
    feas = [r for r in res["results"] if r["feasible"]]
    report["penalty"] = dict(
        wall_s=wall,
        load_average_before=load0,
        load_average_after=load_average(),
        counts=res["counts"],
        feasible_distinct=len(feas),
        realisable_with_margins=len(ok),
        best_cost_feasible=min((r["cost"] for r in feas), default=None),
        best_cost_realisable=min((r["cost"] for r in ok), default=None),
    )
if a.skip != "constrained":
    load0 = load_average()
    t0 = time.perf_counter()
    res = constrained_design(space, "energy", margins, starts=a.starts, seed=a.seed, save=0)
    wall = time.perf_counter() - t0
    report["constrained"] = dict(
        wall_s=wall,
        load_average_before=load0,
        load_average_after=load_average(),
        counts=res["counts"],
        timings=res["timings"],
        best_cost_realisable=res["results"][0]["cost"] if res["results"] else None,
        best=res["results"][0]["metrics"] if res["results"] else None,
    )
Path(a.out).parent.mkdir(parents=True, exist_ok=True)
Path(a.out).write_text(json.dumps(report, indent=1, default=float) + "\n")
print(json.dumps({k: v for k, v in report.items() if k in ("penalty", "constrained")}, default=float)[:2000])
