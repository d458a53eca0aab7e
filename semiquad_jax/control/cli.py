"""Sub-commands ``semiquad control`` and ``semiquad closedloop`` (registered by semiquad_jax.cli).

``control GAIT.json --out CTRL``: polish θ̇0 of the gait to the fixed point of the reduced return
map, linearise the orbit transversally, compute the open-loop multipliers, the periodic Riccati
reference, the SDP gain (plus one polishing sweep), a constant gain and the pointwise LQR, check
each gain's closed-loop spectral radius and write CTRL/controller.json (everything needed to rebuild
the transverse model and the TransverseFeedback laws) and CTRL/summary.txt.

``closedloop GAIT.json --controller CTRL``: run the full model under one of those laws (or the
constraint PD / open loop) from the nominal start plus errors, optionally over a bump in the floor.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

__all__ = [
    "register",
    "polish_periodic",
    "build_controller",
    "load_controller",
    "cmd_control",
    "cmd_closedloop",
    "parse_errors",
    "LAWS",
]

FORMAT = "semiquad_jax.controller/1"
LAWS = ("sdp", "sdp_polished", "reference", "lqr", "constant", "pd", "open")
# B-spline grading of the SDP by impact mode (benchmarks/sdp_basis_sweep.py): raw SDP spectral
# radius against the reference's with 12 functions, 21 LMI times — thesis gait 2_velocity_small:
# graded 3 → |Δρ| 6e-4, uniform 9.9e-3; rigid bundled gait: graded 3 → 0.10, uniform 8.2e-3;
# rigid demo gait: graded 3 → 0.20, uniform 4.2e-3.
DEFAULT_GRADING = {"thesis": 3.0, "rigid": 0.0}
GAIN_LAWS = ("sdp", "sdp_polished", "reference", "lqr", "constant")
_TM_FIELDS = (
    "t",
    "theta",
    "thetadot",
    "y_slope",
    "a",
    "b",
    "duration",
    "theta_start",
    "thetadot_start",
    "points",
    "theta_a",
    "theta_b",
    "jumps",
    "transitions",
)


def _cli_error():
    """semiquad_jax.cli.CliError (that of __main__ when run as ``python -m semiquad_jax.cli``)."""
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    if spec is not None and spec.name == "semiquad_jax.cli" and hasattr(main, "CliError"):
        return main.CliError
    from ..cli import CliError

    return CliError


def polish_periodic(gait, params, config, iterations: int = 10, tol: float = 1e-12):
    """θ̇0 moved to the fixed point of the reduced return map θ̇0 ↦ θ̇(end of cycle) by secant
    iteration; returns (gait, |residual|)."""
    import jax.numpy as jnp

    from ..hybrid import simulate_reduced

    def residual(v):
        sol = simulate_reduced(dataclasses.replace(gait, thetadot0=jnp.asarray(v)), params, config)
        if int(sol.status) != 0:
            return np.nan
        return float(sol.thetadot_final) - v

    a, b = float(gait.thetadot0), float(gait.thetadot0) + 1e-3
    fa, fb = residual(a), residual(b)
    if not (np.isfinite(fa) and np.isfinite(fb)):
        raise _cli_error()(f"gait {gait.name!r}: the nominal reduced cycle fails near θ̇0 = {a:.6g} rad/s")
    for _ in range(iterations):
        if abs(fb) < tol or fb == fa:
            break
        a, b, fa = b, b - fb * (b - a) / (fb - fa), fb
        fb = residual(b)
        if not np.isfinite(fb):
            raise _cli_error()(f"gait {gait.name!r}: polishing θ̇0 left the region where the cycle completes")
    if abs(fa) < abs(fb) and np.isfinite(fa):  # keep the better of the last two
        b, fb = a, fa
    return dataclasses.replace(gait, thetadot0=jnp.asarray(b)), abs(fb)


def _rho(params, tm, gain):
    from . import transverse as tr

    return tr.spectral_radius(tr.closed_loop_monodromy(params, tm, gain))


def build_controller(
    gait,
    impact: str = "thesis",
    samples: int = 41,
    sdp_degree: int = 4,
    sdp_samples: int | None = None,
    log=None,
    sdp_basis: str = "bspline",
    sdp_functions: int = 12,
    sdp_grading: float | None = None,
    dense_factor: int = 10,
    polish_sweeps: int = 2,
    weights=None,
):
    """Everything `semiquad control` computes: (JSON-able summary, controller data, model, solution, gains).

    Arguments:
        gait, impact: the gait and the impact mode ("rigid" or "thesis").
        samples: samples per phase of the transverse model (and of the gain schedules).
        sdp_basis: "bspline" (default: `sdp_functions` cubic B-splines per phase, knots and
            `sdp_samples` LMI times graded towards the phase ends with tanh stretching `sdp_grading`
            (default by impact mode, `DEFAULT_GRADING`: 3 in thesis mode, whose H has boundary
            layers at the phase ends, 0 = uniform in rigid mode, where H grows inside phases 2 and 4),
            H ⪰ 0 on the coefficients) or "legendre" (degree `sdp_degree`, LMIs at `sdp_samples` of
            the model's samples, H ⪰ 0 there: the thesis's SDP).  On 2_velocity_small (thesis impact)
            the raw B-spline gain's spectral radius is 0.0086 against the reference's 0.0092; the
            Legendre one's 0.134.
        dense_factor: the residual and LMI checks run on a grid this many times denser than the
            SDP's LMI sample times.
        polish_sweeps: backward Riccati sweeps (with the jump updates) from the SDP's H at the
            cycle end, giving the "sdp_polished" gain.  On the bundled rigid gait one sweep leaves
            the spectral radius 4e-3 above the reference's, two 1e-5.
        weights: the quadratic weights Q, R, Q_J of the transverse problem (riccati.Weights; default
            its defaults: q_I 10, q_y 100, q_ẏ 1, R 0.01 I).  Every gain is computed with them.
        log: callable for progress lines.

    Raises:
        CliError: when the orbit cannot be polished, or the Riccati sweep or every SDP attempt fails.
    """
    import jax.numpy as jnp

    from ..hybrid import SimConfig, simulate_reduced
    from ..params import RobotParams
    from . import riccati as ric
    from . import sdp
    from . import transverse as tr

    log = log or (lambda msg: None)
    w = ric.Weights() if weights is None else weights
    params = RobotParams()
    config = SimConfig.for_impact(impact, grid=0)
    theta_dot_input = float(gait.thetadot0)
    t0 = time.perf_counter()
    gait, res_abs = polish_periodic(gait, params, config)
    log(f"θ̇0 polished {theta_dot_input:.8f} → {float(gait.thetadot0):.10f} rad/s (|residual| {res_abs:.2e})")
    sol = simulate_reduced(gait, params, config)
    if int(sol.status) != 0:
        raise _cli_error()(f"gait {gait.name!r}: the polished reduced cycle fails (status {int(sol.status)})")
    t_polish = time.perf_counter() - t0
    t0 = time.perf_counter()
    tm = tr.linearise_orbit(sol, params, config, samples=samples)
    mono = tr.monodromy(tm.jumps, tm.transitions)
    t_lin = time.perf_counter() - t0
    log(f"linearised ({samples} samples/phase) in {t_lin:.1f} s")
    ph = sol.phases
    t0 = time.perf_counter()
    try:
        reference = ric.periodic_riccati(params, tm, ph.theta_end, ph.thetadot_end, weights=w)
    except ValueError as err:  # names the sweep and phase, e.g. the solver's step limit
        raise _cli_error()(f"gait {gait.name!r}: {err}") from None
    t_ref = time.perf_counter() - t0
    log(f"periodic Riccati: {reference.sweeps} sweeps, residual {reference.residual:.2e}, {t_ref:.1f} s")
    if sdp_basis not in ("bspline", "legendre"):
        raise _cli_error()(f"SDP basis must be 'bspline' or 'legendre', got {sdp_basis!r}")
    sdp_grading = DEFAULT_GRADING[impact] if sdp_grading is None else float(sdp_grading)
    spline = sdp_basis == "bspline"
    sdp_samples = 21 if sdp_samples is None else int(sdp_samples)
    # Clarabel occasionally fails on a degenerate problem; a richer or a leaner basis then helps.
    size = sdp_functions if spline else sdp_degree
    attempts = [
        (size, sdp_samples),
        (size + (2 if spline else 1), sdp_samples + 10),
        (max(6 if spline else 2, size - (2 if spline else 1)), sdp_samples),
    ]
    failures = []
    for size, sdp_samples in attempts:
        try:
            if spline:
                # A, B once on the check grid; the LMI times are every dense_factor-th point of it.
                times = np.asarray(tm.duration)[:, None] * sdp.graded_times(sdp_samples, sdp_grading)[None]
                dense_ab = ric.sample_linearisation(params, tm, ric.dense_times(times, dense_factor))
                # Direct Clarabel: through cvxpy this basis ends in an inexact status that cvxpy
                # rejects (solve_sdp's `backend`); the Legendre basis goes through cvxpy.
                res = sdp.solve_sdp(
                    tm,
                    basis=sdp.spline_basis(size, 3, sdp_grading),
                    positive="coefficients",
                    lmi_samples=(times, *(v[:, ::dense_factor] for v in dense_ab)),
                    backend="clarabel",
                    weights=w,
                )
            else:
                dense_ab = None
                res = sdp.solve_sdp(tm, degree=size, samples=sdp_samples, weights=w)
            break
        except Exception as err:  # noqa: BLE001 - a solver failure is reported, then retried
            failures.append(f"{'functions' if spline else 'degree'} {size}, {sdp_samples} samples: {err}")
            log(f"SDP failed ({failures[-1]}); retrying")
    else:
        raise _cli_error()("SDP solve failed: " + "; ".join(failures)) from None
    sdp_degree = res.basis.degree
    log(f"SDP: {res.unknowns} unknowns, {res.cones} PSD cones, {res.status}, solve {res.solve_time:.1f} s")
    t0 = time.perf_counter()
    check = sdp.dense_check(
        params,
        tm,
        ph.theta_end,
        ph.thetadot_end,
        reference,
        res,
        factor=dense_factor,
        weights=w,
        linearisation=dense_ab,
    )
    t_dense = time.perf_counter() - t0
    log(f"dense check ({check.times.shape[1]} points/phase) in {t_dense:.1f} s")
    t0 = time.perf_counter()
    if int(polish_sweeps) < 1:
        raise _cli_error()(f"--polish-sweeps must be >= 1, got {polish_sweeps}")
    try:
        polished = ric.periodic_riccati(
            params,
            tm,
            ph.theta_end,
            ph.thetadot_end,
            h_start=jnp.asarray(res.h[0, 0]),
            max_sweeps=int(polish_sweeps),
            weights=w,
        )
    except ValueError as err:
        raise _cli_error()(f"gait {gait.name!r}: polishing the SDP gain: {err}") from None
    t_pol = time.perf_counter() - t0
    t0 = time.perf_counter()
    constant, constant_info = ric.place_constant_gain(tm)
    t_const = time.perf_counter() - t0
    t0 = time.perf_counter()
    lqr = ric.pointwise_lqr(tm, w)
    t_lqr = time.perf_counter() - t0
    gains = {
        "sdp": np.asarray(res.gain),
        "sdp_polished": np.asarray(polished.gain),
        "reference": np.asarray(reference.gain),
        "lqr": np.asarray(lqr),
        "constant": np.asarray(constant),
    }
    rho = {name: _rho(params, tm, g) for name, g in gains.items()}
    rho_open = tr.spectral_radius(mono)
    mults = tr.multipliers(mono)
    summary = {
        "id": gait.name,
        "impact": impact,
        "thetadot0_input": theta_dot_input,
        "thetadot0": float(gait.thetadot0),
        "periodicity_residual_thetadot": res_abs,
        "samples_per_phase": samples,
        "multipliers_open_loop": [[float(m.real), float(m.imag)] for m in mults],
        "multipliers_open_loop_abs": [float(abs(m)) for m in mults],
        "spectral_radius_open_loop": rho_open,
        "spectral_radius_reference": rho["reference"],
        "spectral_radius_sdp": rho["sdp"],
        "spectral_radius_sdp_polished": rho["sdp_polished"],
        "spectral_radius_lqr": rho["lqr"],
        "spectral_radius_constant": rho["constant"],
        "constant_gain_placement": constant_info,
        "closed_loop_multipliers_abs": {
            name: [float(abs(m)) for m in tr.multipliers(tr.closed_loop_monodromy(params, tm, g))]
            for name, g in gains.items()
        },
        "riccati_sweeps": reference.sweeps,
        "riccati_residual": reference.residual,
        "sdp_polished_residual": polished.residual,
        "sdp_polish_sweeps": int(polish_sweeps),
        "sdp_status": res.status,
        "sdp_objective": float(res.objective),
        "sdp_variables": int(res.unknowns),
        "sdp_cones": int(res.cones),
        "sdp_iterations": int(res.iterations),
        "sdp_basis": res.basis.kind,
        "sdp_basis_functions": int(res.basis.size),
        "sdp_grading": float(sdp_grading) if spline else 0.0,
        "sdp_degree": sdp_degree,
        "sdp_lmi_samples": sdp_samples,
        "sdp_failed_attempts": failures,
        "sdp_build_seconds": float(res.build_time),
        "sdp_solve_seconds": float(res.solve_time),
        **_dense_summary(check, dense_factor),
        "seconds": {
            "polish": t_polish,
            "linearise": t_lin,
            "reference": t_ref,
            "sdp_build": float(res.build_time),
            "sdp_solve": float(res.solve_time),
            "sdp_polish_sweep": t_pol,
            "constant": t_const,
            "lqr": t_lqr,
            "dense_check": t_dense,
        },
    }
    data = {
        "format": FORMAT,
        "id": gait.name,
        "impact": impact,
        "thetadot0": float(gait.thetadot0),
        "gait": gait.to_dict(),
        "weights": {
            "q": np.asarray(w.q).tolist(),
            "r": np.asarray(w.r).tolist(),
            "q_jump": np.asarray(w.q_jump).tolist(),
        },
        "transverse_model": {f: np.asarray(getattr(tm, f)).tolist() for f in _TM_FIELDS},
        "gains": {name: g.tolist() for name, g in gains.items()},
        "sdp": {
            "coefficients": np.asarray(res.coefficients).tolist(),
            "degree": sdp_degree,
            "basis": res.basis.kind,
            "knots": list(res.basis.knots),
            "sample_times": np.asarray(res.sample_times).tolist(),
        },
        "h": {
            "reference": np.asarray(reference.h).tolist(),
            "sdp": np.asarray(res.h).tolist(),
            "sdp_polished": np.asarray(polished.h).tolist(),
        },
        "summary": summary,
    }
    return summary, data, tm, sol, gains


RESIDUAL_NORMALISATION = (
    "|F|_F / (|dH/dt|_F + |A'H + HA|_F + |HBR^-1B'H|_F + |Q|_F), F = dH/dt + A'H + HA - HBR^-1B'H + Q"
)
LMI_VIOLATION_TOL = 1e-6


def _dense_summary(check, factor: int) -> dict:
    """The JSON keys of a sdp.DenseCheck: maxima of the residuals, minima of the LMI eigenvalues
    (overall and per phase), and the fraction of grid points where an LMI is violated by more than
    LMI_VIOLATION_TOL relative to its norm."""

    def per_phase(v, fn):
        return [float(fn(row)) for row in v]

    return {
        "dense_grid_factor": int(factor),
        "dense_grid_points_per_phase": int(check.times.shape[1]),
        "riccati_residual_normalisation": RESIDUAL_NORMALISATION,
        "riccati_residual_reference_dense": float(np.max(check.residual_reference)),
        "riccati_residual_reference_dense_median": float(np.median(check.residual_reference)),
        "riccati_residual_reference_dense_per_phase": per_phase(check.residual_reference, np.max),
        "riccati_residual_sdp_dense": float(np.max(check.residual_sdp)),
        "riccati_residual_sdp_dense_median": float(np.median(check.residual_sdp)),
        "riccati_residual_sdp_dense_per_phase": per_phase(check.residual_sdp, np.max),
        "lmi_min_eigenvalue_dense": float(np.min(check.lmi_min_eigenvalue)),
        "lmi_min_eigenvalue_dense_per_phase": per_phase(check.lmi_min_eigenvalue, np.min),
        "lmi_min_eigenvalue_dense_relative": float(np.min(check.lmi_min_eigenvalue_relative)),
        "lmi_violated_fraction_dense": float(np.mean(check.lmi_min_eigenvalue_relative < -LMI_VIOLATION_TOL)),
        "lmi_min_eigenvalue_samples": float(np.min(check.lmi_min_eigenvalue_samples)),
        "lmi_min_eigenvalue_samples_relative": float(np.min(check.lmi_min_eigenvalue_samples_relative)),
        "jump_lmi_min_eigenvalue": [float(v) for v in check.jump_lmi_min_eigenvalue],
    }


def _basis_text(s: dict) -> str:
    if s.get("sdp_basis", "legendre") == "legendre":
        return f"Legendre degree {s['sdp_degree']}"
    return f"{s['sdp_basis_functions']} cubic B-splines/phase, grading {s['sdp_grading']:g}"


def _summary_text(s: dict) -> str:
    lines = [
        f"controller for gait {s['id']} ({s['impact']} impact)",
        f"  θ̇0 {s['thetadot0_input']:.8f} → {s['thetadot0']:.10f} rad/s (periodicity residual "
        f"{s['periodicity_residual_thetadot']:.2e})",
        "  open-loop |multipliers|: " + ", ".join(f"{m:.4g}" for m in s["multipliers_open_loop_abs"]),
        "  closed-loop spectral radius:",
    ]
    for name, key in (
        ("open loop", "open_loop"),
        ("reference (periodic Riccati)", "reference"),
        ("SDP", "sdp"),
        (f"SDP + {s.get('sdp_polish_sweeps', 1)} polishing sweep(s)", "sdp_polished"),
        ("pointwise LQR", "lqr"),
        ("constant gain", "constant"),
    ):
        lines.append(f"    {name:<30} {s['spectral_radius_' + key]:.6g}")
    placement = s.get("constant_gain_placement")
    if placement:
        lines.append(
            "  constant gain (a comparison only): poles of A(0) + B(0)K placed at −6…−10 to "
            f"{placement['max_pole_error']:.1e}"
            + (
                ""
                if placement["converged"]
                else " (scipy's place_poles stopped its robustness iteration early: the poles are placed, "
                "the eigenvectors are less well conditioned than it aims for)"
            )
        )
    sec = s["seconds"]
    lines += [
        f"  Riccati: {s['riccati_sweeps']} sweeps, residual {s['riccati_residual']:.2e}, {sec['reference']:.1f} s",
        f"  SDP: {s['sdp_variables']} variables, {s['sdp_cones']} PSD cones ({_basis_text(s)}, "
        f"{s['sdp_lmi_samples']} LMI samples/phase), {s['sdp_status']}, build {s['sdp_build_seconds']:.1f} s, "
        f"solve {s['sdp_solve_seconds']:.1f} s; polish sweep residual {s['sdp_polished_residual']:.2e} "
        f"({sec['sdp_polish_sweep']:.1f} s)",
        f"  linearisation {sec['linearise']:.1f} s, pointwise LQR {sec['lqr']:.2f} s, constant {sec['constant']:.3f} s",
    ]
    if "riccati_residual_reference_dense" in s:
        lines += [
            f"  dense check ({s['dense_grid_factor']}x the SDP's LMI samples, {s['dense_grid_points_per_phase']} points/phase, "
            f"{sec.get('dense_check', 0.0):.1f} s):",
            f"    Riccati residual, max (median): reference {s['riccati_residual_reference_dense']:.2e} "
            f"({s['riccati_residual_reference_dense_median']:.1e}), SDP {s['riccati_residual_sdp_dense']:.2e} "
            f"({s['riccati_residual_sdp_dense_median']:.1e})",
            f"      normalised as {s['riccati_residual_normalisation']}",
            f"    SDP LMI min eigenvalue: at the samples {s['lmi_min_eigenvalue_samples']:.3g} (relative "
            f"{s['lmi_min_eigenvalue_samples_relative']:.1e}), dense {s['lmi_min_eigenvalue_dense']:.3g} (relative "
            f"{s['lmi_min_eigenvalue_dense_relative']:.1e}; violated at {100 * s['lmi_violated_fraction_dense']:.0f}% "
            "of points)",
            "    jump LMI min eigenvalues: " + ", ".join(f"{v:.3g}" for v in s["jump_lmi_min_eigenvalue"]),
        ]
    return "\n".join(lines)


def cmd_control(args) -> int:
    from ..cli import _load

    gait = _load(args.file, args.id)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise _cli_error()(f"--out {out} exists and is not a directory")
    if args.samples < 4:
        raise _cli_error()(f"--samples must be >= 4, got {args.samples}")
    log = (lambda msg: None) if args.json else (lambda msg: print(msg, flush=True))
    if args.sdp_functions < 4:
        raise _cli_error()(f"--sdp-functions must be >= 4, got {args.sdp_functions}")
    if args.sdp_degree < 1:
        raise _cli_error()(f"--sdp-degree must be >= 1, got {args.sdp_degree}")
    if args.sdp_grading is not None and not (
        np.isfinite(args.sdp_grading) and 0.0 <= args.sdp_grading <= 6.0
    ):
        raise _cli_error()(f"--sdp-grading must be in [0, 6], got {args.sdp_grading}")
    if args.sdp_samples is not None:
        low, high = (
            (args.sdp_functions, 1000) if args.sdp_basis == "bspline" else (args.sdp_degree + 1, args.samples)
        )
        if not low <= args.sdp_samples <= high:
            raise _cli_error()(
                f"--sdp-samples must be in [{low}, {high}] for the {args.sdp_basis} basis, "
                f"got {args.sdp_samples}"
            )
    weights = None if args.weights is None else parse_weights(args.weights)
    summary, data, *_ = build_controller(
        gait,
        args.impact,
        samples=args.samples,
        log=log,
        sdp_basis=args.sdp_basis,
        sdp_functions=args.sdp_functions,
        sdp_degree=args.sdp_degree,
        sdp_samples=args.sdp_samples,
        sdp_grading=args.sdp_grading,
        polish_sweeps=args.polish_sweeps,
        weights=weights,
    )
    out.mkdir(parents=True, exist_ok=True)
    (out / "controller.json").write_text(json.dumps(data))
    text = _summary_text(summary)
    (out / "summary.txt").write_text(text + "\n")
    summary["controller"] = str(out / "controller.json")
    if args.json:
        print(json.dumps(summary))
    else:
        print(text)
        print(f"wrote {out / 'controller.json'} and {out / 'summary.txt'}")
    return 0


def parse_weights(values):
    """riccati.Weights from (q_I, q_y, q_ẏ, r), each finite and > 0 (CliError otherwise)."""
    from .riccati import Weights

    names = ("Q_I", "Q_Y", "Q_YDOT", "R")
    for name, v in zip(names, values, strict=True):
        if not (np.isfinite(v) and v > 0):
            raise _cli_error()(f"--weights {name} must be finite and > 0, got {v}")
    q_i, q_y, q_ydot, r = (float(v) for v in values)
    return Weights(q=np.diag([q_i] + [q_y] * 4 + [q_ydot] * 4), r=r * np.eye(4))  # Q_J: the default 0


def load_controller(path):
    """(data dict, TransverseModel, gains {name: (4, N, 4, 9)}) from a CTRL directory or controller.json."""
    import jax.numpy as jnp

    from .transverse import TransverseModel

    path = Path(path)
    if path.is_dir():
        path = path / "controller.json"
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise _cli_error()(f"cannot read controller {path}: {err}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise _cli_error()(f"{path} is not a controller file ({FORMAT})")
    tm = TransverseModel(**{f: jnp.asarray(data["transverse_model"][f], dtype=float) for f in _TM_FIELDS})
    gains = {name: np.asarray(g, dtype=float) for name, g in data["gains"].items()}
    return data, tm, gains


def parse_errors(items) -> dict:
    """{name: value} from NAME=VALUE strings; CliError on unknown names or malformed values."""
    from ..full import ERROR_NAMES

    errors = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep:
            raise _cli_error()(f"--error {item!r}: expected NAME=VALUE")
        if name not in ERROR_NAMES:
            raise _cli_error()(f"--error {item!r}: unknown name {name!r}; allowed: {', '.join(ERROR_NAMES)}")
        try:
            v = float(value)
        except ValueError:
            raise _cli_error()(f"--error {item!r}: {value!r} is not a number") from None
        if not np.isfinite(v):
            raise _cli_error()(f"--error {item!r}: the value must be finite")
        errors[name] = errors.get(name, 0.0) + v
    return errors


def make_law(name: str, tm, gains):
    from .. import full
    from .closed_loop import feedback_law

    if name == "pd":
        return full.ConstraintPD()
    if name == "open":
        return full.NominalTorque()
    if name not in gains:
        raise _cli_error()(f"the controller has no {name!r} gain")
    return feedback_law(tm, gains[name])


def closedloop_run(
    gait, data, tm, gains, law_name="sdp", errors=None, floor_dh=None, cycles=3, lift_off_contact=True
):
    """One full-model run (saturated at params.torque_limit); the dict of closed_loop.run_cycles."""
    import jax.numpy as jnp

    from .. import full
    from ..hybrid import SimConfig, simulate_reduced
    from ..params import RobotParams
    from .closed_loop import run_cycles

    params = RobotParams()
    impact = data["impact"]
    gait = dataclasses.replace(gait, thetadot0=jnp.asarray(float(data["thetadot0"])))
    sol = simulate_reduced(gait, params, SimConfig.for_impact(impact, grid=0))
    if int(sol.status) != 0:
        raise _cli_error()(f"gait {gait.name!r}: the nominal reduced cycle fails (status {int(sol.status)})")
    if not np.allclose(np.asarray(sol.phases.duration), np.asarray(tm.duration), rtol=1e-6, atol=1e-9):
        raise _cli_error()(
            "the gait does not match the controller (phase durations differ); "
            "was the controller computed for this gait and impact mode?"
        )
    floor = None if floor_dh is None else full.bump_floor(float(floor_dh), cycles)
    law = make_law(law_name, tm, gains)
    config = SimConfig.for_impact(impact, grid=8)
    return run_cycles(
        sol,
        tm,
        law,
        params,
        config,
        errors or {},
        cycles=cycles,
        floor=floor,
        saturate=True,
        lift_off_contact=lift_off_contact,
    )


def cmd_closedloop(args) -> int:
    from ..cli import _load
    from ..hybrid import Status

    if args.cycles < 1:
        raise _cli_error()(f"--cycles must be >= 1, got {args.cycles}")
    errors = parse_errors(args.error)
    if args.floor is not None and not (np.isfinite(args.floor) and abs(args.floor) < 0.5):
        raise _cli_error()(f"--floor must be a finite height below 0.5 m in magnitude, got {args.floor}")
    data, tm, gains = load_controller(args.controller)
    if args.impact is not None and args.impact != data["impact"]:
        raise _cli_error()(
            f"--impact {args.impact} differs from the controller's impact mode {data['impact']}"
        )
    gait = _load(args.file, args.id if args.id is not None else data["id"])
    t0 = time.perf_counter()
    r = closedloop_run(
        gait, data, tm, gains, args.law, errors, args.floor, args.cycles, args.lift_off_contact
    )
    out = {
        "id": gait.name,
        "impact": data["impact"],
        "law": args.law,
        "errors": errors,
        "floor": args.floor,
        "cycles": args.cycles,
        "survived": r["survived"],
        "cycles_completed": r["cycles_completed"],
        "initial_transverse_error": r["initial_error"],
        "final_transverse_error": r["final_error"] if np.isfinite(r["final_error"]) else None,
        "max_abs_torque": r["max_abs_torque"],
        "status": Status(r["status"]).name.lower(),
        "failed_phase": r["failed_phase"] or None,
        "initial_swing_foot_vy": r["initial_swing_foot_vy"],
        "lift_off_contact": bool(args.lift_off_contact),
        "max_contact_impulse": r["max_contact_impulse"],
        "contacts": r["contacts"],
        "seconds": time.perf_counter() - t0,
    }
    if args.json:
        print(json.dumps(out))
    else:
        err = ", ".join(f"{k}={v:+g}" for k, v in errors.items()) or "none"
        fin = "—" if out["final_transverse_error"] is None else f"{out['final_transverse_error']:.4g}"
        print(
            f"gait {gait.name} ({data['impact']} impact), law {args.law}, errors {err}"
            + (f", floor bump {args.floor:+g} m" if args.floor is not None else "")
        )
        print(
            f"  {'survived' if out['survived'] else 'FELL'}: {out['cycles_completed']}/{args.cycles} cycles"
            + ("" if out["survived"] else f" (status {out['status']}, phase {out['failed_phase']})")
        )
        print(
            f"  ‖x⊥‖ initial {out['initial_transverse_error']:.4g}, final {fin}; "
            f"max |τ| {out['max_abs_torque']:.2f} N m (saturation 40 N m)"
        )
        if out["initial_swing_foot_vy"] < 0 and not args.lift_off_contact:
            print(
                f"  note: the lifting foot starts moving down ({1000 * out['initial_swing_foot_vy']:.1f} mm/s); "
                "the law has to reverse that at once (the model has no double-support phase; "
                "without --no-lift-off-contact the floor stops it)"
            )
        if args.lift_off_contact:
            from ..summary import contact_line

            print("  " + contact_line(out["contacts"]))
    return 0


def register(sub) -> None:
    p = sub.add_parser("control", help="transverse linearisation and orbital-stabilising gains for a gait")
    p.add_argument("file", help="gait JSON (our format or the thesis format)")
    p.add_argument(
        "--out", required=True, help="controller directory to write (controller.json, summary.txt)"
    )
    p.add_argument("--id", default=None, help="gait id inside the file (default: the first)")
    p.add_argument(
        "--impact", choices=("rigid", "thesis"), default="rigid", help="impact model (default rigid)"
    )
    p.add_argument("--samples", type=int, default=41, help="samples per phase of the transverse model")
    p.add_argument(
        "--sdp-basis",
        choices=("bspline", "legendre"),
        default="bspline",
        help="basis of H per phase in the SDP (default bspline; legendre is the thesis's)",
    )
    p.add_argument("--sdp-functions", type=int, default=12, help="B-splines per phase (default 12)")
    p.add_argument("--sdp-degree", type=int, default=4, help="Legendre degree (default 4)")
    p.add_argument(
        "--sdp-samples",
        type=int,
        default=None,
        help="LMI sample times per phase (default 21; graded for bspline)",
    )
    p.add_argument(
        "--sdp-grading",
        type=float,
        default=None,
        help="tanh stretching of the B-spline knots and LMI times towards the phase ends "
        "(default 3 in thesis mode, 0 = uniform in rigid mode)",
    )
    p.add_argument(
        "--polish-sweeps",
        type=int,
        default=2,
        help="Riccati sweeps from the SDP solution for the polished gain (default 2)",
    )
    p.add_argument(
        "--weights",
        type=float,
        nargs=4,
        default=None,
        metavar=("Q_I", "Q_Y", "Q_YDOT", "R"),
        help="weights of the transverse cost: Q = diag(q_I, q_y I4, q_ydot I4), R = r I4 "
        "(default 10 100 1 0.01); the constraint loop alone then behaves like kp = sqrt(q_y/r), "
        "kd = sqrt(q_ydot/r + 2 kp)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_control)

    p = sub.add_parser(
        "closedloop", help="full-model run of a gait under a controller from `semiquad control`"
    )
    p.add_argument("file", help="gait JSON")
    p.add_argument("--controller", required=True, help="controller directory (or its controller.json)")
    p.add_argument("--id", default=None, help="gait id (default: the controller's)")
    p.add_argument(
        "--impact",
        choices=("rigid", "thesis"),
        default=None,
        help="impact model (default and only allowed value: the controller's)",
    )
    p.add_argument("--law", choices=LAWS, default="sdp", help="torque law (default sdp)")
    p.add_argument(
        "--error",
        action="append",
        metavar="NAME=VALUE",
        help="initial-state error, NAME in theta, q2..q5, thetadot, dq2..dq5 (repeatable)",
    )
    p.add_argument(
        "--floor", type=float, default=None, metavar="DH", help="bump of height DH [m] at the first landing"
    )
    from ..cli import add_lift_off_flags

    add_lift_off_flags(p)
    p.add_argument("--cycles", type=int, required=True, help="number of cycles")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_closedloop)
