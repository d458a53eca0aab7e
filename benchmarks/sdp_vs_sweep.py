"""SDP (Clarabel) against the periodic Riccati sweep, and the SDP's cost and accuracy over its size.

    python benchmarks/sdp_vs_sweep.py [--quick] --out benchmarks/results/sdp_vs_sweep.json

For each gait (the thesis's 2_velocity_small under the thesis impact, and a rigid-impact gait, by
default the bundled semiquad_jax/data/rigid_medium_deg3.json): θ̇0 polished to the fixed point, the
orbit linearised (41 samples/phase), then

* the reference, riccati.periodic_riccati (backward Dopri8 sweeps to periodicity 1e-8): the first
  call (with JAX compilation) and a second, warm call are timed apart;
* the SDP (sdp.solve_sdp) over a grid of (M basis functions per phase, N LMI times per phase):
  cubic B-splines with knots and LMI times graded towards the phase ends (tanh stretching 3, H ⪰ 0
  on the coefficients: what `semiquad control` uses by default), plus the thesis's Legendre basis
  (degree 4, N of the model's 41 samples) as baseline.  Per point: unknowns, PSD cones, Clarabel
  iterations and status, build and solve time, the raw gain's closed-loop spectral radius and its
  distance to the reference's, and on the grid 10× denser than the LMI times the SDP's maximum
  relative Riccati residual and its smallest LMI eigenvalue (relative to the LMI's norm).

Clarabel runs on the CPU (the 2 cores here, shared with other jobs: the load averages are recorded).
Writes the JSON and a Markdown table next to it (same name, .md).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from a checkout without an installed package
    sys.path.insert(0, str(ROOT))

import _machine  # noqa: E402  (same folder)
import clarabel  # noqa: E402
import jax  # noqa: E402

from semiquad_jax.control import riccati as ric  # noqa: E402  (enables float64)
from semiquad_jax.control import sdp  # noqa: E402
from semiquad_jax.control import transverse as tr  # noqa: E402
from semiquad_jax.control.controller import polish_periodic  # noqa: E402
from semiquad_jax.gait import THESIS_GAITS_FILE, load_gait  # noqa: E402
from semiquad_jax.hybrid import SimConfig, simulate_reduced  # noqa: E402
from semiquad_jax.params import RobotParams  # noqa: E402

RIGID_GAIT = ROOT / "semiquad_jax" / "data" / "rigid_medium_deg3.json"
FULL_GRID = [(m, n) for m in (8, 12, 16) for n in (21, 31, 41)]
QUICK_GRID = [(8, 21), (12, 21), (12, 31)]
GRADING = 3.0
FACTOR = 10
MODEL_SAMPLES = 41
_T0 = time.perf_counter()


def progress(message: str) -> None:
    print(f"[{time.perf_counter() - _T0:7.1f} s] {message}", file=sys.stderr, flush=True)


def machine_info() -> dict:
    return _machine.machine_info(clarabel=getattr(clarabel, "__version__", None))


def orbit(gait, impact: str):
    """(params, tm, sol) of the polished nominal cycle, and the seconds it took."""
    params = RobotParams()
    config = SimConfig.for_impact(impact, grid=0)
    t0 = time.perf_counter()
    gait, _ = polish_periodic(gait, params, config)
    sol = simulate_reduced(gait, params, config)
    if int(sol.status) != 0:
        raise RuntimeError(f"gait {gait.name!r}: the polished cycle fails (status {int(sol.status)})")
    tm = tr.linearise_orbit(sol, params, config, samples=MODEL_SAMPLES)
    jax.block_until_ready(tm.a)
    return params, tm, sol, time.perf_counter() - t0


def rho(params, tm, gain) -> float:
    return tr.spectral_radius(tr.closed_loop_monodromy(params, tm, gain))


def sweep_timing(params, tm, sol) -> tuple[ric.RiccatiSolution, dict]:
    ph = sol.phases
    t0 = time.perf_counter()
    ref = ric.periodic_riccati(params, tm, ph.theta_end, ph.thetadot_end)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    ref = ric.periodic_riccati(params, tm, ph.theta_end, ph.thetadot_end)
    warm = time.perf_counter() - t0
    return ref, {
        "seconds_first_call": first,
        "seconds_warm": warm,
        "sweeps": ref.sweeps,
        "periodicity_residual": ref.residual,
        "spectral_radius": rho(params, tm, ref.gain),
    }


def grid_point(params, tm, sol, ref, rho_ref, basis, times, dense_ab, legendre_samples=None) -> dict:
    """One SDP solve and its checks; the dict of the table row."""
    if legendre_samples is None:
        res = sdp.solve_sdp(
            tm,
            basis=basis,
            positive="coefficients",
            lmi_samples=(times, *(v[:, ::FACTOR] for v in dense_ab)),
            backend="clarabel",
        )
    else:
        res = sdp.solve_sdp(tm, basis=basis, samples=legendre_samples)
    r = rho(params, tm, res.gain)
    row = {
        "basis": basis.kind,
        "functions": basis.size,
        "lmi_samples": int(res.sample_times.shape[1]),
        "grading": GRADING if basis.kind == "bspline" else 0.0,
        "variables": res.unknowns,
        "psd_cones": res.cones,
        "status": res.status,
        "iterations": res.iterations,
        "build_seconds": res.build_time,
        "solve_seconds": res.solve_time,
        "spectral_radius": r,
        "abs_diff_to_reference": abs(r - rho_ref),
    }
    ph = sol.phases
    check = sdp.dense_check(
        params, tm, ph.theta_end, ph.thetadot_end, ref, res, FACTOR, linearisation=dense_ab
    )
    row.update(
        {
            "riccati_residual_sdp_dense_max": float(check.residual_sdp.max()),
            "riccati_residual_sdp_dense_median": float(np.median(check.residual_sdp)),
            "riccati_residual_reference_dense_max": float(check.residual_reference.max()),
            "lmi_min_eigenvalue_dense_relative": float(check.lmi_min_eigenvalue_relative.min()),
            "lmi_min_eigenvalue_samples_relative": float(check.lmi_min_eigenvalue_samples_relative.min()),
            "jump_lmi_min_eigenvalue": [float(v) for v in check.jump_lmi_min_eigenvalue],
        }
    )
    progress(
        f"  {basis.kind} M={row['functions']} N={row['lmi_samples']}: {row['variables']} unknowns, "
        f"{row['psd_cones']} cones, {res.status} in {res.iterations} it, solve {res.solve_time:.1f} s, "
        f"ρ {r:.4g} (ref {rho_ref:.4g})"
    )
    return row


def study(name: str, gait, impact: str, grid) -> dict:
    progress(f"{name}: polishing and linearising")
    params, tm, sol, t_setup = orbit(gait, impact)
    ref, sweep = sweep_timing(params, tm, sol)
    progress(
        f"{name}: Riccati sweep {sweep['sweeps']} sweeps, first call {sweep['seconds_first_call']:.1f} s, "
        f"warm {sweep['seconds_warm']:.1f} s, ρ {sweep['spectral_radius']:.4g}"
    )
    rows = []
    rows.append(
        grid_point(
            params,
            tm,
            sol,
            ref,
            sweep["spectral_radius"],
            sdp.legendre_basis(4),
            None,
            None,
            legendre_samples=21,
        )
    )
    by_n = {}
    for m, n in grid:
        if n not in by_n:
            times = np.asarray(tm.duration)[:, None] * sdp.graded_times(n, GRADING)[None]
            t0 = time.perf_counter()
            by_n[n] = (
                times,
                ric.sample_linearisation(params, tm, ric.dense_times(times, FACTOR)),
                time.perf_counter() - t0,
            )
        times, dense_ab, t_lin = by_n[n]
        try:
            row = grid_point(
                params,
                tm,
                sol,
                ref,
                sweep["spectral_radius"],
                sdp.spline_basis(m, 3, GRADING),
                times,
                dense_ab,
            )
        except ValueError as err:  # a solver failure is a result too
            row = {
                "basis": "bspline",
                "functions": m,
                "lmi_samples": n,
                "grading": GRADING,
                "error": str(err),
            }
            progress(f"  bspline M={m} N={n}: {err}")
        row["dense_linearisation_seconds"] = t_lin
        rows.append(row)
    return {
        "gait": gait.name,
        "impact": impact,
        "setup_seconds": t_setup,
        "durations": np.asarray(tm.duration).tolist(),
        "riccati_sweep": sweep,
        "sdp": rows,
    }


def _fmt(v, spec):
    return "–" if v is None else format(v, spec)


def markdown(result: dict) -> str:
    m = result["machine"]
    lines = [
        f"# SDP (Clarabel) vs periodic Riccati sweep{' (quick)' if result['quick'] else ''}",
        "",
        f"Machine: {m['platform']}, `os.cpu_count()` = {m['cpu_count']} ({m['cpu_usable']} usable), "
        f"Python {m['python']}, JAX {m['jax']} ({m['jax_backend']}), Clarabel {m['clarabel']}, scipy {m['scipy']}; "
        f"load average at start/end {m['load_average_at_start']} / {result['load_average_at_end']} "
        "(other jobs share the cores: times are indicative).",
        "",
        f"B-splines: cubic, knots and LMI times graded towards the phase ends (tanh stretching {GRADING:g}), "
        "H ⪰ 0 on the coefficients. Legendre: degree 4, LMIs at N of the model's 41 samples, H ⪰ 0 there "
        "(the previous default). `semiquad control` now uses B-splines M = 12, N = 21. "
        "Residual: max and median over the grid 10× denser than the LMI times of "
        "‖F‖_F/(‖Ḣ‖_F+‖AᵀH+HA‖_F+‖HBR⁻¹BᵀH‖_F+‖Q‖_F); LMI: min λ_min/‖L‖₂ there (negative: violated).",
        "",
    ]
    for g in result["gaits"]:
        s = g["riccati_sweep"]
        lines += [
            f"## {g['gait']} ({g['impact']} impact)",
            "",
            f"Riccati sweep (reference): {s['sweeps']} sweeps, first call {s['seconds_first_call']:.1f} s "
            f"(with JAX compilation), warm {s['seconds_warm']:.1f} s; spectral radius **{s['spectral_radius']:.4g}**. "
            f"Setup (polish + linearise) {g['setup_seconds']:.1f} s.",
            "",
            "| basis | M | N | unknowns | PSD cones | status | it | build [s] | solve [s] | solve / warm sweep "
            "| ρ raw SDP | abs(ρ − ρ_ref) | residual max (median), dense | LMI λ_min rel, dense |",
            "|---|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for r in g["sdp"]:
            if "error" in r:
                lines.append(
                    f"| {r['basis']} | {r['functions']} | {r['lmi_samples']} | | | failed: {r['error']} "
                    "| | | | | | | | |"
                )
                continue
            ok = "**" if r["abs_diff_to_reference"] < 1e-2 else ""
            lines.append(
                f"| {r['basis']} | {r['functions']} | {r['lmi_samples']} | {r['variables']} | {r['psd_cones']} | "
                f"{r['status']} | {r['iterations']} | {r['build_seconds']:.2f} | {r['solve_seconds']:.1f} | "
                f"{r['solve_seconds'] / s['seconds_warm']:.1f} | {r['spectral_radius']:.4g} | "
                f"{ok}{r['abs_diff_to_reference']:.3g}{ok} | {_fmt(r.get('riccati_residual_sdp_dense_max'), '.2e')} "
                f"({_fmt(r.get('riccati_residual_sdp_dense_median'), '.1e')}) | "
                f"{_fmt(r.get('lmi_min_eigenvalue_dense_relative'), '.2e')} |"
            )
        lines.append("")
    lines.append("Bold: within the issue's 1e-2 of the reference's spectral radius.")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help=f"grid {QUICK_GRID} instead of {FULL_GRID}")
    p.add_argument("--out", required=True, help="JSON output (the Markdown table goes next to it)")
    p.add_argument(
        "--thesis-gaits", default=str(THESIS_GAITS_FILE), help="thesis gait file (id 2_velocity_small)"
    )
    p.add_argument("--rigid-gait", default=str(RIGID_GAIT), help="rigid-impact gait file ('' to skip)")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    grid = QUICK_GRID if args.quick else FULL_GRID
    result = {
        "quick": args.quick,
        "machine": machine_info(),
        "grid": grid,
        "grading": GRADING,
        "dense_factor": FACTOR,
        "model_samples": MODEL_SAMPLES,
        "gaits": [],
    }
    cases = [("thesis", load_gait(args.thesis_gaits, "2_velocity_small"), "thesis")]
    if args.rigid_gait:
        cases.append(("rigid", load_gait(args.rigid_gait), "rigid"))
    for name, gait, impact in cases:
        try:
            result["gaits"].append(study(name, gait, impact, grid))
        except Exception as err:  # noqa: BLE001 - a gait that cannot be handled is reported, the rest runs
            progress(f"{name}: failed: {err}")
            result.setdefault("failed", []).append({"gait": gait.name, "impact": impact, "error": str(err)})
        result["load_average_at_end"] = _machine.load_average()
        out.write_text(json.dumps(result, indent=1))  # partial results survive a later failure
    out.with_suffix(".md").write_text(markdown(result))
    progress(f"wrote {out} and {out.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
