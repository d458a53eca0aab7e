"""Survive / fall of the full 10-state model against MuJoCo over a grid of θ̇0 errors.

The same start in both (the nominal post-impact state of phase 1 with θ̇ moved by E, nothing else:
``full.perturb_state``, what ``closedloop --error thetadot=E`` and ``mujoco --error thetadot=E``
both apply): the full model under the saturated law for `cycles` cycles, batched
(``control.robustness``), and MuJoCo for `steps` gait cycles (``engine.walk_batch``).  Writes
``agreement.json`` (both sides per point) and ``agreement.md`` (the table) into `--out`.

Two diagnostics name the causes of disagreements:

* the full model once more with its open-loop clock frozen (z̈ = 0: ``full.simulate_full``
  integrates z = (θ, θ̇) of the nominal reduced motion in the same adaptive solve as the state; a
  transverse law never reads it, but past the nominal phase end the reduced dynamics along the
  extrapolated constraint become singular, and the solver stops there; ``--law open`` reads z, so
  it gets no such run), and where each phase's clock blows up;
* for points the full model calls slipped in phase 1, a dense run of the first phase: how long
  the stance foot's friction demand stays above μ after the start, and the start's lift-off
  impulse.

    python benchmarks/mujoco_agreement.py bundled:realisable_medium_deg3 --controller CTRL \\
        --out benchmarks/results/mujoco/agreement_realisable [--points 17] [--workers 2]
"""

from __future__ import annotations

import argparse
import contextlib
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


@contextlib.contextmanager
def clock_frozen():
    """full.simulate_full with z̈ = 0 (its `_reduced_field` giving θ̈ = 0; the torques it also gives,
    which only the open loop reads, unchanged)."""
    from semiquad_jax import full

    original = full._reduced_field

    def frozen(params, curve, theta, thetadot):
        out = original(params, curve, theta, thetadot)
        return (0.0 * out[0], *out[1:])

    import jax

    full._reduced_field = frozen
    jax.clear_caches()  # the compiled runs traced the clock as it was
    try:
        yield
    finally:
        full._reduced_field = original
        jax.clear_caches()


def clock_blow_up(sol, limit=100.0, h=1e-5, horizon=1.0):
    """Per phase, the time [s] after its nominal start at which the nominal reduced motion,
    continued past the phase end, reaches |θ̇| > `limit` (None: not within `horizon`)."""
    import semiquad_jax as sq
    from semiquad_jax.engine.fastlaw import NumpyCurves, NumpyDynamics, reduced_field

    dyn, curves, ph = NumpyDynamics(sq.RobotParams()), NumpyCurves(sol), sol.phases
    out = []
    for k in range(4):
        z, t = np.array([float(ph.theta_start[k]), float(ph.thetadot_start[k])]), 0.0

        def field(zz, k=k):
            return np.array([zz[1], reduced_field(dyn, curves, k, zz[0], zz[1])[0]])

        while t < horizon and np.all(np.isfinite(z)) and abs(z[1]) <= limit:
            k1 = field(z)
            k2 = field(z + 0.5 * h * k1)
            k3 = field(z + 0.5 * h * k2)
            z, t = z + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + field(z + h * k3)), t + h
        out.append(None if t >= horizon else t)
    return out


def start_friction(gait, ctrl, law_name, values, grid=400):
    """Per θ̇0 error: (time [s] from the start with the stance foot's friction demand above μ in
    phase 1, its peak, the start's lift-off impulse [N s]), one dense cycle."""
    import jax
    import jax.numpy as jnp

    import semiquad_jax as sq
    from semiquad_jax import full
    from semiquad_jax.control.cli import controller_orbit, make_law
    from semiquad_jax.control.closed_loop import _stance_checks
    from semiquad_jax.control.controller import load_controller
    from semiquad_jax.hybrid import SimConfig

    data, tm, gains = load_controller(ctrl)
    sol, law, params = controller_orbit(gait, data, tm), make_law(law_name, tm, gains), sq.RobotParams()
    config = SimConfig.for_impact(data["impact"], grid=grid)
    x0s = jnp.stack([full.perturb_state(full.nominal_start(sol), {"thetadot": float(v)}) for v in values])

    def one(x0):
        res = full.simulate_full(sol, x0, law, params, config, 1, True, None, True)
        _, ratio, _ = jax.vmap(lambda x, u: _stance_checks(params, x[:5], x[5:], u))(
            res.x_grid[0], res.u_grid[0]
        )
        return res.t_grid[0], ratio, jnp.linalg.norm(res.contact_impulses[0])

    t, ratio, impulse = (np.asarray(a) for a in jax.jit(jax.vmap(one))(x0s))
    over = ratio > params.friction
    return [
        (float(t[i][over[i]].max()) if over[i].any() else 0.0, float(ratio[i].max()), float(impulse[i]))
        for i in range(len(values))
    ]


def phase_failures(gait, ctrl, law_name, values, cycles):
    """Per θ̇0 error whose full-model run ends in the simulator's own failure: (the failing phase,
    how long it ran [s], θ̇ at the end of the phase before, θ̈ at its start under its own law)."""
    import jax
    import jax.numpy as jnp

    import semiquad_jax as sq
    from semiquad_jax import full
    from semiquad_jax.control.cli import ROBUSTNESS_GRID_SAMPLES, controller_orbit, make_law
    from semiquad_jax.control.controller import load_controller
    from semiquad_jax.hybrid import SimConfig

    data, tm, gains = load_controller(ctrl)
    sol, law, params = controller_orbit(gait, data, tm), make_law(law_name, tm, gains), sq.RobotParams()
    config = SimConfig.for_impact(data["impact"], grid=ROBUSTNESS_GRID_SAMPLES)
    x0s = jnp.stack([full.perturb_state(full.nominal_start(sol), {"thetadot": float(v)}) for v in values])
    run = jax.jit(
        jax.vmap(lambda x0: full.simulate_full(sol, x0, law, params, config, cycles, True, None, True))
    )
    res = run(x0s)
    out = []
    for i in range(len(values)):
        j = int(res.failed_phase[i]) - 1
        k = j % 4
        x = res.x_start[i, j]
        u = jnp.clip(
            law(params, k, sol.phases.curve(k), 0.0, x[:5], x[5:], jnp.zeros(2)),
            -params.torque_limit,
            params.torque_limit,
        )
        thetaddot = float(full.full_dynamics(params, x, u)[5])
        before = float(res.x_end[i, j - 1, 5]) if j > 0 else float("nan")
        out.append((j + 1, float(res.duration[i, j]), before, thetaddot))
    return out


def cause(r, blow_up) -> str:
    """Why a disagreeing point disagrees (from the diagnostics)."""
    if r["agree"]:
        return ""
    if r.get("full_sim_phase_time") is not None:
        k = (r["full_failed_phase"] - 1) % 4
        t = blow_up[k]
        if r["full_verdict"] == "step_limit" and t is not None and abs(r["full_sim_phase_time"] - t) < 1e-3:
            return (
                f"full model: phase {k + 1} stops {r['full_sim_phase_time']:.4f} s in, where its open-loop clock z "
                "(integrated with the state in one adaptive solve; the law ignores it) reaches the reduced "
                "dynamics' singularity past the nominal phase end"
                + ("; with z frozen it survives" if r.get("full_frozen_survived") else "")
            )
        if r["full_verdict"] == "no_impact" and r["full_sim_phase_time"] < 1e-9:
            return (
                f"full model: the swing's at-rest event fires at its start: θ̇ = {r['full_theta_dot_before']:.1e} "
                f"from the lift phase and θ̈ = {r['full_theta_ddot_start']:+.2f} rad/s² under the swing's law, so "
                "whether it fires depends on the sign of that rounding residual"
                + ("; with z frozen (other rounding) it survives" if r.get("full_frozen_survived") else "")
            )
    if r["full_verdict"] == "slipped" and r.get("full_slip_ms") is not None:
        return (
            f"full model: friction demand up to {r['full_peak_ratio']:.2f} > μ for the first "
            f"{r['full_slip_ms']:.1f} ms after the start's lift-off impulse ({r['full_start_impulse']:.2f} N s); "
            f"MuJoCo's foot slides {r['mujoco_max_slip_mm']:.2f} mm in the whole walk"
        )
    return "not classified"


def _weights_flag(w) -> str:
    """` --weights Q_I Q_Y Q_YDOT R` of a controller's diagonal weights ("" when not diagonal)."""
    if not w:
        return ""
    q, r = np.asarray(w["q"]), np.asarray(w["r"])
    if not (np.allclose(q, np.diag(np.diag(q))) and np.allclose(r, r[0, 0] * np.eye(len(r)))):
        return " (weights in agreement.json)"
    return f" --weights {q[0, 0]:g} {q[1, 1]:g} {q[5, 5]:g} {r[0, 0]:g}"


def table(rows, cycles, steps) -> str:
    lines = [
        f"| θ̇0 error [rad/s] | full model ({cycles} cycles) | full model, clock frozen | "
        f"MuJoCo steps walked (of {steps}) | MuJoCo failure | agree | cause |",
        "|---:|---|---|---:|---|:---:|---|",
    ]

    def verdict(ok, v, k, c):
        return "survived" if ok else f"{v} (phase {k}, cycle {c + 1})"

    for r in rows:
        full = verdict(r["full_survived"], r["full_verdict"], r["full_failed_phase"], r["full_cycles"])
        frozen = (
            "—"
            if r.get("full_frozen_survived") is None
            else verdict(
                r["full_frozen_survived"],
                r["full_frozen_verdict"],
                r["full_frozen_failed_phase"],
                r["full_frozen_cycles"],
            )
        )
        lines.append(
            f"| {r['thetadot']:+.2f} | {full} | {frozen} | {r['mujoco_steps']} | {r['mujoco_failure'] or '—'} | "
            f"{'yes' if r['agree'] else '**no**'} | {r['cause']} |"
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
    ap.add_argument(
        "--mujoco-walks", type=Path, help="mujoco_walks.json of an earlier run of the same grid: no walks"
    )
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
    frozen = None
    if args.law != "open":
        with clock_frozen():
            frozen = full_model(gait, args.controller, args.law, values, args.cycles)
    t0 = time.perf_counter()
    if args.mujoco_walks is not None:  # the walks of an earlier run of the same grid
        earlier = json.loads(args.mujoco_walks.read_text())
        walks, t_mujoco = earlier["walks"], earlier["seconds"]
        if [w["case"] for w in walks] != [{"thetadot": float(v)} for v in values]:
            ap.error(f"--mujoco-walks {args.mujoco_walks}: not the walks of this grid")
    else:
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
        if frozen is not None:
            q = frozen["points"][len(rows) - 1]
            rows[-1].update(
                full_frozen_survived=bool(q["survived"]),
                full_frozen_verdict=q["verdict"],
                full_frozen_failed_phase=q["failed_phase"],
                full_frozen_cycles=q["cycles_completed"],
            )
    slipped = [
        i for i, r in enumerate(rows) if r["full_verdict"] == "slipped" and r["full_failed_phase"] == 1
    ]
    if slipped:
        for i, (t_over, peak, impulse) in zip(
            slipped, start_friction(gait, args.controller, args.law, values[slipped]), strict=True
        ):
            rows[i].update(full_slip_ms=1000.0 * t_over, full_peak_ratio=peak, full_start_impulse=impulse)
    simulator = [
        i
        for i, r in enumerate(rows)
        if r["full_verdict"] in ("step_limit", "no_impact", "no_stop", "solver_failure")
    ]
    if simulator:
        for i, (phase, t_run, before, thetaddot) in zip(
            simulator,
            phase_failures(gait, args.controller, args.law, values[simulator], args.cycles),
            strict=True,
        ):
            rows[i].update(
                full_sim_phase=phase,
                full_sim_phase_time=t_run,
                full_theta_dot_before=before,
                full_theta_ddot_start=thetaddot,
            )
    from semiquad_jax.control.cli import controller_orbit
    from semiquad_jax.control.controller import load_controller

    data, tm, _ = load_controller(args.controller)
    blow_up = clock_blow_up(controller_orbit(gait, data, tm))
    for r in rows:
        r["cause"] = cause(r, blow_up)
    agree = sum(r["agree"] for r in rows)
    agree_frozen = (
        None if frozen is None else sum(r["full_frozen_survived"] == r["mujoco_survived"] for r in rows)
    )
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
        "agree_with_the_clock_frozen": agree_frozen,
        "clock_blow_up_s": blow_up,
        "nominal_phase_durations_s": [
            float(d) for d in np.asarray(controller_orbit(gait, data, tm).phases.duration)
        ],
        "points": len(rows),
        "full_model_seconds": t_full,
        "mujoco_seconds": t_mujoco,
        "mujoco_workers": args.workers,
        "machine": info,
        "semiquad_jax": sq.__file__,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "agreement.json").write_text(json.dumps(out, indent=1))
    (args.out / "mujoco_walks.json").write_text(json.dumps({"walks": walks, "seconds": t_mujoco}))
    md = [
        f"# Full model against MuJoCo: {gait.name}, law {args.law}",
        "",
        f"`python benchmarks/mujoco_agreement.py {args.gait} --controller CTRL --out {args.out}` "
        f"(θ̇0 error {args.lo:+g} … {args.hi:+g} rad/s in {args.points}; full model {args.cycles} cycles, "
        f"batched, {t_full:.0f} s; MuJoCo {args.steps} steps a walk, {args.workers} workers, {t_mujoco:.0f} s"
        + ("" if args.mujoco_walks is None else ", the walks of an earlier run of this grid")
        + f"). CTRL: `semiquad control {args.gait} --out CTRL`"
        + _weights_flag(ctrl_data.get("weights"))
        + ".",
        "",
        f"Agreement on survive / fall: **{agree} of {len(rows)}**"
        + (
            ""
            if agree_frozen is None
            else f"; with the full model's clock frozen: **{agree_frozen} of {len(rows)}**"
        )
        + ".",
        "",
        "The open-loop clock of the full model, continued past each phase's nominal end, blows up "
        + ", ".join(
            f"phase {k + 1}: {'—' if t is None else f'{t:.4f} s'} (nominal {d:.4f} s)"
            for k, (t, d) in enumerate(zip(blow_up, out["nominal_phase_durations_s"], strict=True))
        )
        + ".",
        "",
        table(rows, args.cycles, args.steps),
        "",
    ]
    (args.out / "agreement.md").write_text("\n".join(md))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
