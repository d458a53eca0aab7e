"""Sampling error of the margins on the simulator's dense grid (:func:`semiquad_jax.metrics.gait_margins`).

    python benchmarks/margins_grid.py [--fine 2022] --out benchmarks/results/margins_grid.json

Five of the seven margins (friction_stance, normal_force, torque, clearance, joint_height) are
extrema over ``SimConfig.grid`` samples per phase, uniform in time; lift_off and friction_impact
are impact quantities, exact.  For the bundled gait (rigid impact) and the published gaits (thesis
impact) this evaluates the margins at the grids 24, 48 (the default) and 96 and at a much finer
grid, and reports grid minus fine (≥ 0 up to rounding: a grid can only miss the extremum).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from benchmarks._machine import machine_info  # noqa: E402
from semiquad_jax.gait import THESIS_GAITS_FILE, load_gait, load_gaits  # noqa: E402
from semiquad_jax.hybrid import SimConfig, simulate_reduced  # noqa: E402
from semiquad_jax.metrics import MARGIN_KEYS, gait_margins  # noqa: E402

GRIDS = (24, 48, 96)


def margins_at(gait, impact: str, grid: int) -> dict:
    config = SimConfig.for_impact(impact, rtol=1e-12, atol=1e-12, grid=grid)
    sol = simulate_reduced(gait, config=config)
    return {k: float(np.asarray(v)) for k, v in gait_margins(sol).items()}, int(sol.status)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--fine",
        type=int,
        default=2022,
        help="points per phase of the reference grid (default 2022 = 43·47 + 1, which contains the default 48-point grid)",
    )
    parser.add_argument("--out", default=None, help="JSON output (default: print only)")
    args = parser.parse_args(argv)

    cases = [(load_gait(ROOT / "semiquad_jax/data/rigid_medium_deg3.json"), "rigid")]
    cases += [(g, "thesis") for g in load_gaits(THESIS_GAITS_FILE)]
    rows = []
    worst = {g: {k: 0.0 for k in MARGIN_KEYS} for g in GRIDS}
    for gait, impact in cases:
        fine, status = margins_at(gait, impact, args.fine)
        if status != 0:
            continue
        row = {"id": gait.name, "impact": impact, "fine": fine, "error": {}}
        for grid in GRIDS:
            coarse, _ = margins_at(gait, impact, grid)
            err = {k: coarse[k] - fine[k] for k in MARGIN_KEYS if np.isfinite(coarse[k])}
            row["error"][grid] = err
            for k, v in err.items():
                worst[grid][k] = max(worst[grid][k], abs(v))
        rows.append(row)
        print(gait.name, impact, {k: f"{v:.2e}" for k, v in row["error"][48].items()})
    print("largest |grid − fine| over the gaits:")
    print(f"{'margin':<16}" + "".join(f"{'grid ' + str(g):>12}" for g in GRIDS))
    for k in MARGIN_KEYS:
        print(f"{k:<16}" + "".join(f"{worst[g][k]:>12.2e}" for g in GRIDS))
    if args.out:
        Path(args.out).write_text(
            json.dumps({"fine": args.fine, "rows": rows, "worst": worst, "machine": machine_info()}, indent=1)
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
