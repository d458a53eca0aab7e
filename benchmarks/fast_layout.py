"""Batch layout of the θ-domain fast path: one vmap over the batch against `fast.chunked_vmap`.

    python benchmarks/fast_layout.py [--batch 1024] [--chunk 64]

Same population and objective as the θ-domain rows of benchmarks/speed.py (perturbed
`2_velocity_small`, thesis impact, T_tot + periodicity²), value and value+grad, both layouts
compiled first (compile time printed apart) and then timed interleaved in one process, so the
ratios hold under a shared machine's load (printed).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from semiquad_jax.design import fast  # noqa: E402  (enables float64)
from semiquad_jax.gait import THESIS_GAITS_FILE, Gait, load_gaits  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--gaits", default=str(THESIS_GAITS_FILE))
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--chunk", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    base = next(g for g in load_gaits(args.gaits) if g.name == "2_velocity_small")
    rng = np.random.default_rng(0)
    pts = jnp.asarray(
        np.asarray(base.points)[None] + 1e-3 * rng.normal(size=(args.batch, *base.points.shape))
    )

    def evaluate(p):
        g = Gait(p, base.thetadot0, base.theta_e1, base.theta_e3, base.rules, "")
        out = fast.fast_cycle(g, impact="thesis", hzd=False, c1=False)
        return out["T_tot"] + out["periodicity"] ** 2

    vg = jax.value_and_grad(evaluate)
    fns = {
        "value vmap": jax.jit(jax.vmap(evaluate)),
        f"value chunk {args.chunk}": jax.jit(fast.chunked_vmap(evaluate, args.chunk)),
        "value+grad vmap": jax.jit(jax.vmap(vg)),
        f"value+grad chunk {args.chunk}": jax.jit(fast.chunked_vmap(vg, args.chunk)),
    }
    compiled = {}
    for name, fn in fns.items():
        start = time.perf_counter()
        compiled[name] = fn.lower(pts).compile()
        print(f"{name:24s} compile {time.perf_counter() - start:6.1f} s", flush=True)
        jax.block_until_ready(compiled[name](pts))
    times = {name: [] for name in compiled}
    for _ in range(args.repeats):
        for name, c in compiled.items():
            start = time.perf_counter()
            jax.block_until_ready(c(pts))
            times[name].append(time.perf_counter() - start)
    for name in compiled:
        print(
            f"{name:24s} batch {args.batch}: {args.batch / statistics.median(times[name]):8.0f} /s median, "
            f"{args.batch / min(times[name]):8.0f} /s best",
            flush=True,
        )
    print("load average", [round(x, 2) for x in os.getloadavg()])
    return 0


if __name__ == "__main__":
    sys.exit(main())
