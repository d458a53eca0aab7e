"""Survive / fall of the full 10-state model against MuJoCo over a grid of θ̇0 errors.

The same start in both (the nominal post-impact state of phase 1 with θ̇ moved by E, nothing else:
``full.perturb_state``, what ``closedloop --error thetadot=E`` and ``mujoco --error thetadot=E``
both apply): the full model under the saturated law for `cycles` cycles, batched
(``control.robustness``), and MuJoCo for `steps` gait cycles (``engine.walk_batch``).  Writes
``agreement.json`` (both sides per point) and ``agreement.md`` (the table) into `--out`.

    python benchmarks/mujoco_agreement.py bundled:realisable_medium_deg3 --controller CTRL \\
        --out benchmarks/results/mujoco/agreement_realisable [--points 17] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine_info  # noqa: E402


def full_model(gait, ctrl, law, values, cycles):
    from semiquad_jax.control.cli import robustness_run
    from semiquad_jax.control.controller import load_controller
    from semiquad_jax.control.robustness import grid_axes

    data, tm, gains = load_controller(ctrl)
    axes = grid_axes({"thetadot": (values[0], values[-1], len(values))}, floor=None)
    return robustness_run(gait, data, tm, gains, law, axes, cycles)


def table(rows, cycles, steps) -> str:
    lines = [
        f"| θ̇0 error [rad/s] | full model ({cycles} cycles) | MuJoCo steps walked (of {steps}) | MuJoCo failure | agree |",
        "|---:|---|---:|---|:---:|",
    ]
    for r in rows:
        full = (
            "survived"
            if r["full_survived"]
            else f"{r['full_verdict']} (phase {r['full_failed_phase']}, cycle {r['full_cycles'] + 1})"
        )
        lines.append(
            f"| {r['thetadot']:+.2f} | {full} | {r['mujoco_steps']} | {r['mujoco_failure'] or '—'} | "
            f"{'yes' if r['agree'] else '**no**'} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    import semiquad_jax as sq
    from semiquad_jax.cli import _load
    from semiquad_jax.engine import walk_batch

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("gait")
    ap.add_argument("--controller", required=True)
    ap.add_argument("--law", default="sdp")
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--lo", type=float, default=-0.4)
    ap.add_argument("--hi", type=float, default=0.4)
    ap.add_argument("--points", type=int, default=17)
    ap.add_argument("--cycles", type=int, default=10)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    if args.points < 1:
        ap.error(f"--points must be >= 1, got {args.points}")
    values = np.linspace(args.lo, args.hi, args.points)
    ctrl_data = (
        json.loads((Path(args.controller) / "controller.json").read_text())
        if Path(args.controller).is_dir()
        else json.loads(Path(args.controller).read_text())
    )
    gait = _load(args.gait, ctrl_data["id"])
    info = machine_info()
    t0 = time.perf_counter()
    fm = full_model(gait, args.controller, args.law, values, args.cycles)
    t_full = time.perf_counter() - t0
    t0 = time.perf_counter()
    walks = walk_batch(
        gait,
        args.controller,
        [{"thetadot": float(v)} for v in values],
        args.steps,
        args.workers,
        law=args.law,
    )
    t_mujoco = time.perf_counter() - t0
    rows = []
    for v, p, w in zip(values, fm["points"], walks, strict=True):
        mj_ok = w["error"] is None and bool(w["survived"])
        rows.append(
            {
                "thetadot": float(v),
                "full_survived": bool(p["survived"]),
                "full_verdict": p["verdict"],
                "full_failed_phase": p["failed_phase"],
                "full_cycles": p["cycles_completed"],
                "full_contacts": p["contacts"],
                "mujoco_survived": mj_ok,
                "mujoco_steps": w["steps_walked"],
                "mujoco_failure": w["failure"],
                "mujoco_failed_phase": w.get("failed_phase"),
                "mujoco_speed_error": w.get("speed_error"),
                "mujoco_max_slip_mm": w.get("max_slip_mm"),
                "agree": bool(p["survived"]) == mj_ok,
            }
        )
    agree = sum(r["agree"] for r in rows)
    out = {
        "gait": args.gait,
        "id": gait.name,
        "controller": str(args.controller),
        "weights": ctrl_data.get("weights"),
        "law": args.law,
        "cycles": args.cycles,
        "steps": args.steps,
        "rows": rows,
        "agree": agree,
        "points": len(rows),
        "full_model_seconds": t_full,
        "mujoco_seconds": t_mujoco,
        "mujoco_workers": args.workers,
        "machine": info,
        "semiquad_jax": sq.__file__,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "agreement.json").write_text(json.dumps(out, indent=1))
    md = [
        f"# Full model against MuJoCo: {gait.name}, law {args.law}",
        "",
        f"`python benchmarks/mujoco_agreement.py {args.gait} --controller CTRL --out {args.out}` "
        f"(θ̇0 error {args.lo:+g} … {args.hi:+g} rad/s in {args.points}; full model {args.cycles} cycles, "
        f"batched, {t_full:.0f} s; MuJoCo {args.steps} steps a walk, {args.workers} workers, {t_mujoco:.0f} s).",
        "",
        f"Agreement on survive / fall: **{agree} of {len(rows)}**.",
        "",
        table(rows, args.cycles, args.steps),
        "",
    ]
    (args.out / "agreement.md").write_text("\n".join(md))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
