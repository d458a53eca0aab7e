"""The gaits of a search ranked by robustness, walked in MuJoCo: the table of the ranked search.

Reads the output folder of ``semiquad design … --rank robustness --top K --save K --out RUN``
(``summary.json``'s ``ranked`` rows, the saved gaits ``RUN/NAME.json`` and their controllers
``RUN/controllers/NAME/``) and walks each ranked gait `--steps` steps in MuJoCo under its
controller's default law from the nominal start, the gaits in worker processes.  Writes
ranked_walks.json (per gait: cost, the full model's basin half-widths, whether it survives
θ̇0 ± 0.2 rad/s for the robustness grid's cycles, the MuJoCo walk's steps, speed, step-length
error and slip) and ranked_walks.md (the table), and prints the counts.

    python experiments/ranked_walks.py --run RUN [--steps 20] [--workers 2] --out DIR
"""

from __future__ import annotations

import json
from pathlib import Path

from _common import Progress, parser, setup, write_json

THETADOT_ERROR = 0.2  # the must-show's θ̇0 error [rad/s], both signs


def _holds(block: dict, size: float) -> bool:
    hw = (block or {}).get("half_widths", {}).get("thetadot")
    return bool(hw) and hw["minus"] <= -size + 1e-9 and hw["plus"] >= size - 1e-9


def main(argv=None) -> int:
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--run", required=True, help="the output folder of the ranked `semiquad design`")
    p.add_argument("--steps", type=int, default=20, help="MuJoCo steps a gait (default 20)")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    args = p.parse_args(argv)
    out = setup(args)
    say = Progress("ranked_walks")
    run = Path(args.run)
    summary = json.loads((run / "summary.json").read_text())
    ranked = [r for r in summary.get("ranked") or [] if r.get("controller")]
    if not ranked:
        raise SystemExit(
            f"{run / 'summary.json'}: no ranked gait with a controller (run with --rank robustness)"
        )
    saved = {Path(f).stem: f for f in summary.get("saved") or []}
    jobs, names = [], []
    for row in ranked:
        name = Path(row["controller"]).parent.name
        if name not in saved:
            raise SystemExit(f"gait {name} was not saved: rerun the search with --save {len(ranked)} or more")
        jobs.append((saved[name], row["controller"], int(args.steps)))
        names.append(name)

    from semiquad_jax.design.parallel import map_in_workers
    from semiquad_jax.engine.batch import walk_gait_file

    say(f"walking {len(jobs)} ranked gaits {args.steps} steps each in MuJoCo, {args.workers} workers")
    walks = map_in_workers(walk_gait_file, jobs, args.workers)
    rows = []
    for name, row, w in zip(names, ranked, walks, strict=True):
        hw = row["half_widths"]
        rows.append(
            {
                "gait": name,
                "cost": row["cost"],
                "thetadot_minus": hw["thetadot"]["minus"],
                "thetadot_plus": hw["thetadot"]["plus"],
                "floor_minus_mm": 1000 * hw["floor"]["minus"] if "floor" in hw else None,
                "floor_plus_mm": 1000 * hw["floor"]["plus"] if "floor" in hw else None,
                "surviving_fraction": row["surviving_fraction"],
                "law": row["law"],
                "weights": row["weights"],
                "holds_thetadot_0.2": _holds(row, THETADOT_ERROR),
                "mujoco_steps": w["steps_walked"],
                "mujoco_survived": bool(w["survived"]),
                "mujoco_speed_error": w.get("speed_error"),
                "mujoco_step_length_error_mm": w.get("step_length_error_mm"),
                "mujoco_max_slip_mm": w.get("max_slip_mm"),
                "mujoco_failure": w.get("failure") or w.get("error"),
            }
        )
    held = sum(r["holds_thetadot_0.2"] for r in rows)
    walked = sum(r["mujoco_steps"] >= args.steps for r in rows)
    result = {
        "run": str(run),
        "command": summary.get("command"),
        "search_wall_s": summary.get("wall_s"),
        "steps": args.steps,
        "gaits": len(rows),
        "hold_thetadot_0.2": held,
        "walk_all_steps": walked,
        "rows": rows,
    }
    write_json(out / "ranked_walks.json", result)
    lines = [
        "| # | gait | cost | θ̇0 basin [rad/s] | floor basin [mm] | surviving | weights, law | ±0.2 rad/s | MuJoCo steps | speed | step err [mm] | slip [mm] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for i, r in enumerate(rows, 1):

        def f(v, spec):
            return "—" if v is None else format(v, spec)

        lines.append(
            f"| {i} | {r['gait']} | {r['cost']:.4g} | {r['thetadot_minus']:+.2f} … {r['thetadot_plus']:+.2f} | "
            f"{f(r['floor_minus_mm'], '+.1f')} … {f(r['floor_plus_mm'], '+.1f')} | {r['surviving_fraction']:.2f} | "
            f"{' '.join(f'{w:g}' for w in r['weights'])}, {r['law']} | {'yes' if r['holds_thetadot_0.2'] else 'no'} | "
            f"{r['mujoco_steps']}/{args.steps} | {f(r['mujoco_speed_error'], '+.1%')} | "
            f"{f(r['mujoco_step_length_error_mm'], '.2f')} | {f(r['mujoco_max_slip_mm'], '.2f')} |"
        )
    (out / "ranked_walks.md").write_text("\n".join(lines) + "\n")
    say(
        f"{held} of {len(rows)} hold θ̇0 ±{THETADOT_ERROR} rad/s in the full model; {walked} walk {args.steps} MuJoCo steps"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
