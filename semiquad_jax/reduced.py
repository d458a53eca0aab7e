"""Reduced (hybrid zero) dynamics along a virtual holonomic constraint (thesis §4.1.2–4.1.3).

With q̄ = [θ; Φ(θ)], q̇ = q̄′θ̇ and q̈ = q̄′θ̈ + q̄″θ̇², row 1 of M q̈ + C q̇ + G = B u reads

    α(θ) θ̈ + β(θ) θ̇² + γ(θ) = 0,     α = M₁ q̄′,  β = M₁ q̄″ + (C(q̄, q̄′) q̄′)₁,  γ = G₁   (eq. 34)

and rows 2–5 give the torques (eq. 35).  With Y = θ̇², dY/dθ = −2(βY + γ)/α is linear in Y,
so Y(θ) follows by quadrature (the integral of motion, eq. 38):

    Y(θ) = ψ(θ) [Y0 − ∫_{θa}^{θ} 2γ(s) / (α(s) ψ(s)) ds],   ψ(θ) = exp(−2 ∫_{θa}^{θ} β/α).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import model
from .gait import PhaseCurve

__all__ = [
    "alpha_beta_gamma",
    "theta_acceleration",
    "joint_state",
    "constraint_torques",
    "speed_profile",
    "integral_of_motion",
]


def alpha_beta_gamma(params, curve: PhaseCurve, theta):
    """α(θ), β(θ), γ(θ) of the passive row (eq. 34) for the constraint `curve`."""
    q, dq, ddq = curve.full(theta)
    m_row = model.mass_matrix(params, q)[0]
    alpha = m_row @ dq
    beta = m_row @ ddq + model.bias_forces(params, q, dq)[0]
    gamma = model.gravity_vector(params, q)[0]
    return alpha, beta, gamma


def theta_acceleration(params, curve: PhaseCurve, theta, thetadot):
    """θ̈ = −(β θ̇² + γ)/α."""
    alpha, beta, gamma = alpha_beta_gamma(params, curve, theta)
    return -(beta * thetadot**2 + gamma) / alpha


def joint_state(curve: PhaseCurve, theta, thetadot, thetaddot):
    """Full (q, q̇, q̈) on the constraint for a reduced state."""
    q, dq, ddq = curve.full(theta)
    return q, dq * thetadot, dq * thetaddot + ddq * thetadot**2


def constraint_torques(params, curve: PhaseCurve, theta, thetadot, thetaddot=None):
    """Joint torques u (4) [N m] that keep the constraint (eq. 35); θ̈ defaults to the reduced one.

    Returns (u, passive_residual) where the passive residual is row 1 of M q̈ + h (≈ 0 on the
    reduced dynamics)."""
    if thetaddot is None:
        thetaddot = theta_acceleration(params, curve, theta, thetadot)
    q, qd, qdd = joint_state(curve, theta, thetadot, thetaddot)
    generalized = (
        model.mass_matrix(params, q) @ qdd
        + model.bias_forces(params, q, qd)
        + model.gravity_vector(params, q)
    )
    return generalized[1:], generalized[0]


_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(8)


def speed_profile(params, curve: PhaseCurve, theta_start, thetadot_start, thetas, panels: int = 64):
    """θ̇²(θ) along the constraint by quadrature of the integral of motion (no ODE solver).

    Composite 8-point Gauss–Legendre on `panels` equal panels per evaluation point.

    Arguments:
        theta_start, thetadot_start: the reduced state where the motion starts.
        thetas: points where Y(θ) = θ̇² is wanted.
    """

    def ratio(s):
        a, b, g = alpha_beta_gamma(params, curve, s)
        return b / a, g / a

    def one(theta):
        edges = jnp.linspace(theta_start, theta, panels + 1)
        half = 0.5 * (edges[1:] - edges[:-1])
        mid = 0.5 * (edges[1:] + edges[:-1])
        nodes = (mid[:, None] + half[:, None] * _GL_NODES).ravel()
        weights = (half[:, None] * _GL_WEIGHTS).ravel()
        b_over_a, g_over_a = jax.vmap(ratio)(nodes)
        # log ψ at every node: cumulative panel integrals of β/α up to the panel's left edge,
        # plus the integral within the panel of the degree-7 interpolant through its nodes.
        b_panels = b_over_a.reshape(panels, -1)
        panel_b = jnp.sum(half[:, None] * _GL_WEIGHTS * b_panels, axis=1)
        log_psi_edges = -2.0 * jnp.concatenate([jnp.zeros(1), jnp.cumsum(panel_b)])
        local = _within_panel_integral(b_panels, half)
        log_psi_nodes = (log_psi_edges[:-1, None] - 2.0 * local).ravel()
        source = jnp.sum(weights * 2.0 * g_over_a * jnp.exp(-log_psi_nodes))
        return jnp.exp(log_psi_edges[-1]) * (thetadot_start**2 - source)

    return jax.vmap(one)(jnp.atleast_1d(thetas))


def _within_panel_integral(values, half):
    """∫ from the panel's left edge to each Gauss node of the degree-7 interpolant of `values`."""
    x = _GL_NODES
    vander = np.polynomial.legendre.legvander(x, 7)
    coef_map = np.linalg.inv(vander)  # node values -> Legendre coefficients
    integ = np.zeros((8, 8))
    for j in range(8):
        c = np.zeros(8)
        c[j] = 1.0
        ci = np.polynomial.legendre.legint(c, lbnd=-1.0)
        integ[:, j] = np.polynomial.legendre.legval(x, ci)
    op = jnp.asarray(integ @ coef_map)  # node values -> integral from −1 to each node
    return (values @ op.T) * half[:, None]


def integral_of_motion(params, curve: PhaseCurve, theta_start, thetadot_start, theta, thetadot):
    """I(θ, θ̇) = θ̇² − Y(θ) (eq. 38); zero along solutions of the reduced dynamics."""
    return thetadot**2 - speed_profile(params, curve, theta_start, thetadot_start, theta)[0]
