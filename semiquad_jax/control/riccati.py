"""Gain schedules for the transverse linearisation and the hybrid periodic Riccati reference (thesis §9.2).

All gains are sampled on the time grid of a :class:`~semiquad_jax.control.transverse.TransverseModel`
as an array (4 phases, N samples, 4, 9), v = K(t) x⊥; between samples they are interpolated linearly.

* :func:`constant_gain` — one K for the whole cycle, by pole placement of (A(0), B(0)) of phase 1
  (thesis §9.2.1, poles between −6 and −10).
* :func:`pointwise_lqr` — the algebraic Riccati equation solved at every sample (thesis §9.2.2).
* :func:`periodic_riccati` — the reference: the hybrid periodic Riccati differential equation

      −Ḣ = AᵀH + HA + Q − H B R⁻¹ Bᵀ H   in each phase,   H_k(T_k) = J_kᵀ H_{k+1}(0) J_k + Q_J,

  solved by backward sweeps over the cycle until H(0) is periodic; K = −R⁻¹BᵀH.
"""

from __future__ import annotations

from typing import NamedTuple

import diffrax
import equinox as eqx
import jax.numpy as jnp
import numpy as np
import scipy.linalg
import scipy.signal

from .. import reduced
from .transverse import N_PERP, TransverseModel, linearisation

__all__ = ["Weights", "RiccatiSolution", "constant_gain", "pointwise_lqr", "periodic_riccati", "riccati_gain",
           "backward_phase"]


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


def constant_gain(tm: TransverseModel, poles=None) -> np.ndarray:
    """One gain for the cycle: poles of A(0) + B(0)K of phase 1 placed at `poles` (default 9 real
    poles from −6 to −10, thesis §9.2.1); returned tiled as (4, N, 4, 9)."""
    poles = np.linspace(-6.0, -10.0, N_PERP) if poles is None else np.asarray(poles)
    a0, b0 = np.asarray(tm.a[0, 0]), np.asarray(tm.b[0, 0])
    placed = scipy.signal.place_poles(a0, b0, poles)
    gain = -placed.gain_matrix
    return np.broadcast_to(gain, (4, tm.samples, 4, N_PERP)).copy()


def pointwise_lqr(tm: TransverseModel, weights: Weights = Weights()) -> np.ndarray:
    """K(t) = −R⁻¹BᵀP(t) with P(t) the stabilising solution of the algebraic Riccati equation of
    (A(t), B(t)) frozen at each sample.  Where it has none (at θ̇* = 0 the I-row of A and B vanishes,
    so I is not stabilisable there) the gain of the nearest sample that has one is used."""
    a, b = np.asarray(tm.a), np.asarray(tm.b)
    gains = np.full(b.shape[:2] + (4, N_PERP), np.nan)
    for k in range(4):
        for j in range(tm.samples):
            try:
                p = scipy.linalg.solve_continuous_are(a[k, j], b[k, j], weights.q, weights.r)
            except (np.linalg.LinAlgError, ValueError):
                continue
            if np.all(np.isfinite(p)) and np.max(np.real(np.linalg.eigvals(a[k, j] + b[k, j] @ riccati_gain(
                    b[k, j], p, weights.r)))) < 0:
                gains[k, j] = riccati_gain(b[k, j], p, weights.r)
        ok = np.where(np.all(np.isfinite(gains[k]), axis=(1, 2)))[0]
        if ok.size == 0:
            raise ValueError(f"pointwise LQR: no sample of phase {k + 1} has a stabilising ARE solution")
        for j in range(tm.samples):
            if not np.all(np.isfinite(gains[k, j])):
                gains[k, j] = gains[k, ok[np.argmin(np.abs(ok - j))]]
    return gains


@eqx.filter_jit
def backward_phase(params, curve, theta_end, thetadot_end, duration, ts, h_end, q, r, rtol=1e-10):
    """Integrate the Riccati differential equation of one phase backwards from H(T) = `h_end`;
    returns H at the times `ts` (increasing, from 0 to T)."""
    r_inv = jnp.linalg.inv(r)

    def field(s, y, args):  # s = T − t
        theta, thetadot, h = y[0], y[1], y[2:].reshape(9, 9)
        a, b = linearisation(params, curve, theta, thetadot)
        acc = reduced.theta_acceleration(params, curve, theta, thetadot)
        hb = h @ b
        dh = a.T @ h + h @ a + q - hb @ r_inv @ hb.T
        dh = 0.5 * (dh + dh.T)
        return jnp.concatenate([jnp.stack([-thetadot, -acc]), dh.ravel()])

    y0 = jnp.concatenate([jnp.stack([theta_end, thetadot_end]), h_end.ravel()])
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(field), diffrax.Dopri8(), t0=0.0, t1=duration, dt0=None, y0=y0,
        saveat=diffrax.SaveAt(ts=(duration - ts)[::-1]),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=rtol, dtmax=duration / 16),
        max_steps=16384,
    )
    return sol.ys[::-1, 2:].reshape(-1, 9, 9)


def periodic_riccati(params, tm: TransverseModel, theta_end, thetadot_end, weights: Weights = Weights(),
                     h_start=None, tol: float = 1e-8, max_sweeps: int = 200, rtol: float = 1e-10) -> RiccatiSolution:
    """The hybrid periodic Riccati solution by backward sweeps with the jump updates
    H_k(T_k) = J_kᵀ H_{k+1}(0) J_k + Q_J, iterated until H₁(0) changes by less than `tol` (relative).

    Arguments:
        params, tm: robot parameters and the transverse model of the cycle.
        theta_end, thetadot_end: nominal (θ, θ̇) at the end of each phase (4,) (PhaseLog).
        weights: Q, R, Q_J.
        h_start: initial guess of H₁(0) (default Q), e.g. an SDP solution to polish.
    """
    q, r, qj = (jnp.asarray(w) for w in weights)
    h_next = jnp.asarray(weights.q if h_start is None else h_start)
    jumps = np.asarray(tm.jumps)
    residual = np.inf
    hs = [None] * 4
    for sweep in range(1, max_sweeps + 1):  # noqa: B007 (the count is returned)
        h0_old = h_next
        for k in (3, 2, 1, 0):
            h_end = jumps[k].T @ np.asarray(h_next) @ jumps[k] + np.asarray(qj)
            hs[k] = backward_phase(params, tm.curve(k), theta_end[k], thetadot_end[k], tm.duration[k], tm.t[k],
                                   jnp.asarray(h_end), q, r, rtol)
            h_next = hs[k][0]
        residual = float(jnp.linalg.norm(h_next - h0_old) / jnp.linalg.norm(h_next))
        if not np.isfinite(residual):
            raise ValueError("periodic Riccati sweep diverged (non-finite H); the orbit may not be stabilisable")
        if residual < tol:
            break
    h = np.stack([np.asarray(v) for v in hs])
    return RiccatiSolution(h=h, gain=riccati_gain(np.asarray(tm.b), h, weights.r), sweeps=sweep, residual=residual)
