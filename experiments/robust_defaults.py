"""The evidence behind the controller's defaults: every candidate weight choice of
``control/selection.py``, with the contact-aware law and without, on one grid of θ̇0 errors ×
floor steps (one batched robustness run each, control.robustness.measure).

Each candidate's gain is its periodic Riccati gain (what the default law converges to), on the
transverse model of a controller built by ``semiquad control``.  Writes robust_defaults.json (per
configuration the half-widths, surviving fraction, the verdict and failing phase per point) and
robust_defaults.md (one table a configuration: rows the floor step, columns θ̇0).

    python experiments/robust_defaults.py --controller CTRL [--gait bundled:realisable_medium_deg3]
        [--cycles 10] [--quick] --out DIR
"""

from __future__ import annotations

import numpy as np
from _common import Progress, parser, setup, write_json


def main(argv=None) -> int:
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--controller", required=True, help="a controller directory of `semiquad control`")
    p.add_argument("--gait", default="bundled:realisable_medium_deg3", help="the controller's gait")
    p.add_argument("--cycles", type=int, default=10, help="cycles per closed loop (default 10)")
    args = p.parse_args(argv)
    out = setup(args)
    say = Progress("robust_defaults")

    from semiquad_jax.control import cli as ccli
    from semiquad_jax.control.closed_loop import feedback_law
    from semiquad_jax.control.controller import default_stance_limits, load_controller
    from semiquad_jax.control.riccati import periodic_riccati
    from semiquad_jax.control.robustness import GridAxis, measure
    from semiquad_jax.control.selection import CANDIDATES, diagonal_weights
    from semiquad_jax.gait import load_gait
    from semiquad_jax.hybrid import SimConfig
    from semiquad_jax.params import RobotParams

    data, tm, _ = load_controller(args.controller)
    sol = ccli.controller_orbit(load_gait(args.gait, data["id"]), data, tm)
    params = RobotParams()
    config = SimConfig.for_impact(data["impact"], grid=ccli.ROBUSTNESS_GRID_SAMPLES)
    thetadot = [-0.2, 0.0, 0.2] if args.quick else [-0.2, -0.1, 0.0, 0.1, 0.2]
    axes = [GridAxis("thetadot", np.array(thetadot)), GridAxis("floor", np.array([-0.005, 0.0, 0.005]))]
    names = ["soft", "thesis"] if args.quick else list(CANDIDATES)
    ph = sol.phases
    results, lines = {}, [f"# Weights × law on {data['id']} ({args.cycles} cycles)", ""]
    for name in names:
        reference = periodic_riccati(
            params, tm, ph.theta_end, ph.thetadot_end, weights=diagonal_weights(*CANDIDATES[name])
        )
        for aware in (True, False):
            law = feedback_law(tm, reference.gain, default_stance_limits(params) if aware else None)
            r = measure(sol, tm, law, axes, args.cycles, params, config)
            key = f"{name}{'' if aware else '_plain'}"
            results[key] = {"weights": CANDIDATES[name], "contact_aware": aware, **r}
            say(f"{key}: surviving {r['surviving_fraction']:.2f} ({r['seconds']:.0f} s)")
            cell = {
                (pt["thetadot"], pt["floor"]): "ok"
                if pt["survived"]
                else f"{pt['verdict']}@{pt['failed_phase']}"
                for pt in r["points"]
            }
            lines += [
                f"## {name} {CANDIDATES[name]}, {'contact-aware' if aware else 'plain'}: surviving {r['surviving_fraction']:.2f}",
                "",
                "| floor \\ θ̇0 | " + " | ".join(f"{v:+.1f}" for v in thetadot) + " |",
                "|---|" + "---|" * len(thetadot),
            ]
            for fl in axes[1].values:
                lines.append(
                    f"| {1000 * fl:+.0f} mm | " + " | ".join(cell[(v, fl)] for v in axes[0].values) + " |"
                )
            lines.append("")
    write_json(out / "robust_defaults.json", {"gait": data["id"], "cycles": args.cycles, "results": results})
    (out / "robust_defaults.md").write_text("\n".join(lines) + "\n")
    say(f"wrote {out / 'robust_defaults.json'} and {out / 'robust_defaults.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
