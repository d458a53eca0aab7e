"""Gain schedules for the transverse linearisation and the hybrid periodic Riccati reference (thesis §9.2).

All gains are sampled on the time grid of a :class:`~semiquad_jax.control.transverse.TransverseModel`
as an array (4 phases, N samples, 4, 9), v = K(t) x⊥; between samples they are interpolated linearly.

* :func:`constant_gain` — one K for the whole cycle, by pole placement of (A(0), B(0)) of phase 1
  (thesis §9.2.1, poles between −6 and −10).
* :func:`pointwise_lqr` — the algebraic Riccati equation solved at every sample (thesis §9.2.2).
* :func:`periodic_riccati` — the reference: the hybrid periodic Riccati differential equation

      −Ḣ = AᵀH + HA + Q − H B R⁻¹ Bᵀ H   in each phase,   H_k(T_k) = J_kᵀ H_{k+1}(0) J_k + Q_J,

  solved by backward sweeps over the cycle until H(0) is periodic; K = −R⁻¹BᵀH.

Checks of a solution between the samples: :func:`sample_linearisation` gives A(t), B(t) at any times,
:func:`dense_times` a grid finer than given sample times, :func:`reference_on_grid` the reference H and
Ḣ there (re-integrated from its converged end values) and :func:`riccati_residual` the relative residual
of the differential equation for any (H, Ḣ).
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import glob
import os
import warnings
from typing import NamedTuple

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg
import scipy.signal

from .. import reduced
from .stored import stored_jit
from .transverse import (
    N_PERP,
    TransverseModel,
    _check_reached_end,
    host,
    linearisation,
    phase_transition,
    states_at_steps,
)
from .transverse import _max_steps as transverse_max_steps

__all__ = [
    "Weights",
    "RiccatiSolution",
    "constant_gain",
    "place_constant_gain",
    "pointwise_lqr",
    "periodic_riccati",
    "riccati_gain",
    "backward_phase",
    "sample_linearisation",
    "dense_times",
    "reference_on_grid",
    "riccati_residual",
]


class Weights(NamedTuple):
    """Quadratic weights of ∫ x⊥ᵀQx⊥ + vᵀRv dt plus x⊥ᵀQ_J x⊥ at each switch.

    Defaults: Q = diag(q_I, q_y I4, q_ẏ I4) with q_I = 10 [s⁴/rad⁴], q_y = 100, q_ẏ = 1, R = 0.01 I4,
    Q_J = 0.  With these the constraint loop alone behaves like kp ≈ 100 s⁻², kd ≈ 17 s⁻¹."""

    q: np.ndarray = np.diag([10.0] + [100.0] * 4 + [1.0] * 4)
    r: np.ndarray = 0.01 * np.eye(4)
    q_jump: np.ndarray = np.zeros((N_PERP, N_PERP))


class RiccatiSolution(NamedTuple):
    """H at the samples (4, N, 9, 9), the gains (4, N, 4, 9), the number of sweeps and the periodicity
    residual ‖H₁(0) − H₁(0)_previous‖ / ‖H₁(0)‖ of the last sweep."""

    h: np.ndarray
    gain: np.ndarray
    sweeps: int
    residual: float


def riccati_gain(b, h, r):
    """K = −R⁻¹BᵀH for stacked B (…, 9, 4) and H (…, 9, 9)."""
    return -np.linalg.solve(r, np.swapaxes(b, -1, -2) @ h)


def place_constant_gain(tm: TransverseModel, poles=None) -> tuple[np.ndarray, dict]:
    """One gain for the cycle: poles of A(0) + B(0)K of phase 1 placed at `poles` (default 9 real
    poles from −6 to −10, thesis §9.2.1); returned tiled as (4, N, 4, 9), with what was placed.

    scipy's ``place_poles`` (YT method) may stop before its robustness iteration converges and then
    warns ("Convergence was not reached"); that iteration only improves the conditioning of the
    closed-loop eigenvectors, the poles are placed all the same.  The warning is caught here and
    reported instead: ``info`` holds the requested poles, the eigenvalues of A(0) + B(0)K actually
    obtained (sorted by real part), the largest distance between the two, whether the iteration
    converged, and its message.  The constant gain is a
    comparison only (a frozen-time design at one instant of the cycle); its closed-loop spectral
    radius over the cycle is what says whether it stabilises anything.
    """
    poles = np.linspace(-6.0, -10.0, N_PERP) if poles is None else np.asarray(poles)
    a0, b0 = np.asarray(tm.a)[0, 0], np.asarray(tm.b)[0, 0]
    with warnings.catch_warnings(record=True) as caught, _one_blas_thread():
        warnings.simplefilter("always")
        placed = scipy.signal.place_poles(a0, b0, poles)
    gain = -placed.gain_matrix
    achieved = np.linalg.eigvals(a0 + b0 @ gain)
    achieved = achieved[np.argsort(achieved.real)]
    wanted = np.sort(np.asarray(poles, dtype=complex))
    error = float(np.max(np.abs(np.sort_complex(achieved) - np.sort_complex(wanted))))
    messages = [str(w.message) for w in caught]
    info = {
        "requested_poles": [float(p.real) for p in wanted],
        "achieved_poles": [[float(p.real), float(p.imag)] for p in achieved],
        "max_pole_error": error,
        "converged": not any("onvergence" in m for m in messages),
        "messages": messages,
    }
    return np.broadcast_to(gain, (4, tm.samples, 4, N_PERP)).copy(), info


def constant_gain(tm: TransverseModel, poles=None) -> np.ndarray:
    """The gain of :func:`place_constant_gain` alone."""
    return place_constant_gain(tm, poles)[0]


@functools.cache
def _openblas_threads_setter():
    """`openblas_set_num_threads_local` of scipy's bundled OpenBLAS (the LAPACK of scipy.linalg),
    or None where scipy has none."""
    pattern = os.path.join(os.path.dirname(scipy.__file__), os.pardir, "scipy.libs", "libscipy_openblas*")
    for path in sorted(glob.glob(pattern)):
        try:
            setter = ctypes.CDLL(path).openblas_set_num_threads_local
        except (OSError, AttributeError):
            continue
        setter.restype, setter.argtypes = ctypes.c_int, [ctypes.c_int]
        return setter
    return None


@contextlib.contextmanager
def _one_blas_thread():
    """scipy.linalg's OpenBLAS on one thread (for the calling thread) within the block: threaded, a
    triangular solve of the algebraic Riccati equation's 9×9 blocks took 5 to 15 ms instead of
    0.02 ms on a busy two-core machine (the pool woken every call).  Results unchanged; a no-op
    without scipy's bundled OpenBLAS."""
    setter = _openblas_threads_setter()
    previous = None if setter is None else setter(1)
    try:
        yield
    finally:
        if setter is not None:
            setter(previous)


def pointwise_lqr(tm: TransverseModel, weights: Weights = Weights()) -> np.ndarray:
    """K(t) = −R⁻¹BᵀP(t) with P(t) the stabilising solution of the algebraic Riccati equation of
    (A(t), B(t)) frozen at each sample.  Where it has none (at θ̇* = 0 the I-row of A and B vanishes,
    so I is not stabilisable there) the gain of the nearest sample that has one is used."""
    a, b = np.asarray(tm.a), np.asarray(tm.b)
    gains = np.full(b.shape[:2] + (4, N_PERP), np.nan)
    for k in range(4):
        for j in range(tm.samples):
            try:
                with _one_blas_thread():
                    p = scipy.linalg.solve_continuous_are(a[k, j], b[k, j], weights.q, weights.r)
            except (np.linalg.LinAlgError, ValueError):
                continue
            if (
                np.all(np.isfinite(p))
                and np.max(
                    np.real(np.linalg.eigvals(a[k, j] + b[k, j] @ riccati_gain(b[k, j], p, weights.r)))
                )
                < 0
            ):
                gains[k, j] = riccati_gain(b[k, j], p, weights.r)
        ok = np.where(np.all(np.isfinite(gains[k]), axis=(1, 2)))[0]
        if ok.size == 0:
            raise ValueError(f"pointwise LQR: no sample of phase {k + 1} has a stabilising ARE solution")
        for j in range(tm.samples):
            if not np.all(np.isfinite(gains[k, j])):
                gains[k, j] = gains[k, ok[np.argmin(np.abs(ok - j))]]
    return gains


# The solver's step limit per phase.
_MAX_STEPS = 16384


def _symmetrise(h):
    """(H + Hᵀ)/2 over the last two axes."""
    return 0.5 * (h + jnp.swapaxes(h, -1, -2))


def _max_steps():
    return _MAX_STEPS  # read when a kernel is traced: part of its stored key


@stored_jit("control_backward_phase", static_key=_max_steps)
def _backward_phase(params, curve, theta_end, thetadot_end, duration, ts, h_end, q, r, rtol, derivative):
    r_inv = jnp.linalg.inv(r)

    def field(s, y, args):  # s = T − t
        theta, thetadot, h = y[0], y[1], _symmetrise(y[2:].reshape(9, 9))
        a, b = linearisation(params, curve, theta, thetadot)
        acc = reduced.theta_acceleration(params, curve, theta, thetadot)
        hb = h @ b
        dh = _symmetrise(a.T @ h + h @ a + q - hb @ r_inv @ hb.T)
        return jnp.concatenate([jnp.stack([-thetadot, -acc]), dh.ravel()])

    y0 = jnp.concatenate([jnp.stack([theta_end, thetadot_end]), _symmetrise(h_end).ravel()])
    s_saved = (duration - ts)[::-1]  # increasing in s
    pid = diffrax.PIDController(rtol=rtol, atol=rtol, dtmax=duration / 16)
    # Saved times checked by diffrax at run time would put host callbacks into the function (see
    # transverse._phase_solve): H is read off steps made to end at the sample times, Ḣ (and H with
    # it) off the dense interpolant, which diffrax evaluates anywhere without checks.
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(field),
        diffrax.Dopri8(),
        t0=0.0,
        t1=duration,
        dt0=None,
        y0=y0,
        saveat=diffrax.SaveAt(t1=True, dense=True) if derivative else diffrax.SaveAt(t0=True, steps=True),
        stepsize_controller=pid if derivative else diffrax.ClipStepSizeController(pid, step_ts=s_saved),
        max_steps=_MAX_STEPS,
        throw=False,
    )
    ok = sol.result == diffrax.RESULTS.successful
    if derivative:  # NaN beyond the last step
        ys = jax.vmap(sol.evaluate)(s_saved)
    else:
        ys = states_at_steps(sol.ts, sol.ys, s_saved, duration)
    h = ys[::-1, 2:].reshape(-1, 9, 9)
    # The step at which the solve stopped, as a fraction of the phase (t = T − s), for the message.
    reached = 1.0 - jnp.max(jnp.where(jnp.isfinite(ys[:, 0]), s_saved, 0.0)) / duration
    if not derivative:
        return h, ok, reached
    # s = T − t, so dH/dt = −dH/ds.
    hdot = -jax.vmap(sol.derivative)(duration - ts)[:, 2:].reshape(-1, 9, 9)
    return h, _symmetrise(hdot), ok, reached


def backward_phase(
    params,
    curve,
    theta_end,
    thetadot_end,
    duration,
    ts,
    h_end,
    q,
    r,
    rtol=1e-10,
    derivative: bool = False,
    phase: int | None = None,
):
    """Integrate the Riccati differential equation of one phase backwards from H(T) = `h_end`;
    returns H at the times `ts` (increasing, from 0 to T), and with `derivative` also Ḣ there, the
    time derivative of the solver's dense (Dopri8) interpolant — not the right-hand side, so that
    the residual of the equation measures the solution, not the formula it was integrated with.

    H is kept exactly symmetric: `h_end` and the state are symmetrised.  The flow of the
    symmetrised equation leaves an antisymmetric part W of H unchanged and each jump maps it to
    JᵀWJ, so over sweeps W grows like the product of the jumps (×23 per sweep on the bundled
    realisable gait, from round-off to the solver's step limit in 10 sweeps).

    Raises:
        ValueError: naming `phase` (1-based, when given) if the integration stops (step limit,
            non-finite H), with how far back from the phase end it got.
    """
    out = _backward_phase(params, curve, theta_end, thetadot_end, duration, ts, h_end, q, r, rtol, derivative)
    h, hdot, ok, reached = host(out) if derivative else (np.asarray(out[0]), None, *host(out[1:]))
    if not bool(ok) or not np.all(np.isfinite(h)):
        where = "" if phase is None else f"phase {phase}: "
        raise ValueError(
            f"{where}backward Riccati integration stopped (step limit {_MAX_STEPS} or non-finite H) "
            f"with |H(T)| = {float(np.linalg.norm(np.asarray(h_end))):.3g}; H is saved down to "
            f"t = {float(reached) * float(duration):.4g} s of T = {float(duration):.4g} s"
        )
    return (h, hdot) if derivative else h


def periodic_riccati(
    params,
    tm: TransverseModel,
    theta_end,
    thetadot_end,
    weights: Weights = Weights(),
    h_start=None,
    tol: float = 1e-8,
    max_sweeps: int = 200,
    rtol: float = 1e-10,
) -> RiccatiSolution:
    """The hybrid periodic Riccati solution by backward sweeps with the jump updates
    H_k(T_k) = J_kᵀ H_{k+1}(0) J_k + Q_J, iterated until H₁(0) changes by less than `tol` (relative).

    Arguments:
        params, tm: robot parameters and the transverse model of the cycle.
        theta_end, thetadot_end: nominal (θ, θ̇) at the end of each phase (4,) (PhaseLog).
        weights: Q, R, Q_J.
        h_start: initial guess of H₁(0) (default Q), e.g. an SDP solution to polish.
    """
    q, r, qj = (np.asarray(w, dtype=float) for w in weights)
    h_next = np.asarray(weights.q if h_start is None else h_start, dtype=float)
    tm, theta_end, thetadot_end = host(tm), np.asarray(theta_end), np.asarray(thetadot_end)
    jumps = tm.jumps
    residual = np.inf
    hs = [None] * 4
    for sweep in range(1, max_sweeps + 1):  # noqa: B007 (the count is returned)
        h0_old = h_next
        for k in (3, 2, 1, 0):
            h_end = jumps[k].T @ h_next @ jumps[k] + qj
            try:
                hs[k] = backward_phase(
                    params,
                    tm.curve(k),
                    theta_end[k],
                    thetadot_end[k],
                    tm.duration[k],
                    tm.t[k],
                    h_end,
                    q,
                    r,
                    rtol,
                    phase=k + 1,
                )
            except ValueError as err:
                raise ValueError(
                    f"periodic Riccati sweep {sweep}, {err}; the orbit may not be stabilisable"
                ) from None
            h_next = hs[k][0]
        residual = float(np.linalg.norm(h_next - h0_old) / np.linalg.norm(h_next))
        if not np.isfinite(residual):
            raise ValueError(
                f"periodic Riccati sweep {sweep} diverged (non-finite H at the start of phase 1); "
                "the orbit may not be stabilisable"
            )
        if residual < tol:
            break
    h = np.stack(hs)
    return RiccatiSolution(h=h, gain=riccati_gain(tm.b, h, weights.r), sweeps=sweep, residual=residual)


@stored_jit("control_phase_samples", static_key=transverse_max_steps)
def _phase_samples(params, curve, theta_start, thetadot_start, duration, ts):
    theta, thetadot, _ = phase_transition(
        params, curve, theta_start, thetadot_start, duration, ts, throw=False
    )
    a, b = jax.vmap(lambda th, thd: linearisation(params, curve, th, thd))(theta, thetadot)
    return theta, thetadot, a, b


def sample_linearisation(params, tm: TransverseModel, times):
    """A(t), B(t) of the transverse linearisation at arbitrary times within each phase.

    Arguments:
        params: robot parameters.
        tm: transverse model (its phase curves, starts and durations).
        times: (4, N) times in each phase, in [0, T_k], increasing (the same N for each phase).

    Returns:
        (a, b): (4, N, 9, 9) and (4, N, 9, 4), at θ*(t), θ̇*(t) of the nominal motion integrated
        forwards from the phase start (as in transverse.linearise_orbit).

    Raises:
        ValueError: if `times` is not (4, N) with N ≥ 2, increasing and within the phases, or a
            phase's integration stops at its step limit (names the phase).
    """
    times = np.asarray(times, dtype=float)
    durations = np.asarray(tm.duration)
    if times.ndim != 2 or times.shape[0] != 4 or times.shape[1] < 2:
        raise ValueError(f"`times` must have shape (4, N) with N >= 2, got {times.shape}")
    tol = 1e-12 * durations
    if (
        np.any(np.diff(times, axis=1) <= 0)
        or np.any(times[:, 0] < -tol)
        or np.any(times[:, -1] > durations + tol)
    ):
        raise ValueError("`times` must increase within each phase and lie in [0, T_k]")
    tm = host(tm)
    out = [
        _phase_samples(
            params,
            tm.curve(k),
            tm.theta_start[k],
            tm.thetadot_start[k],
            tm.duration[k],
            np.clip(times[k], 0.0, durations[k]),
        )
        for k in range(4)
    ]
    for k, o in enumerate(out):
        _check_reached_end(
            k,
            o,
            "the nominal motion at the sample times",
            "its linear dynamics too stiff to integrate along this cycle",
        )
    return np.stack([np.asarray(o[2]) for o in out]), np.stack([np.asarray(o[3]) for o in out])


def dense_times(times, factor: int = 10) -> np.ndarray:
    """Each interval between consecutive `times` (…, N) cut into `factor` equal parts: (…, factor(N−1)+1),
    containing the original times."""
    times = np.asarray(times, dtype=float)
    if factor < 1:
        raise ValueError(f"`factor` must be >= 1, got {factor}")
    frac = np.arange(factor) / factor
    inner = (times[..., :-1, None] + frac * np.diff(times, axis=-1)[..., None]).reshape(*times.shape[:-1], -1)
    return np.concatenate([inner, times[..., -1:]], axis=-1)


def reference_on_grid(
    params,
    tm: TransverseModel,
    theta_end,
    thetadot_end,
    solution: RiccatiSolution,
    times,
    weights: Weights = Weights(),
    rtol: float = 1e-10,
):
    """The periodic Riccati reference H and Ḣ at arbitrary times: each phase re-integrated backwards
    from its converged end value H_k(T_k) = J_kᵀ H_{k+1}(0) J_k + Q_J.

    Arguments:
        params, tm, theta_end, thetadot_end: as for :func:`periodic_riccati`.
        solution: its converged result.
        times: (4, N) times per phase in [0, T_k], increasing.
        weights: the weights `solution` was computed with.
        rtol: tolerance of the integration.

    Returns:
        (h, hdot), each (4, N, 9, 9); Ḣ is the derivative of the solver's interpolant.
    """
    q, r, qj = (np.asarray(w, dtype=float) for w in weights)
    tm, theta_end, thetadot_end = host(tm), np.asarray(theta_end), np.asarray(thetadot_end)
    jumps = tm.jumps
    h0 = np.asarray(solution.h)[:, 0]
    hs, hdots = [], []
    for k in range(4):
        h_end = jumps[k].T @ h0[(k + 1) % 4] @ jumps[k] + qj
        h, hdot = backward_phase(
            params,
            tm.curve(k),
            theta_end[k],
            thetadot_end[k],
            tm.duration[k],
            np.asarray(times[k], dtype=float),
            h_end,
            q,
            r,
            rtol,
            derivative=True,
            phase=k + 1,
        )
        hs.append(np.asarray(h))
        hdots.append(np.asarray(hdot))
    return np.stack(hs), np.stack(hdots)


def riccati_residual(a, b, h, hdot, weights: Weights = Weights()) -> np.ndarray:
    """Relative residual of the Riccati differential equation at each sample.

    With F = Ḣ + AᵀH + HA − HBR⁻¹BᵀH + Q, the value is
    ‖F‖_F / (‖Ḣ‖_F + ‖AᵀH + HA‖_F + ‖HBR⁻¹BᵀH‖_F + ‖Q‖_F): the residual against the sizes of the
    terms it balances (dimensionless, independent of the scale of Q and R, 0 for an exact solution
    and at most 1 by the triangle inequality).

    Arguments:
        a, b: A(t), B(t) (…, 9, 9), (…, 9, 4).
        h, hdot: H(t), Ḣ(t) (…, 9, 9) at the same samples.
        weights: Q and R.

    Returns:
        The relative residual (…).
    """
    q, r = np.asarray(weights.q, dtype=float), np.asarray(weights.r, dtype=float)
    a, b, h, hdot = (np.asarray(v, dtype=float) for v in (a, b, h, hdot))
    lin = np.swapaxes(a, -1, -2) @ h + h @ a
    hb = h @ b
    quad = hb @ np.linalg.solve(r, np.swapaxes(hb, -1, -2))
    norm = lambda m: np.linalg.norm(m, axis=(-2, -1))  # noqa: E731
    return norm(hdot + lin - quad + q) / (norm(hdot) + norm(lin) + norm(quad) + norm(q))
