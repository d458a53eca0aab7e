"""How many Chebyshev nodes a phase the θ-domain fast path needs: its cycle against the simulator
of record, node count by node count.

    python benchmarks/nodes_accuracy.py --out benchmarks/results/nodes_accuracy.json

For every gait (the bundled designed gaits, the designed gaits of the order study, and the five
published thesis gaits in thesis mode), the gait is re-written to stop at its interval ends
(`verify.stops_at_interval_ends`: the fast path's stop points are its interval ends) and simulated
by `simulate_reduced` at rtol = atol = 1e-12.  `fast_cycle` with N nodes a phase (the effective
columns as they are: ``hzd=False, c1=False``) then gives

* ``dT``: |T_tot(fast) − T_tot(simulator)| [s];
* ``dthetadot0``: |θ̇0 derived by the fast path − the gait's θ̇0| [rad/s] (the stop condition of
  phase 1, an integral of the whole phase);
* ``dperiodicity``: |periodicity(fast) − (θ̇_final − θ̇0)(simulator)| [rad/s];
* ``dtorque``: |peak |τ| at the fast path's nodes − the simulator's peak |τ|| [N m] (a sampling
  error as well as a quadrature one: the nodes do not see the peak between them).

The report has the largest of each over the gaits, per N, and a markdown table beside it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import jax  # noqa: E402

from semiquad_jax import metrics  # noqa: E402
from semiquad_jax.design.fast import fast_cycle  # noqa: E402
from semiquad_jax.design.verify import stops_at_interval_ends, verify_config  # noqa: E402
from semiquad_jax.gait import THESIS_GAITS_FILE, bundled_gait_files, load_gait, load_gaits  # noqa: E402
from semiquad_jax.hybrid import simulate_reduced  # noqa: E402
from semiquad_jax.params import RobotParams  # noqa: E402

DEFAULT_NODES = (9, 11, 13, 17, 21, 25, 33, 49)


def gait_set() -> list[tuple[str, object, str]]:
    """(name, gait, impact) of every gait compared."""
    out = []
    for name, path in bundled_gait_files().items():
        if path != THESIS_GAITS_FILE:  # the designed gaits (rigid impact)
            out.append((name, load_gait(path), "rigid"))
    for path in sorted((ROOT / "benchmarks" / "results" / "orders_rigid_random_gaits").glob("*.json")):
        out.append((path.stem, load_gait(path), "rigid"))
    out += [(g.name, g, "thesis") for g in load_gaits(THESIS_GAITS_FILE)]
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, help="JSON report; a markdown table is written beside it")
    parser.add_argument("--nodes", type=int, nargs="+", default=list(DEFAULT_NODES), help="nodes a phase")
    args = parser.parse_args(argv)
    if min(args.nodes) < 3:
        raise SystemExit(f"--nodes must be >= 3, got {min(args.nodes)}")
    params = RobotParams()
    rows, t0 = [], time.perf_counter()
    for name, gait, impact in gait_set():
        stopped, _ = stops_at_interval_ends(gait, impact, params)
        sol = simulate_reduced(stopped, params, verify_config(impact))
        met = jax.device_get(metrics.gait_metrics(sol, params))
        ref = dict(
            T=float(sol.total_time),
            periodicity=float(sol.thetadot_final - sol.thetadot0),
            torque=float(met["max_abs_torque"]),
        )
        for n in args.nodes:
            f = jax.device_get(fast_cycle(stopped, params, impact, nodes=n, hzd=False, c1=False))
            rows.append(
                dict(
                    gait=name,
                    impact=impact,
                    degree=int(gait.degree),
                    nodes=n,
                    dT=abs(float(f["T_tot"]) - ref["T"]),
                    dthetadot0=abs(float(f["thetadot0"]) - float(stopped.thetadot0)),
                    dperiodicity=abs(float(f["periodicity"]) - ref["periodicity"]),
                    dtorque=abs(float(np.max(np.abs(f["samples"]["torque"]))) - ref["torque"]),
                    T_ref=ref["T"],
                )
            )
        print(f"[{time.perf_counter() - t0:6.1f} s] {name} ({impact}): done", file=sys.stderr, flush=True)
    keys = ("dT", "dthetadot0", "dperiodicity", "dtorque")
    worst = {str(n): {k: max(r[k] for r in rows if r["nodes"] == n) for k in keys} for n in args.nodes}
    report = dict(gaits=sorted({r["gait"] for r in rows}), worst=worst, rows=rows)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n")
    lines = [
        f"# Fast-path nodes against the simulator of record ({len(report['gaits'])} gaits, largest over them)",
        "",
        "| nodes a phase | dT [s] | dθ̇0 [rad/s] | d periodicity [rad/s] | d peak torque [N m] |",
        "|---:|---:|---:|---:|---:|",
    ]
    for n in args.nodes:
        w = worst[str(n)]
        lines.append(
            f"| {n} | {w['dT']:.2e} | {w['dthetadot0']:.2e} | {w['dperiodicity']:.2e} | {w['dtorque']:.2e} |"
        )
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
