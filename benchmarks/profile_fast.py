"""Where a θ-domain fast-path cycle (design/fast.py) spends its time, per member and batch size.

    python benchmarks/profile_fast.py [--batches 1 64 1024 4096] [--nodes 33] --out FILE.json

Stages, each jitted and vmapped over the batch on its own, on the inputs the cycle gives them
(a perturbed thesis gait, thesis impact, as in benchmarks/speed.py's θ-domain rows):

* `curve`: the Bezier curves (q̄, q̄′, q̄″) at the 4 × N quadrature nodes;
* `model_terms`: the node terms the cycle needs from the model (`design.fast.node_terms`: α, β, γ
  and what the samples reuse), curves included;
* `quadrature`: the spectral integrals of the four phases (ψ, sources, Y, times) on given α, β, γ;
* `samples`: torques, foot and joint heights and the stance-foot force at the nodes from Y (node
  terms included: the stage as the cycle runs it, less `model_terms` is its own cost);
* `impacts`: the two impact maps and the closing-impact direction;
* `cycle`: the whole `fast_cycle` (the sum of the stages, less what XLA fuses across them).

Per stage: µs per member (median of timed calls after an AOT compile, compile time apart), XLA's
flop count per member (`cost_analysis`), temporary memory per member (`memory_analysis`), and a
roofline-style bound: the float64 rate of a large matrix product on the same cores (the compute
roof) over the cycle's flops per member.  Absolute times move with the load (recorded).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import _machine  # noqa: E402  (same folder)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from semiquad_jax.design import fast  # noqa: E402  (enables float64)
from semiquad_jax.gait import (  # noqa: E402
    PHASE_DIRECTION,
    THESIS_GAITS_FILE,
    Gait,
    double_support_angle,
    load_gaits,
)
from semiquad_jax.impact import impact_map, relabel  # noqa: E402
from semiquad_jax.params import RobotParams  # noqa: E402

DEFAULT_GAITS = THESIS_GAITS_FILE


def population(base: Gait, size: int, scale: float, seed: int) -> np.ndarray:
    """`size` copies of the control points + scale·N(0, 1) [rad]; member 0 unchanged."""
    rng = np.random.default_rng(seed)
    points = np.asarray(base.points)[None] + scale * rng.normal(size=(size, *base.points.shape))
    points[0] = np.asarray(base.points)
    return points


def stage_functions(base: Gait, params: RobotParams, nodes: int) -> dict:
    """One function per stage, each of one member's control points (4, 4, n+1)."""
    ops = fast.chebyshev_operators(nodes)
    w = ops[0]
    impact_fn = impact_map("thesis")

    def gait_of(points):
        return Gait(points, base.thetadot0, base.theta_e1, base.theta_e3, base.rules, "")

    def curves(points):
        """(curve, rest end, other end) of the four phases over the cycle's intervals, as fast_cycle
        builds them without the column rules (which cost nothing next to the stages)."""
        theta0 = double_support_angle(params, points[0, :, 0])
        stop1, stop3 = base.theta_e1, base.theta_e3
        end2 = double_support_angle(params, points[1, :, -1])
        end4 = double_support_angle(params, points[3, :, -1])
        c2 = fast._Curve(points[1], stop1, end2)
        qm, dqm, _ = c2.full(end2)
        q_new, _ = relabel(qm, dqm, 1.0)
        return [
            (fast._Curve(points[0], theta0, stop1), stop1, theta0),
            (c2, stop1, end2),
            (fast._Curve(points[2], q_new[0], stop3), stop3, q_new[0]),
            (fast._Curve(points[3], stop3, end4), stop3, end4),
        ]

    def nodes_theta(curve, rest, other):
        return rest + (other - rest) * w**2

    def curve_stage(points):
        res = []
        for curve, rest, other in curves(points):
            th = nodes_theta(curve, rest, other)
            res.append(jax.vmap(curve.full)(th))
        return res

    def model_stage(points):
        res = []
        for curve, rest, other in curves(points):
            terms = fast.node_terms(params, curve, nodes_theta(curve, rest, other))
            res.append(
                dict(alpha=terms["alpha"], beta=terms["beta"], gamma=terms["gamma"], delta=other - rest)
            )
        return res

    def quadrature_stage(a, b, g, span):
        return [fast.phase_quadrature(a[k], b[k], g[k], span[k], k in (0, 2), ops) for k in range(4)]

    def sample_stage(points, y):
        res = []
        for k, (curve, rest, other) in enumerate(curves(points)):
            terms = fast.node_terms(params, curve, nodes_theta(curve, rest, other))
            yk = jnp.maximum(y[k], 0.0).at[0].set(0.0)
            res.append(fast.node_samples(params, dict(terms, curve=curve), yk, PHASE_DIRECTION[k]))
        return res

    def impact_stage(points):
        c = curves(points)
        q1, dq1, _ = c[1][0].full(c[1][2])
        q2, dq2, _ = c[3][0].full(c[3][2])
        h1 = impact_fn(params, q1, dq1)
        h2 = impact_fn(params, q2, dq2)
        d, _ = fast.closing_impact_direction(params, points[3], base.theta_e3, "thesis")
        return h1.qdot, h2.qdot, d

    def cycle_stage(points):
        out = fast.fast_cycle(gait_of(points), params, impact="thesis", nodes=nodes, hzd=False, c1=False)
        return out["T_tot"] + out["periodicity"] ** 2

    return dict(
        curve=curve_stage,
        model_terms=model_stage,
        quadrature=quadrature_stage,
        samples=sample_stage,
        impacts=impact_stage,
        cycle=cycle_stage,
    )


def time_compiled(fn, args, min_time: float, max_repeats: int):
    start = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - start
    jax.block_until_ready(compiled(*args))
    times: list[float] = []
    while not times or (len(times) < max_repeats and sum(times) < min_time):
        start = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - start)
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list | tuple) else cost
    mem = compiled.memory_analysis()
    return dict(
        compile_s=compile_s,
        run_s=statistics.median(times),
        flops=float(cost.get("flops", float("nan"))) if cost else float("nan"),
        transcendentals=float(cost.get("transcendentals", float("nan"))) if cost else float("nan"),
        temp_bytes=float(getattr(mem, "temp_size_in_bytes", float("nan"))) if mem else float("nan"),
    )


def matmul_roof(min_time: float) -> float:
    """Float64 flop/s of a 1024² matrix product on this machine's cores (the compute roof)."""
    a = jnp.asarray(np.random.default_rng(0).normal(size=(1024, 1024)))
    f = jax.jit(lambda x: x @ x).lower(a).compile()
    jax.block_until_ready(f(a))
    times: list[float] = []
    while sum(times) < min_time:
        start = time.perf_counter()
        jax.block_until_ready(f(a))
        times.append(time.perf_counter() - start)
    return 2.0 * 1024**3 / statistics.median(times)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, help="JSON report; a markdown table is written beside it")
    parser.add_argument("--gaits", default=str(DEFAULT_GAITS))
    parser.add_argument("--gait", default="2_velocity_small")
    parser.add_argument("--batches", type=int, nargs="*", default=[1, 64, 1024, 4096])
    parser.add_argument("--nodes", type=int, default=33)
    parser.add_argument("--min-time", type=float, default=1.0)
    parser.add_argument("--max-repeats", type=int, default=5)
    args = parser.parse_args(argv)

    base = next((g for g in load_gaits(args.gaits) if g.name == args.gait), None)
    if base is None:
        raise SystemExit(f"no gait {args.gait!r} in {args.gaits}")
    params = RobotParams()
    info = _machine.machine_info(device=str(jax.devices()[0]))
    stages = stage_functions(base, params, args.nodes)
    pts_all = population(base, max(args.batches), 1e-3, 0)
    rows = {}
    for b in args.batches:
        pts = jnp.asarray(pts_all[:b])
        # Inputs of the quadrature and sample stages, from the cycle's own node terms.
        terms = jax.jit(jax.vmap(stages["model_terms"]))(pts)
        a = jnp.stack([t["alpha"] for t in terms], axis=1)
        bb = jnp.stack([t["beta"] for t in terms], axis=1)
        g = jnp.stack([t["gamma"] for t in terms], axis=1)
        spans = jnp.stack([t["delta"] for t in terms], axis=1)
        quad = jax.jit(jax.vmap(stages["quadrature"]))(a, bb, g, spans)
        y = jnp.stack([qq["y"] for qq in quad], axis=1)
        inputs = dict(
            curve=(pts,), model_terms=(pts,), quadrature=(a, bb, g, spans), samples=(pts, y), impacts=(pts,)
        )
        inputs["cycle"] = (pts,)
        row = {}
        for name, fn in stages.items():
            r = time_compiled(jax.vmap(fn), inputs[name], args.min_time, args.max_repeats)
            row[name] = dict(
                us_per_member=1e6 * r["run_s"] / b,
                compile_s=r["compile_s"],
                flops_per_member=r["flops"] / b,
                transcendentals_per_member=r["transcendentals"] / b,
                temp_bytes_per_member=r["temp_bytes"] / b,
            )
            print(
                f"batch {b:5d} {name:12s} {row[name]['us_per_member']:9.2f} µs/member, "
                f"{row[name]['flops_per_member']:9.0f} flop, compile {r['compile_s']:.1f} s",
                file=sys.stderr,
                flush=True,
            )
        row["cycle"]["gaits_per_second"] = 1e6 / row["cycle"]["us_per_member"]
        rows[str(b)] = row
    roof = matmul_roof(args.min_time)
    flops = rows[str(args.batches[-1])]["cycle"]["flops_per_member"]
    report = dict(
        settings=dict(gait=args.gait, nodes=args.nodes, batches=args.batches, impact="thesis"),
        machine=info,
        stages=rows,
        roof_flops_per_second=roof,
        roofline_gaits_per_second=roof / flops,
        load_average_at_end=_machine.load_average(),
    )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n")
    names = list(stages)
    lines = [
        f"# Fast-path profile ({args.nodes} nodes per phase, thesis impact, `{args.gait}` perturbed)",
        "",
        f"Load average at start/end {info['load_average_at_start']} / {report['load_average_at_end']}; "
        f"float64 matmul roof {roof / 1e9:.1f} GFLOP/s; cycle {flops:.0f} flop per member -> "
        f"roofline {report['roofline_gaits_per_second']:.0f} gaits/s.",
        "",
        "µs per member (flop per member, temporary bytes per member at the largest batch below):",
        "",
        "| batch | " + " | ".join(names) + " | cycle gaits/s |",
        "|---:|" + "---:|" * (len(names) + 1),
    ]
    for b in args.batches:
        r = rows[str(b)]
        lines.append(
            f"| {b} | "
            + " | ".join(f"{r[n]['us_per_member']:.2f}" for n in names)
            + f" | {r['cycle']['gaits_per_second']:.0f} |"
        )
    r = rows[str(args.batches[-1])]
    lines.append("| flop/member | " + " | ".join(f"{r[n]['flops_per_member']:.0f}" for n in names) + " | |")
    lines.append(
        "| temp B/member | " + " | ".join(f"{r[n]['temp_bytes_per_member']:.0f}" for n in names) + " | |"
    )
    lines.append("| compile s | " + " | ".join(f"{r[n]['compile_s']:.1f}" for n in names) + " | |")
    text = "\n".join(lines) + "\n"
    out.with_suffix(".md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
