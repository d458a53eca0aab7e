"""`semiquad demo`: the whole pipeline end to end on built-in defaults.

1. design a realisable rigid-impact gait with margins from random starts (``semiquad design
   --free-configuration --realisable`` with lift-off, friction, torque and normal-force margins:
   the constrained solver), the cheapest confirmed gaits ranked by their controller's basin
   (``--rank robustness``), falling back to the bundled realisable gait;
2. verify it with the event-based simulator and in the 10-state model under constraint control;
3. its orbitally stabilising controller (the one the ranking built, else ``semiquad control``:
   weights chosen by basin and a MuJoCo walk, Riccati reference, SDP);
4. run perturbed closed loops in one batch (``semiquad robustness``, θ̇0 errors of ±0.1 and
   ±0.2 rad/s for 10 cycles, 40 N m saturation, lift-off contact, the controller's default law;
   its survival map) and walk the gait in MuJoCo (``semiquad mujoco``, 10 steps);
5. write the gait, a summary and the figures to the output folder.

Each stage is a function of this module (:func:`design_stage`, :func:`verify_stage`,
:func:`control_stage`, :func:`closed_loop_stages`, :func:`write_out`; :func:`run_demo` calls them
in order), and each runs the corresponding CLI command in-process, so the demo shows exactly what
a user would type; progress lines go to stderr, and the command's last lines say where the files
are.
"""

from __future__ import annotations

import contextlib
import io
import json
import shutil
import sys
import time
from pathlib import Path

__all__ = [
    "run_demo", "design_stage", "verify_stage", "control_stage", "closed_loop_stages", "write_out", "register",
]  # fmt: skip

BUNDLED_GAIT = Path(__file__).resolve().parent / "data" / "realisable_medium_deg3.json"
# Cycles of the 10-state model under constraint control, in the verification and the figures
# (the same run, so the full model is compiled once).
FULL_CYCLES = 2
# Margins of the demo's design: those of the bundled gait's search (README, "Realisable gaits").
DEMO_MARGINS = dict(lift_off=0.01, friction=0.1, torque=0.05, normal_force=60.0)
# The confirmed gaits of the demo's search ranked by their controller's basin (θ̇0 −0.2 … +0.2
# rad/s, 10 cycles): each costs a controller, so a few.
DEMO_RANK_TOP = 2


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
    """Run the demo's stages in order; returns the summary dict (also written to OUT/summary.json,
    beside the gait, the controller and the figures)."""
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary: dict = {"stages": {}}
    summary["stages"]["design"], gait_path, summary["gait_source"] = design_stage(
        t0, out, starts, steps, quick
    )
    gait, summary["stages"]["verify"] = verify_stage(t0, gait_path)
    ranked = None
    if summary["gait_source"].startswith("designed"):  # its controller, if the ranking built one
        name = Path(summary["stages"]["design"]["result"]["saved"][0]).stem
        ranked = out / "design" / "controllers" / name
    summary["stages"]["control"], ctrl_dir = control_stage(t0, gait_path, out / "controller", ranked)
    figures = {"survival_map": out / "survival_map.png"}
    summary["stages"].update(closed_loop_stages(t0, gait_path, ctrl_dir, figures["survival_map"]))
    write_out(t0, out, gait, figures, summary)
    return summary


def design_stage(t0, out: Path, starts: int, steps: int, quick: bool) -> tuple[dict, Path, str]:
    """Stage 1: ``semiquad design`` of a realisable gait with :data:`DEMO_MARGINS` into OUT/design,
    the best one saved copied to OUT/gait.json (the bundled gait where it saved none).  Returns
    (the stage's record, the gait's path, where the gait came from)."""
    m = DEMO_MARGINS
    _say(
        t0,
        f"1/5 designing a realisable rigid-impact gait (degree 3, d = 0.0636 m, free configuration, energy; "
        f"margins: lift-off {m['lift_off']} m/s, friction {m['friction']}, torque {m['torque']:.0%}, "
        f"normal force {m['normal_force']:g} N) from {starts} random starts …",
    )
    argv = [
        "design", "--order", "3", "--step-length", "0.0636", "--free-configuration", "--realisable",
        "--objective", "energy", "--lift-off-margin", str(m["lift_off"]), "--friction-margin", str(m["friction"]),
        "--torque-margin", str(m["torque"]), "--normal-force-margin", str(m["normal_force"]),
        "--starts", str(starts), "--seed", "0", "--impact", "rigid", "--save", "1",
        "--out", str(out / "design"), "--steps", str(steps),
    ]  # fmt: skip
    if quick:
        argv.append("--quick")
    rank = ["--rank", "robustness", "--rank-errors", "thetadot=-0.2:0.2:5", "--rank-floor", "none"]
    # The cheapest DEMO_RANK_TOP confirmed gaits ranked by their controller's basin; a search that
    # confirms fewer is ranked again from its checkpoint with one, then by cost.
    for attempt, extra in enumerate(
        ([*rank, "--top", str(DEMO_RANK_TOP)], [*rank, "--top", "1", "--resume"], ["--resume"])
    ):
        if attempt:
            _say(t0, f"   ranking again from the checkpoint: {' '.join(extra)}")
        rc, design, err = _run_json([*argv, *extra])
        if rc == 0:
            break
    stage = {"exit_code": rc, "result": design, "ranked_by": "cost" if attempt == 2 else "robustness"}
    saved = (design or {}).get("saved") or []
    found = Path(saved[0]) if rc == 0 and saved else None
    if found is None:
        if not BUNDLED_GAIT.exists():
            raise RuntimeError(
                f"the design stage found no realisable gait and no bundled gait exists:\n{err}"
            )
        _say(t0, "   no realisable gait with these margins from these starts; using the bundled one instead")
        found = BUNDLED_GAIT
        source = f"bundled ({BUNDLED_GAIT.name}); the search found none"
    else:
        source = f"designed in this run ({found.name})"
        _say(t0, f"   found {found.name}")
    gait_path = out / "gait.json"
    shutil.copyfile(found, gait_path)
    return stage, gait_path, source


def verify_stage(t0, gait_path: Path):
    """Stage 2: the gait under the event-based simulator and in the 10-state model
    (:func:`..cli.simulate_summary`, :data:`FULL_CYCLES` cycles).  Returns (the gait, its record)."""
    from .cli import simulate_summary
    from .gait import load_gait

    _say(t0, "2/5 verifying with the event-based simulator and the 10-state model …")
    gait = load_gait(gait_path)
    verification = simulate_summary(gait, "rigid", full=True, cycles=FULL_CYCLES)
    _say(
        t0,
        f"   reduced: {verification['message']}, T_tot {verification['T_tot']:.4f} s, "
        f"periodicity {verification['periodicity_residual']['thetadot']:.1e}; "
        f"full model: {verification['full'].get('status')}",
    )
    return gait, verification


def control_stage(
    t0, gait_path: Path, ctrl_dir: Path, ranked: Path | None = None
) -> tuple[dict, Path | None]:
    """Stage 3: the gait's controller in `ctrl_dir`: the one the ranking built (`ranked`, a
    folder of ``semiquad design --rank robustness``), or ``semiquad control`` of the gait.
    Returns (the stage's record, the controller's folder, or None where the command failed)."""
    if ranked is not None and (ranked / "controller.json").is_file():
        _say(t0, f"3/5 the controller the ranking built ({ranked}) …")
        shutil.copytree(ranked, ctrl_dir, dirs_exist_ok=True)
        rc, err = 0, ""
        control = json.loads((ctrl_dir / "controller.json").read_text())["summary"]
        source = "the ranking's"
    else:
        _say(t0, "3/5 synthesising the controller (periodic Riccati reference and SDP) …")
        rc, control, err = _run_json(
            ["control", str(gait_path), "--out", str(ctrl_dir), "--impact", "rigid", "--json"]
        )
        source = "semiquad control"
    stage = {"exit_code": rc, "result": control, "source": source, **({"error": err.strip()} if rc else {})}
    if control:
        _say(
            t0,
            f"   spectral radius open loop {control.get('spectral_radius_open_loop'):.4g}, "
            f"Riccati {control.get('spectral_radius_reference'):.4g}, SDP {control.get('spectral_radius_sdp'):.4g} "
            f"({control.get('spectral_radius_sdp_polished'):.4g} after {control.get('sdp_polish_sweeps', 1)} polishing "
            "sweeps)",
        )
    return stage, (ctrl_dir if rc == 0 else None)


# Gait cycles of the demo's closed loops.
CLOSED_LOOP_CYCLES = 10


def closed_loop_stages(t0, gait_path: Path, ctrl_dir: Path | None, plot: Path) -> dict:
    """Stage 4: perturbed closed loops (θ̇0 errors of ±0.1 and ±0.2 rad/s, one batched robustness
    run under the controller's default law, its survival map drawn at `plot`) and the MuJoCo
    walk; both skipped without a controller.  Returns their records, as ``closedloop`` and
    ``mujoco``."""
    cycles = CLOSED_LOOP_CYCLES
    _say(
        t0,
        f"4/5 closed loops (the controller's default law) with θ̇0 errors −0.2 … +0.2 rad/s, 40 N m "
        f"saturation, lift-off contact, {cycles} cycles, one batch …",
    )
    if ctrl_dir is None:
        return {"closedloop": {"skipped": "no controller"}, "mujoco": {"skipped": "no controller"}}
    return {
        "closedloop": _closed_loops(t0, gait_path, ctrl_dir, cycles, plot),
        "mujoco": _mujoco_walk(t0, gait_path, ctrl_dir, MUJOCO_STEPS),
    }


def write_out(t0, out: Path, gait, figures: dict, summary: dict) -> None:
    """Stage 5: the figures of the gait (the reduced solution and the full model under
    constraint control) added to `figures`, their paths, the wall time and the full model's
    largest torque added to `summary`, and `summary` written to OUT/summary.json."""
    import numpy as np

    from . import plots
    from .full import ConstraintPD, nominal_start, simulate_full
    from .summary import verification_config, verified_solution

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

    def mm(v):
        return "—" if v is None else f"{v:.2f} mm"

    speed = "—" if w.get("speed_error") is None else f"{100 * w['speed_error']:+.1f} %"
    _say(
        t0,
        f"   MuJoCo: {w['steps_walked']}/{steps} steps ({w.get('failure') or 'no failure'}), speed vs nominal {speed}, "
        f"step-length error {mm(w.get('step_length_error_mm'))}, slip {mm(w.get('max_slip_mm'))}",
    )
    return stage


def _cmd_demo(args) -> int:
    if args.starts < 1 or args.steps < 1:
        from .cli import CliError

        raise CliError(f"--starts and --steps must be >= 1, got {args.starts}, {args.steps}")
    summary = run_demo(args.out, starts=args.starts, steps=args.steps, quick=args.quick)
    out = Path(args.out)
    print(f"gait:     {out / 'gait.json'}")
    print(f"summary:  {out / 'summary.json'}")
    print(f"figures:  {', '.join(summary['figures'].values())}")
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
