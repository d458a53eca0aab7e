"""`semiquad demo`: the whole pipeline end to end on built-in defaults.

1. design a realisable rigid-impact gait with margins from random starts (``semiquad design
   --free-configuration --realisable`` with lift-off, friction, torque and normal-force margins:
   the constrained solver), falling back to the bundled realisable gait;
2. verify it with the event-based simulator and in the 10-state model under constraint control;
3. synthesise the orbitally stabilising controller (``semiquad control``: Riccati reference, SDP);
4. run perturbed closed loops in one batch (``semiquad robustness``, θ̇0 errors of ±0.1 and
   ±0.2 rad/s for 10 cycles, 40 N m saturation, lift-off contact, the controller's default law;
   its survival map) and walk the gait in MuJoCo (``semiquad mujoco``, 10 steps);
5. write the gait, a summary and the figures to the output folder.

Every stage is the corresponding CLI command run in-process, so the demo shows exactly what a
user would type; progress lines go to stderr, the last lines say where the files are.
"""

from __future__ import annotations

import contextlib
import io
import json
import shutil
import sys
import time
from pathlib import Path

__all__ = ["run_demo", "register"]

BUNDLED_GAIT = Path(__file__).resolve().parent / "data" / "realisable_medium_deg3.json"
# Cycles of the 10-state model under constraint control, in the verification and the figures
# (the same run, so the full model is compiled once).
FULL_CYCLES = 2
# Margins of the demo's design: those of the bundled gait's search (README, "Realisable gaits").
DEMO_MARGINS = dict(lift_off=0.01, friction=0.1, torque=0.05, normal_force=60.0)


def _say(t0, message):
    print(f"[demo {time.perf_counter() - t0:6.1f} s] {message}", file=sys.stderr, flush=True)


def _run_json(argv) -> tuple[int, dict | None, str]:
    """Run a CLI command in-process; returns (exit code, its last JSON line parsed, error note)."""
    from .cli import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out):  # progress and errors still reach stderr
        rc = main(argv)
    text = out.getvalue().strip().splitlines()
    data = None
    for line in reversed(text):
        try:
            data = json.loads(line)
            break
        except json.JSONDecodeError:
            continue
    return rc, data, "" if rc == 0 else f"`semiquad {argv[0]}` exited with code {rc} (see the messages above)"


def run_demo(out="out", starts: int = 8, steps: int = 50, quick: bool = False) -> dict:
    """Run the demo; returns the summary dict (also written to OUT/summary.json)."""
    import numpy as np

    from . import plots
    from .cli import simulate_summary
    from .full import ConstraintPD, nominal_start, simulate_full
    from .gait import load_gait
    from .summary import verification_config, verified_solution

    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary: dict = {"stages": {}}

    # 1. Design.
    m = DEMO_MARGINS
    _say(
        t0,
        f"1/5 designing a realisable rigid-impact gait (degree 3, d = 0.0636 m, free configuration, energy; "
        f"margins: lift-off {m['lift_off']} m/s, friction {m['friction']}, torque {m['torque']:.0%}, "
        f"normal force {m['normal_force']:g} N) from {starts} random starts …",
    )
    design_dir = out / "design"
    argv = [
        "design",
        "--order",
        "3",
        "--step-length",
        "0.0636",
        "--free-configuration",
        "--realisable",
        "--objective",
        "energy",
        "--lift-off-margin",
        str(m["lift_off"]),
        "--friction-margin",
        str(m["friction"]),
        "--torque-margin",
        str(m["torque"]),
        "--normal-force-margin",
        str(m["normal_force"]),
        "--starts",
        str(starts),
        "--seed",
        "0",
        "--impact",
        "rigid",
        "--save",
        "1",
        "--out",
        str(design_dir),
        "--steps",
        str(steps),
    ]
    if quick:
        argv.append("--quick")
    rc, design, err = _run_json(argv)
    summary["stages"]["design"] = {"exit_code": rc, "result": design}
    saved = (design or {}).get("saved") or []
    found = Path(saved[0]) if rc == 0 and saved else None
    if found is None:
        if not BUNDLED_GAIT.exists():
            raise RuntimeError(
                f"the design stage found no realisable gait and no bundled gait exists:\n{err}"
            )
        _say(t0, "   no realisable gait with these margins from these starts; using the bundled one instead")
        found = BUNDLED_GAIT
        summary["gait_source"] = f"bundled ({BUNDLED_GAIT.name}); the search found none"
    else:
        summary["gait_source"] = f"designed in this run ({found.name})"
        _say(t0, f"   found {found.name}")
    gait_path = out / "gait.json"
    shutil.copyfile(found, gait_path)

    # 2. Verification.
    _say(t0, "2/5 verifying with the event-based simulator and the 10-state model …")
    gait = load_gait(gait_path)
    verification = simulate_summary(gait, "rigid", full=True, cycles=FULL_CYCLES)
    summary["stages"]["verify"] = verification
    _say(
        t0,
        f"   reduced: {verification['message']}, T_tot {verification['T_tot']:.4f} s, "
        f"periodicity {verification['periodicity_residual']['thetadot']:.1e}; "
        f"full model: {verification['full'].get('status')}",
    )

    # 3. Controller.
    _say(t0, "3/5 synthesising the controller (periodic Riccati reference and SDP) …")
    ctrl_dir = out / "controller"
    rc, control, err = _run_json(
        ["control", str(gait_path), "--out", str(ctrl_dir), "--impact", "rigid", "--json"]
    )
    summary["stages"]["control"] = {
        "exit_code": rc,
        "result": control,
        **({"error": err.strip()} if rc else {}),
    }
    if control:
        _say(
            t0,
            f"   spectral radius open loop {control.get('spectral_radius_open_loop'):.4g}, "
            f"Riccati {control.get('spectral_radius_reference'):.4g}, SDP {control.get('spectral_radius_sdp'):.4g} "
            f"({control.get('spectral_radius_sdp_polished'):.4g} after {control.get('sdp_polish_sweeps', 1)} polishing "
            "sweeps)",
        )

    # 4. Perturbed closed loops: θ̇0 errors of ±0.1 and ±0.2 rad/s, one batched robustness run
    # under the controller's default law, with its survival map.
    cycles = 10
    _say(
        t0,
        f"4/5 closed loops (the controller's default law) with θ̇0 errors −0.2 … +0.2 rad/s, 40 N m "
        f"saturation, lift-off contact, {cycles} cycles, one batch …",
    )
    figures = {"survival_map": out / "survival_map.png"}
    if rc != 0:
        summary["stages"]["closedloop"] = {"skipped": "no controller"}
        summary["stages"]["mujoco"] = {"skipped": "no controller"}
    else:
        summary["stages"]["closedloop"] = _closed_loops(
            t0, gait_path, ctrl_dir, cycles, figures["survival_map"]
        )
        summary["stages"]["mujoco"] = _mujoco_walk(t0, gait_path, ctrl_dir, MUJOCO_STEPS)

    # 5. Figures.
    _say(t0, "5/5 figures …")
    # The verification's simulator of record and full-model run again: the compiled functions
    # of stage 2 (another configuration would compile both simulators anew).
    config = verification_config("rigid")
    sol = verified_solution(gait, "rigid")
    full = simulate_full(sol, nominal_start(sol), ConstraintPD(), config=config, cycles=FULL_CYCLES)
    figures.update(
        phase_portrait=out / "phase_portrait.png",
        joints=out / "joints.png",
        torques=out / "torques.png",
        animation=out / "walk.gif",
    )
    plots.phase_portrait(
        [sol, full], labels=["reduced (nominal)", "full model, constraint PD"], path=figures["phase_portrait"]
    )
    plots.joint_trajectories(sol, full, path=figures["joints"])
    plots.torques(sol, full, path=figures["torques"])
    plots.stick_animation(sol, figures["animation"])
    summary["figures"] = {k: str(v) for k, v in figures.items()}
    summary["wall_time_s"] = time.perf_counter() - t0
    summary["full_model_max_abs_torque"] = float(np.asarray(full.max_abs_torque))
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    _say(t0, "done")
    print(f"gait:     {gait_path}")
    print(f"summary:  {out / 'summary.json'}")
    print(f"figures:  {', '.join(str(v) for v in figures.values())}")
    return summary


def _closed_loops(t0, gait_path, ctrl_dir, cycles, plot) -> dict:
    """`semiquad robustness` over θ̇0 errors −0.2, −0.1, 0, +0.1, +0.2 rad/s on the flat floor;
    per error its verdict, and the survival map drawn at `plot`."""
    rc, r, err = _run_json(
        [
            "robustness", str(gait_path), "--controller", str(ctrl_dir), "--errors",
            "thetadot=-0.2:0.2:5", "--floor", "none", "--cycles", str(cycles), "--plot", str(plot), "--json",
        ]
    )  # fmt: skip
    if rc != 0 or not r:
        return {"exit_code": rc, "error": err.strip()}
    stage = {"exit_code": rc, "law": r["law"], "contact_aware": r.get("contact_aware"), "cycles": cycles,
             "seconds": r["seconds"], "runs": {}}  # fmt: skip
    for p in r["points"]:
        key = f"{p['thetadot']:+.1f}"
        stage["runs"][key] = {
            k: p[k] for k in ("survived", "verdict", "failed_phase", "cycles_completed", "final_error")
        }
        ending = (
            f"{p['final_error']:.3g}" if p["survived"] else f"{p['verdict']} in phase {p['failed_phase']}"
        )
        _say(
            t0,
            f"   θ̇0 {key} rad/s: {'survived' if p['survived'] else 'fell'} ({p['cycles_completed']} cycles), ‖x⊥‖ at the end {ending}",
        )
    stage["all_survived"] = all(v["survived"] for v in stage["runs"].values())
    return stage


# Gait cycles of the demo's MuJoCo walk.
MUJOCO_STEPS = 10


def _mujoco_walk(t0, gait_path, ctrl_dir, steps) -> dict:
    """`semiquad mujoco` of the gait under its controller's default law: steps walked, mean speed
    against the nominal, the largest step-length error and slip."""
    _say(t0, f"   walking {steps} steps in MuJoCo (an independent physics engine) …")
    rc, w, err = _run_json(
        ["mujoco", str(gait_path), "--controller", str(ctrl_dir), "--steps", str(steps), "--json"]
    )
    if rc != 0 or not w:
        return {"exit_code": rc, "error": err.strip()}
    keys = ("survived", "steps_walked", "failure", "mean_speed", "nominal_speed", "speed_error",
            "step_length_error_mm", "max_slip_mm", "wall_time_s", "law")  # fmt: skip
    stage = {"exit_code": rc, "steps_requested": steps, **{k: w.get(k) for k in keys}}
    speed = "—" if w.get("speed_error") is None else f"{100 * w['speed_error']:+.1f} %"
    _say(
        t0,
        f"   MuJoCo: {w['steps_walked']}/{steps} steps ({w.get('failure') or 'no failure'}), speed vs nominal {speed}, "
        f"step-length error {w.get('step_length_error_mm')} mm, slip {w.get('max_slip_mm')} mm",
    )
    return stage


def _cmd_demo(args) -> int:
    if args.starts < 1 or args.steps < 1:
        from .cli import CliError

        raise CliError(f"--starts and --steps must be >= 1, got {args.starts}, {args.steps}")
    run_demo(args.out, starts=args.starts, steps=args.steps, quick=args.quick)
    return 0


def register(sub) -> None:
    p = sub.add_parser("demo", help="run the whole pipeline end to end on built-in defaults")
    p.add_argument("--out", default="out", help="output folder (default: out)")
    p.add_argument("--starts", type=int, default=8, help="random starts of the gait search (default 8)")
    p.add_argument(
        "--steps", type=int, default=50, help="warm-start Adam steps of the gait search (default 50)"
    )
    p.add_argument("--quick", action="store_true", help="a smaller search (for tests)")
    p.set_defaults(func=_cmd_demo)
