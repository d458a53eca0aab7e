"""The constraint PD right after each landing, then the transverse law: MuJoCo walks (issue 13).

    python experiments/mujoco_settle.py GAIT.json --controller CTRL [--law sdp] [--steps 3]
        [--control-period 1] [--holds 0 0.01 0.03 ...] [--out FILE.jsonl]

In the lift phases (1 and 3, which start at a landing) the torque is the constraint PD's for the
first HOLD seconds, then blends linearly into the transverse law's over the next HOLD seconds;
the swing phases run the transverse law alone.  HOLD = 0 is the transverse law alone.  A hold
longer than the lift phases runs them under the PD throughout.  One JSON line per hold: survived,
steps walked, the failure, speed and step-length errors, worst slip, peak torque, the largest
distance from the nominal state at an impact, the wall time.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import equinox as eqx
import jax.numpy as jnp
import numpy as np

import semiquad_jax  # noqa: F401  (float64)
from semiquad_jax import full
from semiquad_jax.control.controller import load_controller
from semiquad_jax.engine.mjcf import ContactSettings
from semiquad_jax.engine.run import prepare
from semiquad_jax.engine.walk import WalkSettings, walk
from semiquad_jax.gait import load_gait
from semiquad_jax.params import RobotParams


class AfterLanding(eqx.Module):
    """`landing` for `hold` s after the start of a lift phase, blended into `law` over the next `hold` s."""

    landing: object
    law: object
    hold: float

    def __call__(self, params, k, curve, t, q, qdot, z):
        first = self.landing(params, k, curve, t, q, qdot, z)
        then = self.law(params, k, curve, t, q, qdot, z)
        w = jnp.clip((t - self.hold) / self.hold, 0.0, 1.0)
        w = jnp.where(k % 2 == 0, w, 1.0)  # phases 1 and 3 (k = 0, 2) start at a landing
        return (1.0 - w) * first + w * then


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("gait")
    p.add_argument("--controller", required=True, help="CTRL folder of `semiquad control`")
    p.add_argument("--law", default="sdp", choices=("sdp", "reference"))
    p.add_argument("--steps", type=int, default=3)
    p.add_argument("--control-period", type=int, default=1, help="physics steps per law evaluation")
    p.add_argument("--holds", type=float, nargs="+", default=[0.0, 0.01, 0.03, 0.06, 0.1, 0.3])
    p.add_argument("--out", help="JSON lines file (default: stdout only)")
    args = p.parse_args(argv)
    if args.steps < 1 or args.control_period < 1 or any(h < 0 for h in args.holds):
        p.error("--steps and --control-period must be >= 1 and every --holds value >= 0")
    params = RobotParams()
    sol, law = prepare(load_gait(args.gait), args.law, load_controller(args.controller), params=params)
    x0 = np.asarray(full.nominal_start(sol))
    settings = WalkSettings(steps=args.steps, control_period=args.control_period)
    out = open(args.out, "w") if args.out else None  # noqa: SIM115
    for hold in args.holds:
        t0 = time.perf_counter()
        blended = law if hold == 0 else AfterLanding(full.ConstraintPD(), law, hold)
        s = walk(sol, blended, params, ContactSettings(), settings, x0).summary()
        row = dict(
            hold_s=hold, law=args.law, control_period=args.control_period, steps_requested=args.steps,
            survived=s["survived"], steps_walked=s["steps_walked"], failure=s["failure"],
            speed_error=s["speed_error"], step_length_error_mm=s["step_length_error_mm"],
            max_slip_mm=s["max_slip_mm"], peak_torque=s["peak_torque"],
            max_impact_state_error=s["max_impact_state_error"], wall_s=time.perf_counter() - t0,
        )  # fmt: skip
        line = json.dumps(row)
        print(line, flush=True)
        if out:
            out.write(line + "\n")
    if out:
        out.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
