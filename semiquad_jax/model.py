"""Lagrangian model of the SemiQuad in single support (thesis §3.1–3.2, Appendix C).

Coordinates q = (q1, …, q5) are relative joint angles, q1 = θ the passive stance
ankle; the absolute angle of link i is a_i = q1 + … + qi.  The origin is the stance
foot.  Every matrix below comes from the two scalar energies

    T(q, q̇) = ½ Σ m_i |v_ci|² + ½ Σ I_i ȧ_i² + ½ N I_m Σ_{j=2..5} q̇_j²,    V(q) = g Σ m_i y_ci,

by automatic differentiation: M = ∂²T/∂q̇², the bias C(q, q̇) q̇ = (∂(M q̇)/∂q) q̇ − ∂T/∂q,
G = ∂V/∂q, and B = [0; I4] (eq. 18).  The hot path (:func:`dynamics_terms`) evaluates the same
quantities from the link Jacobians J_i = ∂p_ci/∂q (one forward-mode Jacobian of the kinematics):
M = Σ m_i J_iᵀJ_i + Sᵀ diag(I) S + N I_m diag(0, 1, 1, 1, 1) (S the lower-triangular ones, ȧ = S q̇),
C q̇ = Σ m_i J_iᵀ (J̇_i q̇), G = g Σ m_i J_iᵀ e_y; the tests check it against the Hessian form.  Kinematic typos of eqs. (1) and (19) are
corrected as in Appendix C (docs/model.md §2).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .params import RobotParams

__all__ = [
    "absolute_angles",
    "joint_positions",
    "link_com_positions",
    "swing_foot",
    "swing_foot_height",
    "swing_foot_velocity",
    "com_position",
    "kinetic_energy",
    "potential_energy",
    "total_energy",
    "mass_matrix",
    "mass_matrix_hessian",
    "dynamics_terms",
    "bias_forces",
    "bias_forces_lagrangian",
    "coriolis_matrix",
    "gravity_vector",
    "input_matrix",
    "forward_dynamics",
    "stance_foot_force",
    "angular_momentum",
]

Q = Float[Array, "5"]


def absolute_angles(q: Q) -> Q:
    """Absolute link angles a_i = q1 + … + qi [rad] from the floor."""
    return jnp.cumsum(q)


def _directions(q: Q) -> Float[Array, "5 2"]:
    a = absolute_angles(q)
    return jnp.stack([jnp.cos(a), jnp.sin(a)], axis=-1)


def joint_positions(params: RobotParams, q: Q) -> Float[Array, "6 2"]:
    """Positions [m] of the stance foot, stance knee, hip, hip, swing knee and swing foot."""
    steps = params.length[:, None] * _directions(q)
    return jnp.concatenate([jnp.zeros((1, 2)), jnp.cumsum(steps, axis=0)], axis=0)


def link_com_positions(params: RobotParams, q: Q) -> Float[Array, "5 2"]:
    """Centres of mass [m] of the five links (links 1–3 at l−s, links 4–5 at s, Appendix C)."""
    offset = jnp.concatenate([params.length[:3] - params.com[:3], params.com[3:]])
    joints = joint_positions(params, q)
    return joints[:5] + offset[:, None] * _directions(q)


def swing_foot(params: RobotParams, q: Q) -> Float[Array, 2]:
    """Swing-foot tip position (x, y) [m] relative to the stance foot (eq. 19, corrected)."""
    return jnp.sum(params.length[:, None] * _directions(q), axis=0)


def swing_foot_height(params: RobotParams, q: Q) -> Float[Array, ""]:
    """Swing-foot height above the stance foot [m]; the guard of the impacts (eq. 40)."""
    return swing_foot(params, q)[1]


def swing_foot_velocity(params: RobotParams, q: Q, qdot: Q) -> Float[Array, 2]:
    """Swing-foot tip velocity [m/s]."""
    return jax.jvp(lambda q_: swing_foot(params, q_), (q,), (qdot,))[1]


def com_position(params: RobotParams, q: Q) -> Float[Array, 2]:
    """Centre of mass of the whole robot [m]."""
    return params.mass @ link_com_positions(params, q) / jnp.sum(params.mass)


def kinetic_energy(params: RobotParams, q: Q, qdot: Q, base_velocity=None) -> Float[Array, ""]:
    """Kinetic energy T [J]; `base_velocity` is the velocity of the stance foot (zero in stance,
    free in the unpinned impact model)."""
    v_links = jax.jvp(lambda q_: link_com_positions(params, q_), (q,), (qdot,))[1]
    if base_velocity is not None:
        v_links = v_links + base_velocity
    a_dot = jnp.cumsum(qdot)
    translational = 0.5 * jnp.sum(params.mass * jnp.sum(v_links**2, axis=-1))
    rotational = 0.5 * jnp.sum(params.inertia * a_dot**2)
    rotor = 0.5 * params.gear_ratio * params.rotor_inertia * jnp.sum(qdot[1:] ** 2)
    return translational + rotational + rotor


def potential_energy(params: RobotParams, q: Q) -> Float[Array, ""]:
    """Potential energy V = g Σ m_i y_ci [J] (eq. 7), zero at the stance-foot height."""
    return params.gravity * params.mass @ link_com_positions(params, q)[:, 1]


def total_energy(params: RobotParams, q: Q, qdot: Q) -> Float[Array, ""]:
    """T + V [J]."""
    return kinetic_energy(params, q, qdot) + potential_energy(params, q)


def mass_matrix_hessian(params: RobotParams, q: Q) -> Float[Array, "5 5"]:
    """Inertia matrix as the Hessian ∂²T/∂q̇² of the kinetic energy (reference form)."""
    return jax.hessian(lambda qd: kinetic_energy(params, q, qd))(jnp.zeros(5))


def dynamics_terms(params: RobotParams, q: Q, qdot: Q):
    """(M(q), C(q, q̇) q̇, G(q)) in one pass over the link Jacobians (see module docstring)."""

    def positions(q_):
        return link_com_positions(params, q_)

    def velocities(q_):
        return jax.jvp(positions, (q_,), (qdot,))[1]

    jac = jax.jacfwd(positions)(q)  # (5 links, 2, 5)
    centripetal = jax.jvp(velocities, (q,), (qdot,))[1]  # J̇ q̇ per link, (5, 2)
    s = jnp.tril(jnp.ones((5, 5)))
    rotor = params.gear_ratio * params.rotor_inertia * jnp.diag(jnp.array([0.0, 1.0, 1.0, 1.0, 1.0]))
    mass = jnp.einsum("i,iak,ial->kl", params.mass, jac, jac) + s.T @ (params.inertia[:, None] * s) + rotor
    bias = jnp.einsum("i,iak,ia->k", params.mass, jac, centripetal)
    grav = params.gravity * jnp.einsum("i,ik->k", params.mass, jac[:, 1, :])
    return mass, bias, grav


def mass_matrix(params: RobotParams, q: Q) -> Float[Array, "5 5"]:
    """Inertia matrix M(q) = ∂²T/∂q̇² (symmetric positive definite)."""
    return dynamics_terms(params, q, jnp.zeros(5))[0]


def gravity_vector(params: RobotParams, q: Q) -> Q:
    """Gravity vector G(q) = ∂V/∂q (eq. 17)."""
    return jax.grad(lambda q_: potential_energy(params, q_))(q)


def bias_forces_lagrangian(params: RobotParams, q: Q, qdot: Q) -> Q:
    """C(q, q̇) q̇ = (∂(M q̇)/∂q) q̇ − ∂T/∂q straight from the Lagrangian (reference form)."""
    momentum_rate = jax.jvp(lambda q_: mass_matrix_hessian(params, q_) @ qdot, (q,), (qdot,))[1]
    return momentum_rate - jax.grad(lambda q_: kinetic_energy(params, q_, qdot))(q)


def bias_forces(params: RobotParams, q: Q, qdot: Q) -> Q:
    """Coriolis and centrifugal forces C(q, q̇) q̇."""
    return dynamics_terms(params, q, qdot)[1]


def coriolis_matrix(params: RobotParams, q: Q, qdot: Q) -> Float[Array, "5 5"]:
    """Christoffel-symbol Coriolis matrix C(q, q̇) (eqs. 15–16), with Ṁ − 2C skew-symmetric."""
    dm = jax.jacfwd(lambda q_: mass_matrix(params, q_))(q)  # dm[k, j, i] = ∂m_kj / ∂q_i
    christoffel = 0.5 * (dm + jnp.swapaxes(dm, 1, 2) - jnp.transpose(dm, (2, 1, 0)))
    return jnp.einsum("kji,i->kj", christoffel, qdot)


def input_matrix() -> Float[Array, "5 4"]:
    """B = [0; I4]: the ankle is passive, q2..q5 are actuated (eq. 18)."""
    return jnp.concatenate([jnp.zeros((1, 4)), jnp.eye(4)], axis=0)


def forward_dynamics(params: RobotParams, q: Q, qdot: Q, torque: Float[Array, 4]) -> Q:
    """Joint accelerations q̈ = M⁻¹ (B u − C q̇ − G)."""
    mass, bias, grav = dynamics_terms(params, q, qdot)
    return jnp.linalg.solve(mass, input_matrix() @ torque - bias - grav)


def stance_foot_force(params: RobotParams, q: Q, qdot: Q, qddot: Q) -> Float[Array, 2]:
    """Ground reaction force (tangential, normal) [N] on the stance foot: m_tot (p̈_c + g e_y)."""

    def com_velocity(q_, qd_):
        return jax.jvp(lambda x: com_position(params, x), (q_,), (qd_,))[1]

    com_acc = jax.jvp(com_velocity, (q, qdot), (qdot, qddot))[1]
    m_tot = jnp.sum(params.mass)
    return m_tot * (com_acc + jnp.array([0.0, params.gravity]))


def angular_momentum(params: RobotParams, q: Q, qdot: Q, point, base_velocity=None) -> Float[Array, ""]:
    """Angular momentum [kg m²/s] about a fixed `point` (x, y) of the frame."""
    r = link_com_positions(params, q) - point
    v = jax.jvp(lambda q_: link_com_positions(params, q_), (q,), (qdot,))[1]
    if base_velocity is not None:
        v = v + base_velocity
    orbital = jnp.sum(params.mass * (r[:, 0] * v[:, 1] - r[:, 1] * v[:, 0]))
    return orbital + jnp.sum(params.inertia * jnp.cumsum(qdot))
