"""Raw and polished SDP gains over the B-spline basis (functions M, LMI times N, grading) on one gait.

    python benchmarks/sdp_basis_sweep.py --gait semiquad_jax/data/rigid_medium_deg3.json \
        --configs 12:21:3 24:41:3 12:21:1.5 12:21:0 --out benchmarks/results/sdp_basis_sweep_bundled.json

For each configuration: the SDP (sdp.solve_sdp, cubic B-splines graded towards the phase ends with
tanh stretching `grading`, H ⪰ 0 on the coefficients, direct Clarabel, as ``semiquad control``)
and the closed-loop spectral radius of its raw gain, then of the gain after 1, 2 and 3 backward
Riccati sweeps started from the SDP's H at the cycle end, against the periodic Riccati reference.
The orbit is polished to its fixed point and linearised with 41 samples per phase first
(`sdp_vs_sweep.orbit`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from sdp_vs_sweep import orbit, rho  # noqa: E402  (same folder)

from semiquad_jax.control import riccati as ric  # noqa: E402  (enables float64)
from semiquad_jax.control import sdp  # noqa: E402
from semiquad_jax.gait import atomic_write_text, load_gait  # noqa: E402


def parse_config(text: str) -> tuple[int, int, float]:
    m, n, g = text.split(":")
    return int(m), int(n), float(g)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gait", required=True)
    ap.add_argument("--id", default=None, help="gait id inside the file (default: the first)")
    ap.add_argument("--impact", choices=("rigid", "thesis"), default="rigid")
    ap.add_argument("--configs", nargs="+", type=parse_config, required=True, metavar="M:N:GRADING")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    gait = load_gait(args.gait, args.id)
    params, tm, sol, _ = orbit(gait, args.impact)  # θ̇0 polished, linearised (41 samples/phase)
    ph = sol.phases
    ref = ric.periodic_riccati(params, tm, ph.theta_end, ph.thetadot_end)
    rho_ref = rho(params, tm, ref.gain)
    print(f"reference ρ {rho_ref:.6g} ({ref.sweeps} sweeps)", file=sys.stderr, flush=True)
    rows = []
    for m, n, grading in args.configs:
        t0 = time.perf_counter()
        times = np.asarray(tm.duration)[:, None] * sdp.graded_times(n, grading)[None]
        ab = ric.sample_linearisation(params, tm, times)
        try:
            res = sdp.solve_sdp(
                tm,
                basis=sdp.spline_basis(m, 3, grading),
                positive="coefficients",
                lmi_samples=(times, *ab),
                backend="clarabel",
            )
        except ValueError as err:  # a solver failure is a result too
            rows.append(dict(functions=m, samples=n, grading=grading, error=str(err)))
            print(json.dumps(rows[-1]), flush=True)
            continue
        polished = []
        for sweeps in (1, 2, 3):
            p = ric.periodic_riccati(
                params, tm, ph.theta_end, ph.thetadot_end, h_start=jnp.asarray(res.h[0, 0]), max_sweeps=sweeps
            )
            polished.append(rho(params, tm, p.gain))
        rows.append(
            dict(
                functions=m,
                samples=n,
                grading=grading,
                raw=rho(params, tm, res.gain),
                polished=polished,
                ref=rho_ref,
                solve_seconds=res.solve_time,
                seconds=time.perf_counter() - t0,
            )
        )
        print(json.dumps(rows[-1]), flush=True)
    out = Path(args.out)
    atomic_write_text(
        out,
        json.dumps(
            dict(
                gait=args.gait,
                id=gait.name,
                impact=args.impact,
                reference=rho_ref,
                rows=rows,
                command=" ".join(sys.argv),
            ),
            indent=1,
        )
        + "\n",
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
