"""Where the transverse laws leave the orbit in MuJoCo: the first two impacts from the nominal start.

    python experiments/mujoco_first_impacts.py GAIT.json --controller CTRL [--laws pd sdp reference]
        [--mu 0.7] [--control-period 1] [--out FILE.json]

For each law: MuJoCo from the nominal start to the first and to the second confirmed impact (no
landing before the first), and the toolkit's 10-state model over one cycle from the same start.
Per impact: the time against the nominal, the largest configuration error [rad], ‖x − x*‖ against
the nominal pre-impact state; per law the peak torque (MuJoCo: up to the second impact or the fall).  A law that stays near the orbit in the toolkit's
model and leaves it in MuJoCo before the first landing reacts to MuJoCo's own differences (soft
contact, slip), not to the landing.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

import semiquad_jax as sq
from semiquad_jax.control.controller import load_controller
from semiquad_jax.engine import WalkSettings, walk
from semiquad_jax.engine.run import prepare
from semiquad_jax.engine.walk import nominal_cycle
from semiquad_jax.hybrid import SimConfig


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("gait")
    p.add_argument("--controller", required=True, help="CTRL folder of `semiquad control`")
    p.add_argument("--laws", nargs="+", default=["pd", "sdp", "reference"])
    p.add_argument("--mu", type=float, default=0.7)
    p.add_argument("--control-period", type=int, default=1)
    p.add_argument("--out")
    args = p.parse_args(argv)
    params = sq.RobotParams()
    gait, ctrl = sq.load_gait(args.gait), load_controller(args.controller)
    rows = []
    for name in args.laws:
        sol, law = prepare(gait, name, None if name in ("pd", "open") else ctrl, params=params)
        _, pre, _, _ = nominal_cycle(sol, params)
        full = sq.simulate_full(
            sol, sq.nominal_start(sol), law, params, SimConfig.for_impact("rigid", grid=4), 1
        )
        x_full = np.asarray(full.x_end)[[1, 3]]
        # One walk to the second impact; the first impact is on its way.
        settings = WalkSettings(steps=1, stop_after_impacts=2, control_period=args.control_period)
        res = walk(sol, law, params, settings=settings, friction=args.mu)
        for n in (1, 2):
            row = dict(law=name, impact=n, toolkit_dx=float(np.linalg.norm(x_full[n - 1] - pre[n - 1])),
                       toolkit_peak_torque=float(full.max_abs_torque), mujoco_peak_torque=res.peak_torque)  # fmt: skip
            if len(res.impacts) < n:
                row.update(mujoco_failure=res.failure)
            else:
                imp, x = res.impacts[n - 1], np.asarray(res.impacts[n - 1]["state"])
                t_ref = float(np.sum(np.asarray(sol.phases.duration)[: 2 * n]))
                row.update(mujoco_dt_ms=1e3 * (imp["t"] - t_ref), mujoco_max_dq=float(np.max(np.abs(x[:5] - pre[n - 1][:5]))),
                           mujoco_dx=float(np.linalg.norm(x - pre[n - 1])))  # fmt: skip
            rows.append(row)
            print(json.dumps(row), flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(
                dict(gait=args.gait, mu=args.mu, control_period=args.control_period, rows=rows), f, indent=1
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
