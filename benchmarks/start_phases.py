"""Where the search's per-start solve spends its time: StartSolver's phases timed apart.

The starts are those of the must-show search (degree 3, d = 0.0636 m, the must-show margins;
`starts.screened_starts`, then the batched Levenberg–Marquardt steps of `design/constrained/feasibility.py`
where the search takes them or `--feasibility-steps` asks).
Each start, in worker processes as in the search (`solve.solve_starts`), runs

1. the rows phase on the coarse nodes (its solvers in turn, to the hand-off), and where that succeeded
2. the projection onto the fine rows straight from its point (what the search does not do),
3. the SLSQP cost phase from its point, then the projection from there (what the search does),

each timed apart.  The report: the time of each phase summed over the starts (the rows phase of
the starts that fail apart), how many go through each projection, their end costs (median,
least, mean), and how well the rows phase's
cost ranks the end costs (their correlation, and the rank of the best end cost among the starts
sorted by the rows phase's cost).

    python benchmarks/start_phases.py --starts 96 --offset 100 --out FILE.json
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

import numpy as np  # noqa: E402

from semiquad_jax.design.constrained.start_solver import StartSolver  # noqa: E402


class PhaseTimer(StartSolver):
    """StartSolver's phases one after the other, each timed, both projections tried; the
    compiles done first (at the middle of the box), so that no phase's time holds them."""

    def __init__(self, spec):
        super().__init__(spec)
        self.warm_up()

    def __call__(self, x0) -> dict:
        t0 = time.perf_counter()
        rows = self.rows_phase(np.asarray(x0, dtype=float))
        rec = dict(rows_ok=rows["success"], rows_f=rows["f"], rows_iterations=rows["iterations"],
                   rows_solver=rows["rows_solver"],
                   rows_s=time.perf_counter() - t0, x=rows["x"], success=False)  # fmt: skip
        if not rows["success"]:
            return rec
        t0 = time.perf_counter()
        direct = self.project.solve(rows["x"], nearest=True)
        rec.update(direct_ok=direct["success"], direct_f=direct["f"], direct_s=time.perf_counter() - t0)
        t0 = time.perf_counter()
        cost = self.cost.solve(rows["x"], cost=True)
        rec.update(cost_s=time.perf_counter() - t0, cost_iterations=cost["iterations"])
        t0 = time.perf_counter()
        final = self.project.solve(cost["x"], nearest=True)
        rec.update(final_ok=final["success"], final_f=final["f"], final_s=time.perf_counter() - t0)
        rec.update(success=final["success"], x=final["x"])
        return rec


def summarise(recs: list[dict]) -> dict:
    """The phases' totals over the starts and how the rows phase's cost ranks the end costs."""
    on = [r for r in recs if r["rows_ok"]]
    total = lambda key, rs: float(sum(r[key] for r in rs))  # noqa: E731
    out = dict(
        starts=len(recs),
        rows_ok=len(on),
        rows_by_solver={
            name: sum(r.get("rows_solver") == name for r in on)
            for name in sorted({r.get("rows_solver") for r in on})
        },
        rows_s=total("rows_s", recs),
        rows_s_failed=total("rows_s", [r for r in recs if not r["rows_ok"]]),
        direct_projection=dict(ok=sum(r["direct_ok"] for r in on), s=total("direct_s", on)),
        cost_phase_s=total("cost_s", on),
        projection_after_cost=dict(ok=sum(r["final_ok"] for r in on), s=total("final_s", on)),
    )
    end = np.array([r["final_f"] for r in on if r["final_ok"]])
    if end.size:
        out["end_cost"] = dict(median=float(np.median(end)), min=float(np.min(end)), mean=float(np.mean(end)))
    both = [r for r in on if r["final_ok"] and np.isfinite(r["rows_f"])]
    if len(both) >= 3:
        rows_f = np.array([r["rows_f"] for r in both])
        final_f = np.array([r["final_f"] for r in both])
        out["rows_cost_vs_end_cost_correlation"] = float(np.corrcoef(rows_f, final_f)[0, 1])
        # 1 = the start with the cheapest rows-phase point also ends cheapest
        out["rank_of_best_end_cost_by_rows_cost"] = (
            int(np.flatnonzero(np.argsort(rows_f) == np.argmin(final_f))[0]) + 1
        )
        out["of"] = len(both)
    return out


def main(argv=None) -> int:
    import jax

    import semiquad_jax  # noqa: F401  (float64)
    from semiquad_jax.design import parallel
    from semiquad_jax.design.constrained import search, solve, starts
    from semiquad_jax.design.constrained.margins import tightened
    from semiquad_jax.design.problem.constraints import Margins, make_constraints
    from semiquad_jax.design.space import DesignSpace

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--starts", type=int, default=96, help="starts timed")
    ap.add_argument("--offset", type=int, default=0, help="the first start timed (of the seed's starts)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=None, help="processes (default: the CPU count)")
    ap.add_argument("--rows-solvers", default="elastic,interior",
                    help="the rows phase's solvers, comma-separated (elastic, interior, ipopt)")  # fmt: skip
    ap.add_argument("--ipopt-only", action="store_true", help="the rows phase by IPOPT alone")
    ap.add_argument("--feasibility-steps", type=int, default=None,
                    help="batched Levenberg–Marquardt steps before the solve (default: the search's)")  # fmt: skip
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    if a.starts < 1 or a.offset < 0:
        ap.error(f"--starts must be >= 1 and --offset >= 0, got {a.starts} and {a.offset}")
    if a.workers is not None and a.workers < 1:
        ap.error(f"--workers must be >= 1, got {a.workers}")
    space = DesignSpace(3, 0.0636, "rigid")
    margins = tightened(Margins(lift_off=0.01, friction=0.1, torque=0.05, normal_force=30))
    given = dict(rows_solvers=("ipopt",) if a.ipopt_only else tuple(a.rows_solvers.split(",")))
    if a.feasibility_steps is not None:
        given["feasibility_iterations"] = a.feasibility_steps
    try:
        settings = search.SearchSettings(**given)
    except ValueError as err:
        ap.error(str(err))
    problem = make_constraints(space, "energy", True, margins, nodes=settings.ipopt_nodes)
    keys = jax.random.split(jax.random.PRNGKey(a.seed), a.offset + a.starts)[a.offset :]
    xs, _ = starts.screened_starts(space, problem, keys, settings.draws, settings.spread)
    if settings.feasibility_iterations > 0:
        xs, _ = starts._feasibility_phase(problem, xs, settings.feasibility_iterations)
    spec = search.problem_spec(space, "energy", margins, None, settings, solver="start_phases:PhaseTimer")
    t0 = time.perf_counter()
    recs = solve.solve_starts(spec, xs, a.workers)
    report = dict(command=" ".join(sys.argv), seed=a.seed, offset=a.offset, workers=parallel.worker_count(a.workers),
                  wall_s=time.perf_counter() - t0, **summarise(recs),
                  records=[{k: v for k, v in r.items() if k != "x"} for r in recs])  # fmt: skip
    print(json.dumps({k: v for k, v in report.items() if k != "records"}, indent=2))
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(report, indent=2, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
