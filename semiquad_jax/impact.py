"""Impact maps and the relabelling of coordinates between stance legs (thesis §3.3, §4.2.3).

Two impact maps are provided:

* :func:`rigid_impact` — the physical default: an instantaneous, inelastic, no-slip impact of
  the swing foot (eqs. 20–30).  The chain is unpinned by adding the position of the old stance
  foot (the base) as two extra coordinates, q_e = (q, p_b), and

      [[M_e, −Jᵀ], [J, 0]] [q̇_e⁺; F] = [M_e q̇_e⁻; 0],     J = ∂p_swing/∂q_e,

  gives the post-impact rates, the base (trailing-foot) velocity and the impulse F on the
  landing foot (tangential, normal).
* :func:`thesis_impact` — the thesis-compatibility map that leaves all joint velocities
  unchanged.  The published gaits are consistent only with it (docs/model.md §4); it is never the
  default.

:func:`relabel` swaps stance and swing legs (eqs. 47–48): θ⁺ = Σ q_i ± π,
q_{2..5}⁺ = −(q_5, q_4, q_3, q_2)⁻, and the same linear map on rates.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from . import model
from .params import RobotParams

__all__ = [
    "extended_mass_matrix",
    "ImpactResult",
    "lift_off_contact",
    "rigid_impact",
    "thesis_impact",
    "impact_map",
    "relabel_matrix",
    "relabel",
    "IMPACT_MODES",
]

IMPACT_MODES = ("rigid", "thesis")


class ImpactResult(NamedTuple):
    """Outcome of an impact, in the pre-impact (old stance) coordinates.

    Attributes:
        qdot: joint rates just after the impact [rad/s].
        trailing_foot_velocity: velocity (x, y) [m/s] of the old stance foot just after impact.
        impulse: impulse (tangential, normal) [N s] on the landing foot.
    """

    qdot: Float[Array, 5]
    trailing_foot_velocity: Float[Array, 2]
    impulse: Float[Array, 2]


def extended_mass_matrix(params: RobotParams, q) -> Float[Array, "7 7"]:
    """The 7×7 mass matrix of the robot with its stance foot free: coordinates (q, the stance
    foot's velocity (x, y)), from the kinetic energy."""

    def energy(qe_dot):
        return model.kinetic_energy(params, q, qe_dot[:5], base_velocity=qe_dot[5:])

    return jax.hessian(energy)(jnp.zeros(7))


def rigid_impact(params: RobotParams, q, qdot) -> ImpactResult:
    """Rigid inelastic no-slip impact of the swing foot (eq. 27)."""
    m_e = extended_mass_matrix(params, q)
    j_swing = jax.jacfwd(lambda q_: model.swing_foot(params, q_))(q)
    jac = jnp.concatenate([j_swing, jnp.eye(2)], axis=1)  # ∂p_swing/∂(q, p_b)
    kkt = jnp.block([[m_e, -jac.T], [jac, jnp.zeros((2, 2))]])
    qe_dot_minus = jnp.concatenate([qdot, jnp.zeros(2)])
    rhs = jnp.concatenate([m_e @ qe_dot_minus, jnp.zeros(2)])
    sol = jnp.linalg.solve(kkt, rhs)
    return ImpactResult(qdot=sol[:5], trailing_foot_velocity=sol[5:7], impulse=sol[7:])


def thesis_impact(params: RobotParams, q, qdot) -> ImpactResult:
    """Velocity-preserving impact of the thesis (compatibility only; not physical).

    The old stance foot's velocity is then that of the swing foot relative to it, mirrored:
    −v_swing, so that the landing foot is at rest; the impulse is reported as zero.
    """
    return ImpactResult(
        qdot=qdot,
        trailing_foot_velocity=-model.swing_foot_velocity(params, q, qdot),
        impulse=jnp.zeros(2),
    )


def lift_off_contact(params: RobotParams, q, qdot):
    """Resolve a lifting foot that would move into the floor (v_y < 0 at lift-off).

    At the start of a lift phase the swing foot is on the floor.  If its velocity points into the
    floor, a rigid floor stops it with an inelastic impulse I at that foot (stance foot fixed):
    q̇⁺ = q̇ + M⁻¹JᵀI.  No slip (J q̇⁺ = 0, both components) where that impulse lies in the
    friction cone (I_n > 0, |I_t| ≤ μ I_n); otherwise only the normal velocity is stopped
    (I_t = 0, a frictionless contact; I_n > 0 always).  The kinetic energy drops by that of the
    velocity jump; the torque law then lifts the foot.  With v_y ≥ 0 the rates are unchanged.
    The single-foot impact models (:func:`rigid_impact`) assume the trailing foot lifts off; this
    is the complementary case of the rigid contact, applied once at the phase start (the model has
    no double-support phase).

    Returns:
        (q̇⁺, the swing-foot impulse (tangential, normal) [N s], whether the contact acted).
    """
    j_swing = jax.jacfwd(lambda q_: model.swing_foot(params, q_))(q)
    m = model.mass_matrix(params, q)
    m_inv_jt = jnp.linalg.solve(m, j_swing.T)
    v = j_swing @ qdot
    stick = -jnp.linalg.solve(j_swing @ m_inv_jt, v)
    normal = jnp.stack([0.0, -v[1] / (j_swing[1] @ m_inv_jt[:, 1])])
    in_cone = (stick[1] > 0) & (jnp.abs(stick[0]) <= params.friction * stick[1])
    impulse = jnp.where(in_cone, stick, normal)
    acts = v[1] < 0.0
    return jnp.where(acts, qdot + m_inv_jt @ impulse, qdot), jnp.where(acts, impulse, 0.0), acts


def impact_map(mode: str):
    """The impact function for `mode` ∈ {"rigid", "thesis"}."""
    if mode == "rigid":
        return rigid_impact
    if mode == "thesis":
        return thesis_impact
    raise ValueError(f"`impact` must be one of {IMPACT_MODES}, got {mode!r}")


def relabel_matrix() -> Float[Array, "5 5"]:
    """The linear part of F²⁻³ and F⁴⁻¹ (eqs. 47–48)."""
    return jnp.block([[jnp.ones((1, 5))], [jnp.zeros((4, 1)), -jnp.eye(4)[::-1]]])


def relabel(q, qdot, sign):
    """Swap stance and swing legs: `sign` = +1 after the front-foot impact (F²⁻³, +π),
    −1 after the hind-foot impact (F⁴⁻¹, −π)."""
    r = relabel_matrix()
    q_new = r @ q + jnp.array([sign * jnp.pi, 0.0, 0.0, 0.0, 0.0])
    return q_new, r @ qdot
