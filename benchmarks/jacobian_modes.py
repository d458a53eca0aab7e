"""The constraint Jacobian of the design rows by forward and by reverse mode (issue 14 item 3):
compile and run times, one member (IPOPT's call) and a vmapped batch, on the bundled gait.

    python benchmarks/jacobian_modes.py [--nodes 17 33] [--batch 64] [--repeats 20] --out FILE.json

Both Jacobians are checked equal (to 1e-8 relative) before they are timed.
"""

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _machine import machine_info  # noqa: E402

from semiquad_jax.design.problem.constraints import Margins, make_constraints  # noqa: E402
from semiquad_jax.design.space import DesignSpace  # noqa: E402
from semiquad_jax.gait import load_gait  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--nodes", type=int, nargs="+", default=[17, 33])
ap.add_argument("--batch", type=int, default=64)
ap.add_argument("--repeats", type=int, default=20)
ap.add_argument("--out", required=True)
a = ap.parse_args()

space = DesignSpace(3, 0.0636, "rigid")
x0 = jnp.asarray(
    space.gait_to_physical(load_gait(ROOT / "semiquad_jax" / "data" / "realisable_medium_deg3.json"))
)
xs = jnp.clip(
    x0 + 0.01 * jax.random.normal(jax.random.PRNGKey(0), (a.batch, x0.size)), space.lower, space.upper
)


def timed(fn, arg, repeats):
    t = time.perf_counter()
    out = jax.block_until_ready(fn(arg))
    first = time.perf_counter() - t
    runs = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(arg))
        runs.append(time.perf_counter() - t)
    return out, first, float(np.median(runs))


report = dict(machine=machine_info(), batch=a.batch, repeats=a.repeats, results=[])
for nodes in a.nodes:
    prob = make_constraints(space, "energy", True, Margins(lift_off=0.01), nodes=nodes)

    def rows(x, prob=prob):
        f, h, g = prob.rows(x)
        return jnp.concatenate([jnp.ravel(f), h, g])

    entry = dict(nodes=nodes, inputs=int(x0.size), rows=int(jax.eval_shape(rows, x0).shape[0]))
    jf, jr = jax.jit(jax.jacfwd(rows)), jax.jit(jax.jacrev(rows))
    vf, vr = jax.jit(jax.vmap(jax.jacfwd(rows))), jax.jit(jax.vmap(jax.jacrev(rows)))
    val = jax.jit(rows)
    _, c_val, t_val = timed(val, x0, a.repeats)
    Jf, c_f, t_f = timed(jf, x0, a.repeats)
    Jr, c_r, t_r = timed(jr, x0, a.repeats)
    scale = np.maximum(np.abs(np.asarray(Jf)), 1.0)
    err = float(np.max(np.abs(np.asarray(Jf) - np.asarray(Jr)) / scale))
    assert err < 1e-8, f"forward and reverse Jacobians differ by {err:.3g}"
    _, c_vf, t_vf = timed(vf, xs, max(3, a.repeats // 5))
    _, c_vr, t_vr = timed(vr, xs, max(3, a.repeats // 5))
    entry.update(
        agreement=err,
        value=dict(compile_s=c_val, run_s=t_val),
        one_member=dict(forward=dict(compile_s=c_f, run_s=t_f), reverse=dict(compile_s=c_r, run_s=t_r),
                        reverse_over_forward=t_r / t_f),
        batch=dict(forward=dict(compile_s=c_vf, run_s_per_member=t_vf / a.batch),
                   reverse=dict(compile_s=c_vr, run_s_per_member=t_vr / a.batch),
                   reverse_over_forward=t_vr / t_vf),
    )  # fmt: skip
    report["results"].append(entry)
    print(json.dumps(entry), flush=True)
Path(a.out).parent.mkdir(parents=True, exist_ok=True)
Path(a.out).write_text(json.dumps(report, indent=1) + "\n")
