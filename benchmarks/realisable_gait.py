"""The bundled realisable gait: a margin continuation with IPOPT from the feasible (not
realisable) free-configuration gaits of the earlier penalty searches, verified by the simulator
of record, the one with the largest stance normal force kept.

    python benchmarks/realisable_gait.py --out semiquad_jax/data/realisable_medium_deg3.json

Each start is solved (rows only, IPOPT) with the margins raised in stages t = 0, 0.35, 0.5, …, 1 from (lift-off 0.5 mm/s, friction 0,
normal force 1 N, torque 2 %) to the target (default lift-off 0.012 m/s, friction 0.11, normal
force 62 N, torque 6 %: a little above the must-show margins, for the sampling error between the
Chebyshev nodes and the simulator's grid), one compile for every stage (the margins are traced); the last stage each start reaches is
verified.  The bundled gait: `--starts 9,2,13,11,12 --required 0.006,0.05,30,0.04` (source 9
reached t = 0.5 and stalled on the lift-off row at t = 0.6).
`--from-x FILE` skips the continuation and verifies the physical vectors of FILE (a JSON list).
"""

import argparse
import dataclasses
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from semiquad_jax.design.constrained.margins import confirmed, simulator_margins  # noqa: E402
from semiquad_jax.design.problem.constraints import Margins, make_constraints  # noqa: E402
from semiquad_jax.design.space import DesignSpace  # noqa: E402
from semiquad_jax.design.verify import verify  # noqa: E402
from semiquad_jax.gait import Gait, save_gait  # noqa: E402
from semiquad_jax.summary import refresh_gait_metadata  # noqa: E402

SOURCES = (
    "design_free_0.0636_realisable_trailing_deg3_256.json",
    "design_free_0.0636_realisable_deg3_256.json",
    "design_free_0.0636_liftoff0.04_torque_256.json",
    "design_free_0.0636_realisable_trailing0.04_256.json",
)

ap = argparse.ArgumentParser()
ap.add_argument("--out", required=True)
ap.add_argument("--from-x", default=None)
ap.add_argument("--normal-force", type=float, default=62.0)
ap.add_argument("--max-iter", type=int, default=120)
ap.add_argument(
    "--starts", default=None, help="indices of the source gaits to use, e.g. 9,2,13 (default all)"
)
ap.add_argument(
    "--required",
    default="0.01,0.1,60,0.05",
    help="margins the saved gait must meet in the simulator: lift-off, friction, normal force, torque",
)
ap.add_argument("--cache", default=str(Path.home() / ".cache" / "semiquad_jax" / "xla"))
a = ap.parse_args()
jax.config.update("jax_compilation_cache_dir", a.cache)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

space = DesignSpace(3, 0.0636, "rigid")
target = Margins(lift_off=0.012, friction=0.11, normal_force=a.normal_force, torque=0.06)
req = [float(v) for v in a.required.split(",")]
must_show = Margins(lift_off=req[0], friction=req[1], normal_force=req[2], torque=req[3])
first = Margins(lift_off=0.0005, friction=0.0, normal_force=1.0, torque=0.02)


def lerp(t):
    keys = ("lift_off", "friction", "normal_force", "torque")
    return dataclasses.replace(
        target, **{k: getattr(first, k) + t * (getattr(target, k) - getattr(first, k)) for k in keys}
    )


if a.from_x:
    data = json.loads(Path(a.from_x).read_text())
    found = [np.asarray(x) for x in (data.values() if isinstance(data, dict) else data)]
else:
    from semiquad_jax.design.constrained.solvers.ipopt import ipopt_polisher

    starts = []
    for name in SOURCES:
        for r in json.loads((ROOT / "benchmarks" / "results" / name).read_text())["results"]:
            if r["feasible"]:
                g = r["gait"]
                gait = Gait(
                    jnp.asarray(g["points"]), g["thetadot0"], g["theta_e1"], g["theta_e3"], space.rules
                )
                starts.append(space.gait_to_physical(gait))
    pol = ipopt_polisher(
        make_constraints(space, "energy", True, target, nodes=33), tol=1e-8, max_iter=a.max_iter
    )
    found = []
    picks = range(len(starts)) if a.starts is None else [int(v) for v in a.starts.split(",")]
    for i in picks:
        x, last = starts[i], None
        for t in (0.0, 0.35, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0):
            pol.set_margins(lerp(t))
            r = pol.run(x, optimise=False)
            print(i, t, r["success"], r["f"], r["violation"], r["binding"], r["message"], flush=True)
            if not r["success"]:
                break
            x = last = r["x"]
        if last is not None:  # the last stage it reached
            found.append(last)

zs = jax.vmap(space.from_physical)(jnp.asarray(np.stack(found)))
met = verify(space, zs)
best, best_n = None, -np.inf
for j in range(len(found)):
    ach = simulator_margins(met, j)
    ok, why = confirmed(ach, must_show, bool(met["realisable"][j]))
    print(j, ok, why, ach, flush=True)
    if ok and ach["normal_force"] > best_n:
        best, best_n = j, ach["normal_force"]
if best is None:
    sys.exit(f"no gait meets the margins {must_show}")
gait = Gait(jnp.asarray(met["points"][best]), float(met["thetadot0"][best]), float(met["theta_e1"][best]),
            float(met["theta_e3"][best]), space.rules, "realisable_medium_deg3")  # fmt: skip
save_gait(
    gait,
    a.out,
    metadata=dict(
        space=space.describe(),
        objective="energy",
        margins_required=dataclasses.asdict(must_show),
        command="python " + " ".join(sys.argv),
        solver="IPOPT (casadi) on the constraint rows, margin continuation in 4 stages",
        verified_with="simulate_reduced rtol=atol=1e-12",
    ),
)
# metrics and margins as `semiquad simulate --json` reports them (rerun alone: benchmarks/gait_metadata.py)
print("saved", a.out, refresh_gait_metadata(a.out)["margins"])
