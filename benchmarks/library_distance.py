"""The library's distance computation and the supervisor's decision, timed at a library of G gaits.

    python benchmarks/library_distance.py [--gaits 64] [--calls 2000] --out benchmarks/results/library/distance_64.json

The G orbits are the two bundled rigid gaits, each at G/2 values of θ̇0 spread over ±0.02 rad/s
around its own (each one simulated: distinct orbits, of which only the bundled θ̇0 is periodic;
a timing needs distinct tables, not periodic ones).  To exercise both kinds of padding in the
stacked call, the realisable gait's tables have 41 samples per phase (`semiquad control`'s
default) and degree 3, the rigid gait's 33 samples and its curves written at degree 5 (exact
elevation): the stack is (G, 4, 41) tables and degree-5 curves.  No controller is built: the
tables come from the reduced cycles (library.distance.orbit_table), the weights are the default
controller Q = diag(10, 100 I4, I4).

Measured, each on a warm compiled function, as the median of `--calls` calls of one state each
(block_until_ready, Python dispatch included: what a supervisor pays per decision):

* ``distances``: x⊥ and the weighted norm against all G gaits in one vmapped call;
* ``supervise``: the same plus the basin errors, the basin test and the decision (one function);
* ``one_at_a_time``: the G gaits' x⊥ by G calls of the compiled one-gait function (the way
  without the library's stacking), and the largest difference to the vmapped result;
* ``batch``: distances of `--batch` states at once (vmap over states too), per state.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks._machine import machine_info  # noqa: E402
from semiquad_jax.bezier import elevate  # noqa: E402
from semiquad_jax.control.transverse import nominal_state, transverse_coordinates_table  # noqa: E402
from semiquad_jax.gait import PhaseCurve, load_gait  # noqa: E402
from semiquad_jax.hybrid import SimConfig, simulate_reduced  # noqa: E402
from semiquad_jax.library import distance as dist  # noqa: E402
from semiquad_jax.library import supervisor as sup  # noqa: E402

Q_DIAG = np.array([10.0] + [100.0] * 4 + [1.0] * 4)
SOURCES = (("realisable_medium_deg3", 41, 3), ("rigid_medium_deg3", 33, 5))


def orbit_tables(count: int, spread: float):
    """`count` orbit tables (half per bundled gait) and ids, with the θ̇0 offsets used."""
    tables, ids = [], []
    per = count // len(SOURCES)
    for name, samples, degree in SOURCES:
        gait = load_gait(f"bundled:{name}")
        config = SimConfig.for_impact("rigid", grid=samples)
        offsets = np.linspace(-spread, spread, per)
        for off in offsets:
            sol = simulate_reduced(dataclasses.replace(gait, thetadot0=gait.thetadot0 + off), config=config)
            if int(sol.status) != 0:
                raise SystemExit(f"{name} at θ̇0 offset {off:+.4f} rad/s fails (status {int(sol.status)})")
            t = dist.orbit_table(sol)
            tables.append(dataclasses.replace(t, points=elevate(t.points, degree)))
            ids.append(f"{name}{off:+.4f}")
    return tables, ids


def median_seconds(fn, calls: int) -> float:
    jax.block_until_ready(fn())
    times = []
    for _ in range(calls):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


@eqx.filter_jit
def _one(orbit, x, k):
    curve = PhaseCurve(orbit.points[k], orbit.theta_a[k], orbit.theta_b[k])
    return transverse_coordinates_table(curve, orbit.theta[k], orbit.y_nodes[k], orbit.y_slope[k], x)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gaits", type=int, default=64, help="library size G (even, default 64)")
    parser.add_argument("--calls", type=int, default=2000, help="timed calls per measurement")
    parser.add_argument("--batch", type=int, default=256, help="states of the batched measurement")
    parser.add_argument(
        "--spread",
        type=float,
        default=0.02,
        help="θ̇0 offsets ±SPREAD rad/s (default 0.02: the rigid bundled gait fails its reduced cycle at ±0.05)",
    )
    parser.add_argument("--out", default=None, help="JSON output")
    args = parser.parse_args(argv)
    if args.gaits < 2 or args.gaits % 2:
        parser.error(f"--gaits must be an even number >= 2, got {args.gaits}")
    t0 = time.perf_counter()
    tables, ids = orbit_tables(args.gaits, args.spread)
    t_tables = time.perf_counter() - t0
    stack = dist.stack_orbits(tables, Q_DIAG, ids)
    # a state near the first orbit's phase 2, off every orbit
    first = tables[0]
    k = 1
    curve = PhaseCurve(first.points[k], first.theta_a[k], first.theta_b[k])
    x = nominal_state(curve, first.theta[k, 10], -jnp.sqrt(first.y_nodes[k, 10])) + 0.01
    xs = x + 0.01 * jax.random.normal(jax.random.PRNGKey(0), (args.batch, 10))
    basins = [{"half_widths": {"thetadot": {"minus": -0.2, "plus": 0.2}}}] * len(ids)
    lower, upper, known = (jnp.asarray(a) for a in sup.basin_bounds(basins))

    t0 = time.perf_counter()
    jax.block_until_ready(dist.distances(stack, x, k))
    compile_distances = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(sup.supervise(stack, x, k, 0, lower, upper, known))
    compile_supervise = time.perf_counter() - t0
    batched = eqx.filter_jit(lambda s, xs_, k_: jax.vmap(lambda v: dist.distances(s, v, k_))(xs_))
    jax.block_until_ready(batched(stack, xs, k))

    per_gait = [jax.tree_util.tree_map(lambda a, i=i: a[i], stack.orbits) for i in range(len(ids))]
    xp_vmap = np.asarray(dist.distances(stack, x, k)[0])
    xp_loop = np.stack([np.asarray(_one(o, x, k)) for o in per_gait])

    t_dist = median_seconds(lambda: dist.distances(stack, x, k), args.calls)
    t_sup = median_seconds(lambda: sup.supervise(stack, x, k, 0, lower, upper, known), args.calls)
    t_loop = median_seconds(lambda: [_one(o, x, k) for o in per_gait], max(10, args.calls // 20))
    t_batch = median_seconds(lambda: batched(stack, xs, k), max(10, args.calls // 20))
    out = {
        "gaits": len(ids),
        "stack": {
            "tables": list(stack.orbits.theta.shape),
            "points": list(stack.orbits.points.shape),
            "sources": [
                {"gait": n, "samples_per_phase": s, "degree_written": d, "count": args.gaits // 2}
                for n, s, d in SOURCES
            ],
            "thetadot0_offsets": [-args.spread, args.spread],
            "note": "the entries repeat the two bundled gaits at perturbed θ̇0 (distinct, non-periodic orbits); "
            "tables from the reduced cycles, no controllers",
        },
        "seconds_building_tables": t_tables,
        "compile_seconds": {"distances": compile_distances, "supervise": compile_supervise},
        "per_call_seconds": {
            "distances": t_dist,
            "supervise": t_sup,
            "one_at_a_time": t_loop,
            "batch_per_state": t_batch / args.batch,
        },
        "batch": args.batch,
        "speedup_over_one_at_a_time": t_loop / t_dist,
        "max_abs_difference_vmap_vs_loop": float(np.abs(xp_vmap - xp_loop).max()),
        "calls": args.calls,
        "command": "python benchmarks/library_distance.py "
        + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": machine_info(),
    }
    text = json.dumps(out, indent=1)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
