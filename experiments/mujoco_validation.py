"""MuJoCo as the independent judge (issue 13, item 4): which gaits walk in a real contact engine.

For each gait class — the realisable gait with margins (semiquad_jax/data/realisable_medium_deg3.json,
when bundled), the bundled rigid gait (thesis configuration: its trailing foot leaves the closing
impact moving into the floor, and its stance needs friction ratios near 1), and a published thesis
gait (2_velocity_small, thesis impact: the velocity-preserving impact is not physical) — the open
loop (nominal torques), the constraint PD and the SDP transverse feedback walk up to 20 gait cycles
in MuJoCo (semiquad_jax.engine) at μ = 0.7: steps walked, slip, speed error, where and why it fails.
Then the SDP law on the realisable gait (the bundled rigid gait with the PD when the realisable one
is missing) under θ̇0 errors ±0.05…±0.2, μ 0.5…1.0 and floor patches ±5 mm under the first landing,
and the sensitivity of the result to MuJoCo's settings (control period, contact stiffness, the
default contact, the no-slip solver, the time step).  Controllers come from ``semiquad control``
(cached in OUT/ctrl_* or --ctrl-cache DIR).  Writes OUT/mujoco_validation.{json,md} and, for the first walking SDP run of
the realisable gait (without it: the first walking PD run), OUT/mujoco_walk.gif.

    python experiments/mujoco_validation.py [--quick] [--realisable FILE] --out DIR
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from _common import RIGID_GAIT, ROOT, THESIS_GAITS, Progress, parser, setup, write_json  # noqa: E402

REALISABLE = ROOT / "semiquad_jax" / "data" / "realisable_medium_deg3.json"


def controller(gait_path, gait_id, impact, cache: Path, log, weights=None):
    """(data, tm, gains) of `semiquad control [--weights ...]`, computed once into CACHE/ctrl_ID[_wW]."""
    from semiquad_jax.control.controller import load_controller

    tag = "" if weights is None else "_w" + "-".join(f"{w:g}" for w in weights)
    folder = cache / f"ctrl_{gait_id or Path(gait_path).stem}{tag}"
    if (folder / "FAILED").exists():
        return None
    if not (folder / "controller.json").exists():
        log(f"semiquad control {gait_path} ({impact}) → {folder}")
        cmd = [
            sys.executable,
            "-m",
            "semiquad_jax.cli",
            "control",
            str(gait_path),
            "--impact",
            impact,
            "--out",
            str(folder),
        ]
        if gait_id:
            cmd += ["--id", gait_id]
        if weights is not None:
            cmd += ["--weights", *(f"{w:g}" for w in weights)]
        done = subprocess.run(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        if done.returncode != 0:
            log(f"no controller for {gait_path}: {done.stderr.strip().splitlines()[-1:]}")
            folder.mkdir(parents=True, exist_ok=True)
            (folder / "FAILED").write_text(done.stderr)
            return None
    return load_controller(folder)


def one(gait, law, ctrl, log, label, **kw):
    from semiquad_jax.engine import mujoco_walk

    t0 = time.perf_counter()
    result, s = mujoco_walk(gait, law, ctrl, **kw)
    s.pop("stances"), s.pop("impacts")
    row = {"label": label, **{k: v for k, v in s.items() if k != "steps"}, "steps": s["steps"]}
    log(
        f"{label}: {'walked' if s['survived'] else 'FAILED'} {s['steps_walked']}/{s['steps_requested']}"
        f" ({s['failure'] or 'ok'}), slip {s['max_slip_mm']}, speed error {s['speed_error']}, "
        f"{time.perf_counter() - t0:.0f} s"
    )
    return result, row


def _fmt(v, spec):
    return "—" if v is None else format(v, spec)


def table(rows, title) -> str:
    lines = [
        f"### {title}",
        "",
        "| run | steps walked | worst slip [mm] | speed error | worst step-length error [mm] | max F_t/F_n | min F_n [N] | peak τ [N m] | how it ended |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "skipped" in r:
            lines.append(f"| {r['label']} | — | — | — | — | — | — | — | not run: {r['skipped']} |")
            continue
        lines.append(
            f"| {r['label']} | {r['steps_walked']}/{r['steps_requested']} | {_fmt(r['max_slip_mm'], '.2f')} | "
            f"{_fmt(r['speed_error'], '+.1%')} | {_fmt(r['step_length_error_mm'], '.2f')} | "
            f"{_fmt(r['max_friction_ratio'], '.2f')} | {_fmt(r['min_normal_force'], '.0f')} | "
            f"{r['peak_torque']:.1f} | {r['failure'] or 'walked'} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    p = parser(__doc__.splitlines()[0])
    p.add_argument(
        "--realisable", default=str(REALISABLE), help="the realisable gait (default the bundled one)"
    )
    p.add_argument("--no-video", action="store_true", help="skip the GIF")
    p.add_argument("--ctrl-cache", default=None, help="folder of the cached controllers (default OUT)")
    p.add_argument(
        "--weights",
        type=float,
        nargs=4,
        default=(0.1, 1600.0, 8.0, 0.01),
        metavar=("Q_I", "Q_Y", "Q_YDOT", "R"),
        help="`semiquad control --weights` of the rigid-impact gaits' controllers (default 0.1 1600 8 "
        "0.01, the weights the realisable gait walks with; the thesis gait keeps the thesis's)",
    )
    args = p.parse_args()
    out = setup(args)
    log = Progress("mujoco_validation")
    cache = out if args.ctrl_cache is None else Path(args.ctrl_cache)

    import semiquad_jax as sq
    from semiquad_jax.engine import ContactSettings, WalkSettings
    from semiquad_jax.engine.video import save_video

    steps = 3 if args.quick else 20
    settings = WalkSettings(steps=steps)
    realisable = Path(args.realisable)
    gaits = []
    if realisable.exists():
        gaits.append(("realisable gait (rigid impact)", realisable, None, "rigid"))
    else:
        log(f"{realisable} not found: the realisable rows are skipped")
    gaits.append(("bundled rigid gait (thesis configuration)", RIGID_GAIT, None, "rigid"))
    gaits.append(
        ("published thesis gait 2_velocity_small (thesis impact)", THESIS_GAITS, "2_velocity_small", "thesis")
    )
    laws = ("open", "pd", "sdp") if not args.quick else ("open", "sdp")

    result = {
        "experiment": "mujoco_validation",
        "quick": args.quick,
        "steps": steps,
        "classes": [],
        "sweeps": [],
    }
    video_done = args.no_video
    md = [
        "# MuJoCo validation\n",
        f"`python experiments/mujoco_validation.py{' --quick' if args.quick else ''} --out {args.out}`\n",
    ]
    rows = []
    for name, path, gait_id, impact in gaits:
        gait = sq.load_gait(path, gait_id)
        ctrl = controller(path, gait_id, impact, cache, log, args.weights if impact == "rigid" else None)
        for law in laws:
            if ctrl is None and law not in ("open", "pd"):
                rows.append(
                    {"label": f"{name}, {law}", "gait_class": name, "skipped": "semiquad control failed"}
                )
                continue
            res, row = one(gait, law, ctrl, log, f"{name}, {law}", settings=settings)
            row["gait_class"] = name
            rows.append(row)
            wanted = (path == realisable and law == "sdp") if realisable.exists() else law == "pd"
            if not video_done and wanted and row["survived"]:
                row["video"] = str(out / "mujoco_walk.gif")
                row["video_renderer"] = save_video(
                    res.mj_model, res.trace, out / "mujoco_walk.gif", fps=10, size=(288, 180)
                )
                video_done = True
    result["classes"] = rows
    md.append(table(rows, f"Gait classes under three laws, μ = 0.7, {steps} steps"))

    # Sweeps and sensitivity on the realisable gait with the SDP (the bundled gait with PD if missing).
    if realisable.exists():
        sweep_gait, sweep_path, sweep_law = sq.load_gait(realisable), realisable, "sdp"
    else:
        sweep_gait, sweep_path, sweep_law = sq.load_gait(RIGID_GAIT), RIGID_GAIT, "pd"
    ctrl = controller(sweep_path, None, "rigid", cache, log, args.weights)
    if ctrl is None:
        sweep_law = "pd"
    cases = []
    sizes = (0.1,) if args.quick else (0.05, 0.1, 0.2)
    for size in sizes:
        for sign in (1, -1):
            cases.append((f"θ̇0 {sign * size:+g} rad/s", dict(errors={"thetadot": sign * size})))
    for mu in (0.5,) if args.quick else (0.5, 0.6, 0.8, 1.0):
        cases.append((f"μ = {mu:g}", dict(mu=mu)))
    for dh in (0.005,) if args.quick else (0.005, -0.005):
        cases.append((f"floor patch {1000 * dh:+g} mm", dict(floor=dh)))
    base = ContactSettings()
    dt = base.timestep
    sens = [
        (
            f"control period {1000 * dt:g} ms (every step)",
            dict(settings=WalkSettings(steps=steps, control_period=1)),
        )
    ]
    if not args.quick:
        sens += [
            (
                "control period 1 ms",
                dict(settings=WalkSettings(steps=steps, control_period=max(1, round(1e-3 / dt)))),
            ),
            ("solref (0.002, 2) (softer)", dict(contact=ContactSettings(solref=(0.002, 2.0)))),
            (
                "docs/model.md §13 contact: solref (0.002, 1), r = 1.5 mm, dt = 1e-4 s",
                dict(
                    contact=ContactSettings(timestep=1e-4, solref=(0.002, 1.0), foot_radius=0.0015),
                    settings=WalkSettings(steps=steps, control_period=5),
                ),
            ),
            (
                "MuJoCo's default contact (pyramidal, impratio 1, solref 0.02)",
                dict(
                    contact=ContactSettings(
                        cone="pyramidal",
                        impratio=1.0,
                        solref=(0.02, 1.0),
                        solimp=(0.9, 0.95, 0.001, 0.5, 2.0),
                    )
                ),
            ),
            ("no-slip solver, 10 iterations", dict(contact=ContactSettings(noslip_iterations=10))),
            (
                "time step 1e-4 s",
                dict(
                    contact=ContactSettings(timestep=1e-4),
                    settings=WalkSettings(steps=steps, control_period=3),
                ),
            ),
        ]
    sweep_rows = []
    for label, kw in cases + sens:
        kw.setdefault("settings", settings)
        kw.setdefault("contact", base)
        _, row = one(sweep_gait, sweep_law, ctrl, log, label, **kw)
        sweep_rows.append(row)
    result["sweeps"] = {"gait": str(sweep_path), "law": sweep_law, "rows": sweep_rows}
    md.append(
        table(sweep_rows, f"{sweep_path.name}, law {sweep_law}: errors, friction, floor and MuJoCo settings")
    )
    write_json(out / "mujoco_validation.json", result)
    (out / "mujoco_validation.md").write_text("\n".join(md))
    log(f"wrote {out / 'mujoco_validation.json'} and {out / 'mujoco_validation.md'}")


if __name__ == "__main__":
    main()
