"""The orbitally stabilising controller of a gait, end to end (what ``semiquad control`` computes).

:func:`build_controller` runs the stages in order, each its own function:

1. :func:`nominal_orbit`: θ̇0 polished to the fixed point of the reduced return map
   (:func:`polish_periodic`), the reduced cycle simulated;
2. the transverse linearisation along it (:func:`.transverse.linearise_orbit`) and the open-loop
   monodromy;
3. the periodic Riccati reference (:func:`.riccati.periodic_riccati`);
4. :func:`solve_sdp_with_retries`: the SDP gain (B-spline or Legendre basis), a richer then a
   leaner basis tried where Clarabel fails;
5. the dense check of the reference and the SDP between the LMI samples (:func:`.sdp.dense_check`);
6. :func:`other_gains`: the SDP gain polished by backward Riccati sweeps, a constant gain placed at
   the cycle start (a comparison) and the pointwise LQR;
7. the JSON-able summary and the controller file's data (:func:`load_controller` reads it back).

Errors are :class:`ControllerError` (a ValueError) naming the gait and the stage; the CLI
(``control/cli.py``) turns them into its one-line errors.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
from pathlib import Path

import numpy as np

__all__ = [
    "ControllerError",
    "polish_periodic",
    "nominal_orbit",
    "solve_sdp_with_retries",
    "other_gains",
    "build_controller",
    "load_controller",
    "FORMAT",
    "LAWS",
    "GAIN_LAWS",
    "DEFAULT_GRADING",
    "DEFAULT_LAW_TOLERANCE",
    "choose_default_law",
    "default_stance_limits",
    "make_law",
    "resolve_law_name",
]

FORMAT = "semiquad_jax.controller/1"
LAWS = ("default", "sdp", "sdp_polished", "reference", "lqr", "constant", "pd", "open")
GAIN_LAWS = ("sdp", "sdp_polished", "reference", "lqr", "constant")
# The law a controller is used with when none is named (its "default_law"): the raw SDP gain where
# its closed loop's spectral radius is within this of the periodic Riccati reference's, else the
# polished SDP gain where that one is, else the reference itself (choose_default_law).
DEFAULT_LAW_TOLERANCE = 1e-2
# The contact-aware law's stance-foot limits by default (closed_loop.TransverseFeedback): the
# feedback keeps the friction ratio this far below the robot's μ and the normal force above
# STANCE_MIN_FORCE [N], where the nominal torques leave room for it.
STANCE_FRICTION_MARGIN = 0.1
STANCE_MIN_FORCE = 5.0
# B-spline grading of the SDP by impact mode (benchmarks/sdp_basis_sweep.py): raw SDP spectral
# radius against the reference's with 12 functions, 21 LMI times — thesis gait 2_velocity_small:
# graded 3 → |Δρ| 6e-4, uniform 9.9e-3; rigid bundled gait: graded 3 → 0.10, uniform 8.2e-3;
# rigid demo gait: graded 3 → 0.20, uniform 4.2e-3.
DEFAULT_GRADING = {"thesis": 3.0, "rigid": 0.0}
TM_FIELDS = (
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
RESIDUAL_NORMALISATION = (
    "|F|_F / (|dH/dt|_F + |A'H + HA|_F + |HBR^-1B'H|_F + |Q|_F), F = dH/dt + A'H + HA - HBR^-1B'H + Q"
)
LMI_VIOLATION_TOL = 1e-6


class ControllerError(ValueError):
    """A stage of the controller failed (the message names the gait and the stage)."""


class _StageClock:
    """Wall and process-CPU seconds of consecutive stages: :meth:`lap` ends the stage running
    since the previous lap (or the clock's start).  The CPU seconds count every thread of the
    process (the SDP solver's and XLA's), so on a busy machine they say what a stage costs where
    the wall seconds say how long it waited too."""

    def __init__(self):
        self.wall, self.cpu = {}, {}
        self._start = self._last = (time.perf_counter(), time.process_time())

    def lap(self, name: str) -> float:
        """End stage `name` (seconds added up if it runs more than once); returns its wall seconds."""
        now = (time.perf_counter(), time.process_time())
        wall, cpu = now[0] - self._last[0], now[1] - self._last[1]
        self.wall[name] = self.wall.get(name, 0.0) + wall
        self.cpu[name] = self.cpu.get(name, 0.0) + cpu
        self._last = now
        return wall

    def timings(self) -> dict:
        """{"wall_seconds": {stage: s, …, "total": s}, "cpu_seconds": {…}} (the controller file's
        `timings`)."""
        total = (time.perf_counter() - self._start[0], time.process_time() - self._start[1])
        return {
            "wall_seconds": {**self.wall, "total": total[0]},
            "cpu_seconds": {**self.cpu, "total": total[1]},
        }

    def text(self) -> str:
        """One line: each stage's wall (CPU) seconds and the total."""
        t = self.timings()
        return "stage timings, wall (CPU) s: " + ", ".join(
            f"{name} {t['wall_seconds'][name]:.1f} ({t['cpu_seconds'][name]:.1f})"
            for name in t["wall_seconds"]
        )


def _fields(module) -> dict:
    return {f.name: getattr(module, f.name) for f in dataclasses.fields(module)}


def _cycle_kernel(gait, params, config):
    from ..hybrid import simulate_reduced

    sol = simulate_reduced(gait, params, config)
    return {**_fields(sol), "phases": _fields(sol.phases)}


@functools.cache
def _stored_cycle():
    from .stored import stored_jit

    return stored_jit("control_reduced_cycle")(_cycle_kernel)


def reduced_cycle(gait, params, config):
    """`hybrid.simulate_reduced` as a stored executable (aot.stored_jit: a warm run loads it
    instead of tracing the simulator); the same HybridSolution."""
    from ..hybrid import HybridSolution, PhaseLog

    out = _stored_cycle()(dataclasses.replace(gait, name=""), params, config)
    return HybridSolution(**{**out, "phases": PhaseLog(**out["phases"])})


def polish_periodic(gait, params, config, iterations: int = 10, tol: float = 1e-12):
    """θ̇0 moved to the fixed point of the reduced return map θ̇0 ↦ θ̇(end of cycle) by secant
    iteration; returns (gait, |residual|).

    Raises:
        ControllerError: the cycle fails near the gait's θ̇0, or the iteration leaves the region
            where it completes."""
    import jax.numpy as jnp

    def residual(v):
        sol = reduced_cycle(dataclasses.replace(gait, thetadot0=jnp.asarray(v)), params, config)
        if int(sol.status) != 0:
            return np.nan
        return float(sol.thetadot_final) - v

    a, b = float(gait.thetadot0), float(gait.thetadot0) + 1e-3
    fa, fb = residual(a), residual(b)
    if not (np.isfinite(fa) and np.isfinite(fb)):
        raise ControllerError(f"gait {gait.name!r}: the nominal reduced cycle fails near θ̇0 = {a:.6g} rad/s")
    for _ in range(iterations):
        if abs(fb) < tol or fb == fa:
            break
        a, b, fa = b, b - fb * (b - a) / (fb - fa), fb
        fb = residual(b)
        if not np.isfinite(fb):
            raise ControllerError(
                f"gait {gait.name!r}: polishing θ̇0 left the region where the cycle completes"
            )
    if abs(fa) < abs(fb) and np.isfinite(fa):  # keep the better of the last two
        b, fb = a, fa
    return dataclasses.replace(gait, thetadot0=jnp.asarray(b)), abs(fb)


def nominal_orbit(gait, params, config, log=None):
    """Stage 1: (gait with θ̇0 polished, |periodicity residual|, its reduced solution)."""
    log = log or (lambda msg: None)
    theta_dot_input = float(gait.thetadot0)
    gait, res_abs = polish_periodic(gait, params, config)
    log(f"θ̇0 polished {theta_dot_input:.8f} → {float(gait.thetadot0):.10f} rad/s (|residual| {res_abs:.2e})")
    sol = reduced_cycle(gait, params, config)
    if int(sol.status) != 0:
        raise ControllerError(
            f"gait {gait.name!r}: the polished reduced cycle fails (status {int(sol.status)})"
        )
    return gait, res_abs, sol


def solve_sdp_with_retries(
    params,
    tm,
    weights,
    sdp_basis: str = "bspline",
    size: int = 12,
    sdp_samples: int = 21,
    grading: float = 0.0,
    dense_factor: int = 10,
    log=None,
):
    """Stage 4: the SDP gain on basis `sdp_basis` ("bspline": `size` cubic B-splines per phase,
    `sdp_samples` LMI times graded by `grading`, H ⪰ 0 on the coefficients, solved by Clarabel
    directly; "legendre": degree `size`, LMIs at `sdp_samples` of the model's samples, through
    cvxpy).  Clarabel occasionally fails on a degenerate problem; a richer, then a leaner basis is
    tried.  Returns (SdpResult, A and B on the dense check grid (None for Legendre), the failed
    attempts' messages, the LMI samples per phase of the attempt that succeeded)."""
    from . import riccati as ric
    from . import sdp

    log = log or (lambda msg: None)
    spline = sdp_basis == "bspline"
    attempts = [
        (size, sdp_samples),
        (size + (2 if spline else 1), sdp_samples + 10),
        (max(6 if spline else 2, size - (2 if spline else 1)), sdp_samples),
    ]
    failures = []
    for size, samples in attempts:
        try:
            if spline:
                # A, B once on the check grid; the LMI times are every dense_factor-th point of it.
                times = np.asarray(tm.duration)[:, None] * sdp.graded_times(samples, grading)[None]
                dense_ab = ric.sample_linearisation(params, tm, ric.dense_times(times, dense_factor))
                # Direct Clarabel: through cvxpy this basis ends in an inexact status that cvxpy
                # rejects (solve_sdp's `backend`); the Legendre basis goes through cvxpy.
                res = sdp.solve_sdp(
                    tm,
                    basis=sdp.spline_basis(size, 3, grading),
                    positive="coefficients",
                    lmi_samples=(times, *(v[:, ::dense_factor] for v in dense_ab)),
                    backend="clarabel",
                    weights=weights,
                )
            else:
                dense_ab = None
                res = sdp.solve_sdp(tm, degree=size, samples=samples, weights=weights)
            return res, dense_ab, failures, samples
        except Exception as err:  # noqa: BLE001 - a solver failure is reported, then retried
            failures.append(f"{'functions' if spline else 'degree'} {size}, {samples} samples: {err}")
            log(f"SDP failed ({failures[-1]}); retrying")
    raise ControllerError("SDP solve failed: " + "; ".join(failures))


def other_gains(params, tm, sol, sdp_result, weights, polish_sweeps: int, name: str = ""):
    """Stage 6: (the SDP's H polished by `polish_sweeps` backward Riccati sweeps (a RiccatiResult),
    the constant gain and its placement info, the pointwise LQR gain, their seconds)."""
    import jax.numpy as jnp

    from . import riccati as ric

    ph = sol.phases
    t0 = time.perf_counter()
    try:
        polished = ric.periodic_riccati(
            params,
            tm,
            ph.theta_end,
            ph.thetadot_end,
            h_start=jnp.asarray(sdp_result.h[0, 0]),
            max_sweeps=int(polish_sweeps),
            weights=weights,
        )
    except ValueError as err:
        raise ControllerError(f"gait {name!r}: polishing the SDP gain: {err}") from None
    t_pol = time.perf_counter() - t0
    t0 = time.perf_counter()
    constant, constant_info = ric.place_constant_gain(tm)
    t_const = time.perf_counter() - t0
    t0 = time.perf_counter()
    lqr = ric.pointwise_lqr(tm, weights)
    t_lqr = time.perf_counter() - t0
    return polished, (constant, constant_info), lqr, dict(sdp_polish_sweep=t_pol, constant=t_const, lqr=t_lqr)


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
    contact_aware: bool = True,
    selection_cycles: int | None = None,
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
        weights: the quadratic weights Q, R, Q_J of the transverse problem (riccati.Weights), with
            which every gain is computed.  None: in rigid mode chosen on the gait by the basin they
            give (:func:`.selection.select_weights` over its CANDIDATES; the comparison is recorded
            as ``weight_selection``), in thesis mode the thesis's (riccati.Weights()).
        contact_aware: record the stance-foot limits (:func:`default_stance_limits`) with which the
            gain laws are built (:func:`make_law`), and select the weights with them; False: the
            plain linear feedback.
        selection_cycles: cycles of each closed loop of the weight selection (default its own).
        log: callable for progress lines.

    Raises:
        ControllerError: on a bad basis or sweep count, when the orbit cannot be polished, or the
            Riccati sweep or every SDP attempt fails.
    """
    from ..hybrid import SimConfig
    from ..params import RobotParams
    from . import riccati as ric
    from . import sdp
    from . import transverse as tr

    if sdp_basis not in ("bspline", "legendre"):
        raise ControllerError(f"SDP basis must be 'bspline' or 'legendre', got {sdp_basis!r}")
    if int(polish_sweeps) < 1:
        raise ControllerError(f"--polish-sweeps must be >= 1, got {polish_sweeps}")
    log = log or (lambda msg: None)
    params = RobotParams()
    config = SimConfig.for_impact(impact, grid=0)
    stance_limits = default_stance_limits(params) if contact_aware and impact == "rigid" else None
    theta_dot_input = float(gait.thetadot0)
    seconds = {}
    clock = _StageClock()
    t0 = time.perf_counter()
    gait, res_abs, sol = nominal_orbit(gait, params, config, log)
    seconds["polish"] = time.perf_counter() - t0
    clock.lap("polish")
    t0 = time.perf_counter()
    try:
        tm = tr.linearise_orbit(sol, params, config, samples=samples)
    except ValueError as err:  # names the phase whose transition could not be integrated
        raise ControllerError(f"gait {gait.name!r}: {err}") from None
    mono = tr.monodromy(tm.jumps, tm.transitions)
    seconds["linearise"] = time.perf_counter() - t0
    clock.lap("linearise")
    log(f"linearised ({samples} samples/phase) in {seconds['linearise']:.1f} s")
    ph = sol.phases
    selection = selected_reference = None
    if weights is not None:
        w = weights
    elif impact != "rigid":
        w = ric.Weights()
    else:
        from .selection import diagonal_weights, select_weights

        t0 = time.perf_counter()
        extra = {} if selection_cycles is None else {"cycles": int(selection_cycles)}
        try:
            selection = select_weights(
                params, SimConfig.for_impact(impact, grid=16), sol, tm, log=log,
                stance_limits=stance_limits, **extra,
            )  # fmt: skip
        except ValueError as err:  # a candidate's Riccati sweep that cannot be integrated
            raise ControllerError(f"gait {gait.name!r}: selecting the weights: {err}") from None
        w = diagonal_weights(*selection["weights"])
        # The chosen candidate's Riccati reference is the reference stage's (the same sweeps).
        selected_reference = selection.pop("references")[selection["chosen"]]
        seconds["weight_selection"] = time.perf_counter() - t0
        clock.lap("weight_selection")
        log(f"weights {selection['chosen']} {tuple(selection['weights'])}: {selection['reason']}")
    t0 = time.perf_counter()
    try:
        reference = (
            selected_reference
            if selected_reference is not None
            else ric.periodic_riccati(params, tm, ph.theta_end, ph.thetadot_end, weights=w)
        )
    except ValueError as err:  # names the sweep and phase, e.g. the solver's step limit
        raise ControllerError(f"gait {gait.name!r}: {err}") from None
    seconds["reference"] = time.perf_counter() - t0
    clock.lap("reference")
    log(
        f"periodic Riccati: {reference.sweeps} sweeps, residual {reference.residual:.2e}, "
        + ("the weight selection's" if selected_reference is not None else f"{seconds['reference']:.1f} s")
    )
    spline = sdp_basis == "bspline"
    grading = DEFAULT_GRADING[impact] if sdp_grading is None else float(sdp_grading)
    res, dense_ab, failures, lmi_samples = solve_sdp_with_retries(
        params,
        tm,
        w,
        sdp_basis,
        sdp_functions if spline else sdp_degree,
        21 if sdp_samples is None else int(sdp_samples),
        grading,
        dense_factor,
        log,
    )
    clock.lap("sdp")
    log(f"SDP: {res.unknowns} unknowns, {res.cones} PSD cones, {res.status}, solve {res.solve_time:.1f} s")
    t0 = time.perf_counter()
    check = sdp.dense_check(
        params, tm, ph.theta_end, ph.thetadot_end, reference, res, factor=dense_factor, weights=w,
        linearisation=dense_ab,
    )  # fmt: skip
    seconds["dense_check"] = time.perf_counter() - t0
    clock.lap("dense_check")
    log(f"dense check ({check.times.shape[1]} points/phase) in {seconds['dense_check']:.1f} s")
    polished, (constant, constant_info), lqr, more = other_gains(
        params, tm, sol, res, w, polish_sweeps, gait.name
    )
    clock.lap("other_gains")
    gains = {
        "sdp": np.asarray(res.gain),
        "sdp_polished": np.asarray(polished.gain),
        "reference": np.asarray(reference.gain),
        "lqr": np.asarray(lqr),
        "constant": np.asarray(constant),
    }
    seconds = dict(
        polish=seconds["polish"], linearise=seconds["linearise"], reference=seconds["reference"],
        sdp_build=float(res.build_time), sdp_solve=float(res.solve_time), sdp_polish_sweep=more["sdp_polish_sweep"],
        constant=more["constant"], lqr=more["lqr"], dense_check=seconds["dense_check"],
        weight_selection=seconds.get("weight_selection", 0.0),
    )  # fmt: skip
    try:  # once a gain
        closed = tr.closed_loop_monodromies(params, tm, gains)
    except ValueError as err:  # a gain's closed loop that cannot be integrated (names the phase)
        raise ControllerError(f"gait {gait.name!r}: {err}") from None
    clock.lap("closed_loop")
    summary = _summary(
        gait=gait, impact=impact, theta_dot_input=theta_dot_input, res_abs=res_abs, samples=samples,
        params=params, tm=tm, mono=mono, gains=gains, closed=closed, reference=reference, polished=polished,
        polish_sweeps=polish_sweeps, res=res, grading=grading if spline else 0.0, lmi_samples=lmi_samples,
        failures=failures, constant_info=constant_info, check=check, dense_factor=dense_factor,
        seconds=seconds,
    )  # fmt: skip
    law, reason = choose_default_law(summary)
    summary["default_law"], summary["default_law_reason"] = law, reason
    summary["weights_diagonal"] = _diagonal(w)
    summary["weight_selection"] = selection
    summary["stance_limits"] = None if stance_limits is None else list(stance_limits)
    data = _controller_data(gait, impact, w, tm, gains, res, reference, polished, summary)
    data.update(
        default_law=law, default_law_reason=reason, weights_diagonal=_diagonal(w),
        weight_selection=selection, stance_limits=summary["stance_limits"],
    )  # fmt: skip
    clock.lap("summary")
    data["timings"] = clock.timings()
    log(clock.text())
    return summary, data, tm, sol, gains


def _diagonal(w):
    """(q_I, q_y, q_ẏ, r) of weights of the diagonal form Q = diag(q_I, q_y I4, q_ẏ I4), R = r I4,
    Q_J = 0, else None."""
    q, r, qj = (np.asarray(v, dtype=float) for v in (w.q, w.r, w.q_jump))
    d = np.diag(q)
    form = np.allclose(q, np.diag(d)) and np.allclose(r, r[0, 0] * np.eye(4)) and not np.any(qj)
    form = form and np.allclose(d[1:5], d[1]) and np.allclose(d[5:], d[5])
    return [float(d[0]), float(d[1]), float(d[5]), float(r[0, 0])] if form else None


def _summary(
    *, gait, impact, theta_dot_input, res_abs, samples, params, tm, mono, gains, closed, reference,
    polished, polish_sweeps, res, grading, lmi_samples, failures, constant_info, check, dense_factor,
    seconds,
) -> dict:  # fmt: skip
    """Stage 7: the JSON-able summary (spectral radii and multipliers of every gain from its
    closed-loop monodromy `closed`, the SDP's statistics, the dense check, the seconds of each
    stage)."""
    from . import transverse as tr

    rho = {name: tr.spectral_radius(m) for name, m in closed.items()}
    mults = tr.multipliers(mono)
    return {
        "id": gait.name,
        "impact": impact,
        "thetadot0_input": theta_dot_input,
        "thetadot0": float(gait.thetadot0),
        "periodicity_residual_thetadot": res_abs,
        "samples_per_phase": samples,
        "multipliers_open_loop": [[float(m.real), float(m.imag)] for m in mults],
        "multipliers_open_loop_abs": [float(abs(m)) for m in mults],
        "spectral_radius_open_loop": tr.spectral_radius(mono),
        "spectral_radius_reference": rho["reference"],
        "spectral_radius_sdp": rho["sdp"],
        "spectral_radius_sdp_polished": rho["sdp_polished"],
        "spectral_radius_lqr": rho["lqr"],
        "spectral_radius_constant": rho["constant"],
        "constant_gain_placement": constant_info,
        "closed_loop_multipliers_abs": {
            name: [float(abs(m)) for m in tr.multipliers(m_closed)] for name, m_closed in closed.items()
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
        "sdp_grading": float(grading),
        "sdp_degree": res.basis.degree,
        "sdp_lmi_samples": lmi_samples,
        "sdp_failed_attempts": failures,
        "sdp_build_seconds": float(res.build_time),
        "sdp_solve_seconds": float(res.solve_time),
        **dense_summary(check, dense_factor),
        "seconds": seconds,
    }


def _controller_data(gait, impact, w, tm, gains, res, reference, polished, summary) -> dict:
    """The controller file's content: the gait, weights, transverse model, gains, the SDP's H."""
    return {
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
        "transverse_model": {f: np.asarray(getattr(tm, f)).tolist() for f in TM_FIELDS},
        "gains": {name: g.tolist() for name, g in gains.items()},
        "sdp": {
            "coefficients": np.asarray(res.coefficients).tolist(),
            "degree": res.basis.degree,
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


def dense_summary(check, factor: int) -> dict:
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


def choose_default_law(summary: dict) -> tuple[str, str]:
    """(law name, reason): the first of sdp, sdp_polished whose closed-loop spectral radius is
    within DEFAULT_LAW_TOLERANCE of the reference's, else "reference"."""
    ref = summary["spectral_radius_reference"]
    for name in ("sdp", "sdp_polished"):
        rho = summary[f"spectral_radius_{name}"]
        if abs(rho - ref) <= DEFAULT_LAW_TOLERANCE:
            return name, (
                f"{name}: closed-loop spectral radius {rho:.4g} within {DEFAULT_LAW_TOLERANCE:g} of the "
                f"Riccati reference's {ref:.4g}"
            )
    return "reference", (
        f"reference: neither the SDP gain ({summary['spectral_radius_sdp']:.4g}) nor the polished one "
        f"({summary['spectral_radius_sdp_polished']:.4g}) is within {DEFAULT_LAW_TOLERANCE:g} of the "
        f"Riccati reference's spectral radius {ref:.4g}"
    )


def default_stance_limits(params) -> tuple[float, float]:
    """(μ', N_min) of the contact-aware law for robot `params` (STANCE_FRICTION_MARGIN below μ)."""
    return (
        max(float(params.friction) - STANCE_FRICTION_MARGIN, 0.5 * float(params.friction)),
        STANCE_MIN_FORCE,
    )


def make_law(name: str, tm, gains: dict, data: dict | None = None, contact_aware: bool | None = None):
    """The torque law `name` of a controller: a name of LAWS, "default" being the controller's
    ``default_law`` (sdp for files written before it was recorded).

    The gain laws are contact-aware (closed_loop.TransverseFeedback with the controller's
    ``stance_limits``) unless `contact_aware` is False or the file records none; "pd" and "open"
    need no controller.

    Raises:
        ControllerError: an unknown law, or a gain law the controller does not have.
    """
    from .. import full
    from .closed_loop import feedback_law

    name = resolve_law_name(name, data)
    data = data or {}
    if name not in LAWS:
        raise ControllerError(f"law must be one of {', '.join(LAWS)}, got {name!r}")
    if name == "pd":
        return full.ConstraintPD()
    if name == "open":
        return full.NominalTorque()
    if name not in gains:
        raise ControllerError(f"the controller has no {name!r} gain; it has {', '.join(gains)}")
    limits = data.get("stance_limits") if contact_aware is not False else None
    return feedback_law(tm, gains[name], None if limits is None else tuple(limits))


def resolve_law_name(name: str, data: dict | None) -> str:
    """The law `name` stands for: "default" is the controller's default_law (sdp for files that
    record none), the constraint PD without a controller (`data` None)."""
    if name != "default":
        return name
    return "pd" if data is None else data.get("default_law", "sdp")


def load_controller(path):
    """(data dict, TransverseModel, gains {name: (4, N, 4, 9)}) from a CTRL directory or controller.json.

    Raises:
        ControllerError: the file cannot be read or is not a controller file."""
    import jax.numpy as jnp

    from .transverse import TransverseModel

    path = Path(path)
    if path.is_dir():
        path = path / "controller.json"
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ControllerError(f"cannot read controller {path}: {err}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ControllerError(f"{path} is not a controller file ({FORMAT})")
    tm = TransverseModel(**{f: jnp.asarray(data["transverse_model"][f], dtype=float) for f in TM_FIELDS})
    gains = {name: np.asarray(g, dtype=float) for name, g in data["gains"].items()}
    return data, tm, gains
