"""The robustness grid batched against the same closed loops one at a time, in one process.

`semiquad robustness` runs its grid as one compiled function vmapped over the points
(control.robustness.measure); before it, a grid was `semiquad closedloop` once a point
(closed_loop.run_cycles).  Both are timed here on the same controller, law and points, each warm
(compiled by a first call that is not timed), and their verdicts compared point by point.

    python benchmarks/robustness_batch.py --controller CTRL [--gait bundled:realisable_medium_deg3]
        [--errors thetadot=-0.4:0.4:17] [--floor none|LO:HI:N] [--cycles 10] --out FILE.json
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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--controller", required=True)
    p.add_argument("--gait", default="bundled:realisable_medium_deg3")
    p.add_argument("--errors", nargs="+", default=["thetadot=-0.4:0.4:17"])
    p.add_argument("--floor", default="none")
    p.add_argument("--cycles", type=int, default=10)
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)

    from semiquad_jax import cli, full
    from semiquad_jax.control import cli as ccli
    from semiquad_jax.control.closed_loop import run_cycles
    from semiquad_jax.control.controller import load_controller, make_law
    from semiquad_jax.control.robustness import grid_axes, measure, parse_axis
    from semiquad_jax.gait import load_gait
    from semiquad_jax.hybrid import SimConfig
    from semiquad_jax.params import RobotParams

    cli._enable_cache()
    data, tm, gains = load_controller(args.controller)
    sol = ccli.controller_orbit(load_gait(args.gait, data["id"]), data, tm)
    law = make_law("default", tm, gains, data)
    params = RobotParams()
    config = SimConfig.for_impact(data["impact"], grid=ccli.ROBUSTNESS_GRID_SAMPLES)
    errors = {}
    for spec in args.errors:
        name, lo, hi, n = parse_axis(spec)
        errors[name] = (lo, hi, n)
    floor = None if args.floor == "none" else parse_axis(args.floor, "floor")[1:]
    axes = grid_axes(errors, floor)

    def batched():
        return measure(sol, tm, law, axes, args.cycles, params, config)

    def looped():
        out = []
        for pt in batched_result["points"]:
            errs = {a.name: pt[a.name] for a in axes if a.name != "floor"}
            dh = pt.get("floor")
            fl = None if dh is None else full.bump_floor(dh, args.cycles)
            out.append(run_cycles(sol, tm, law, params, config, errs, args.cycles, fl))
        return out

    t0 = time.perf_counter()
    batched_result = batched()
    compile_batched = time.perf_counter() - t0
    t0 = time.perf_counter()
    batched_result = batched()
    t_batched = time.perf_counter() - t0
    t0 = time.perf_counter()
    looped()  # compiles the single run (and runs every point once)
    compile_looped = time.perf_counter() - t0
    t0 = time.perf_counter()
    runs = looped()
    t_looped = time.perf_counter() - t0
    agree = sum(
        pt["survived"] == r["survived"] and pt["verdict"] == r["verdict"]
        for pt, r in zip(batched_result["points"], runs, strict=True)
    )
    differ = [
        {"point": {a.name: pt[a.name] for a in axes}, "batched": pt["verdict"], "looped": r["verdict"]}
        for pt, r in zip(batched_result["points"], runs, strict=True)
        if pt["survived"] != r["survived"] or pt["verdict"] != r["verdict"]
    ]
    n = len(runs)
    result = {
        "gait": data["id"],
        "law": data.get("default_law", "sdp"),
        "points": n,
        "cycles": args.cycles,
        "axes": batched_result["axes"],
        "batched_s": t_batched,
        "looped_s": t_looped,
        "ratio": t_looped / t_batched,
        "first_call_batched_s": compile_batched,
        "first_pass_looped_s": compile_looped,
        "verdicts_agree": agree,
        "verdicts_differ": differ,
        "surviving_fraction": batched_result["surviving_fraction"],
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(
        f"{n} closed loops of {args.cycles} cycles: batched {t_batched:.1f} s, one at a time {t_looped:.1f} s "
        f"(ratio {result['ratio']:.1f}); verdicts agree on {agree}/{n}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
