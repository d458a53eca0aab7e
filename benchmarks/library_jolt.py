"""A jolt beyond one gait's basin: that gait alone against the library's switching supervisor.

    python benchmarks/library_jolt.py --library LIB --gait ID [--step 0.05] [--max 1.0] [--cycles 10]
        [--floor DH] --out benchmarks/results/library/jolt.json

From the nominal start of gait ID (the library's medium gait) plus a θ̇0 error e (and, with
--floor, a floor step DH under the first front-foot landing), two full-model runs of `--cycles`
cycles (semiquad closedloop's settings: 40 N m saturation, the lift-off contact, the verdict of
control.closed_loop.verdict):

* **single**: a library of gait ID alone (bit for bit ``semiquad closedloop GAIT --controller``);
* **library**: every usable gait, the supervisor deciding at the start and at each impact.

The errors go outward from 0 in steps of `--step` in each direction until the first fall (or
`--max`): the largest jolt survived in each direction, by each, next to gait ID's basin from its
own robustness map (the library index's half-widths).  Each run is recorded with its verdict,
switches and gaits per cycle.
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

from benchmarks._machine import load_average, machine_info  # noqa: E402
from semiquad_jax.library.store import load_library  # noqa: E402
from semiquad_jax.library.switching import library_runner, run_library  # noqa: E402


def outward(lib, runner, gait, sign, step, top, cycles, floor, log, decide="impact"):
    """Runs at e = sign·step, sign·2·step, … until the first fall or |e| > top; returns (largest
    survived |e|, the runs)."""
    runs, best = [], 0.0
    for i in range(1, int(round(top / step)) + 1):
        e = sign * i * step
        t0 = time.perf_counter()
        r = run_library(lib, gait, {"thetadot": e}, floor, cycles, runner=runner, decide=decide)
        r["seconds"] = time.perf_counter() - t0
        r["thetadot_error"] = e
        runs.append({k: r[k] for k in ("thetadot_error", "survived", "status", "failed_phase", "cycles_completed",
                                       "switches", "gaits_used", "final_transverse_error", "max_abs_torque",
                                       "start_decision", "seconds")})  # fmt: skip
        log(f"  e {e:+.3f}: {'survived' if r['survived'] else 'fell (' + r['status'] + ')'}, "
            f"{len(r['switches'])} switches, {r['seconds']:.1f} s")  # fmt: skip
        if not r["survived"]:
            break
        best = abs(e)
    return best, runs


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--library", required=True)
    p.add_argument("--gait", required=True, help="the medium gait's id")
    p.add_argument("--step", type=float, default=0.05)
    p.add_argument("--max", type=float, default=1.0)
    p.add_argument("--cycles", type=int, default=10)
    p.add_argument("--floor", type=float, default=None)
    p.add_argument(
        "--unmeasured",
        type=float,
        default=float("inf"),
        help="basin bound on the axes the robustness grids did not measure (closedloop --basin-unmeasured)",
    )
    p.add_argument("--decide", choices=("impact", "phase", "cycle", "predict"), default="impact")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    lib = load_library(args.library)
    log = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    t0, cpu0, load0 = time.perf_counter(), time.process_time(), load_average()
    runners = {
        "single": library_runner(lib, ids=[args.gait]),
        "library": library_runner(lib, unmeasured=args.unmeasured),
    }
    basin = (lib[args.gait].record.get("basin") or {}).get("half_widths", {}).get("thetadot")
    out = {
        "library": str(lib.root),
        "library_size": len(runners["library"]["ids"]),
        "ids": runners["library"]["ids"],
        "gait": args.gait,
        "basin_thetadot": basin,
        "cycles": args.cycles,
        "floor": args.floor,
        "decide": args.decide,
        "unmeasured": args.unmeasured if np.isfinite(args.unmeasured) else None,
        "step": args.step,
        "largest_survived": {},
        "runs": {},
    }
    for mode, runner in runners.items():
        out["largest_survived"][mode], out["runs"][mode] = {}, []
        for sign, side in ((1.0, "plus"), (-1.0, "minus")):
            log(f"{mode}, θ̇0 errors {side}")
            best, runs = outward(
                lib, runner, args.gait, sign, args.step, args.max, args.cycles, args.floor, log, args.decide
            )
            out["largest_survived"][mode][side] = sign * best
            out["runs"][mode] += runs
    single, library = out["largest_survived"]["single"], out["largest_survived"]["library"]
    out["ratio"] = {
        side: (abs(library[side]) / abs(single[side]) if single[side] else None) for side in ("plus", "minus")
    }
    out["seconds"] = time.perf_counter() - t0
    out["cpu_seconds"] = time.process_time() - cpu0
    out["machine"] = {**machine_info(), "load_average_at_start": load0, "load_average_at_end": load_average()}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(json.dumps({k: out[k] for k in ("gait", "basin_thetadot", "largest_survived", "ratio", "seconds")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
