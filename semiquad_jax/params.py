"""Physical parameters of the SemiQuad (thesis Table 1).

The robot is a planar chain of five rigid links: link 1 is the stance shank (its
foot is the passive ankle, coordinate q1 = θ), link 2 the stance thigh, link 3 the
body, link 4 the swing thigh and link 5 the swing shank.  Both legs are identical,
so one parameter set and one model serve both stance legs (docs/model.md §2).
"""

from __future__ import annotations

import equinox as eqx
import jax
import numpy as np
from jaxtyping import Array, Float

__all__ = ["RobotParams"]


def _to_array(value):
    """Keep JAX arrays (and tracers) as they are; turn Python data into float64 numpy arrays."""
    if isinstance(value, jax.Array):
        return value
    return np.asarray(value, dtype=np.float64)


def _is_traced(*values) -> bool:
    return any(isinstance(v, jax.core.Tracer) for v in values)


def _as_vector(value, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (5,):
        raise ValueError(f"`{name}` must have 5 entries (one per link), got shape {arr.shape}")
    return arr


class RobotParams(eqx.Module):
    """Immutable physical parameters of the SemiQuad, SI units.

    Arguments:
        mass: link masses m_i [kg], each > 0. Default Table 1.
        length: link lengths l_i [m], each > 0.
        com: centre-of-mass offsets s_i [m], 0 ≤ s_i ≤ l_i. The centre of mass of links 1–3
            lies at l_i − s_i from the proximal joint, that of links 4–5 at s_i (Appendix C).
        inertia: link moments of inertia about the centre of mass I_i [kg m²], each ≥ 0.
        gravity: g [m/s²], > 0.
        rotor_inertia: motor rotor inertia I_m [kg m²] of the four actuated joints, ≥ 0.
            The thesis gives no value; default 0.
        gear_ratio: gear ratio N ≥ 1 entering the rotor energy ½ N I_m q̇_j² (Appendix C).
        torque_limit: actuator limit |τ_j| ≤ torque_limit [N m], > 0.
        friction: Coulomb friction coefficient μ at the feet, > 0.
    """

    mass: Float[Array, 5] = eqx.field(converter=_to_array, default=(0.40, 3.21, 6.618, 3.21, 0.40))
    length: Float[Array, 5] = eqx.field(converter=_to_array, default=(0.15, 0.15, 0.375, 0.15, 0.15))
    com: Float[Array, 5] = eqx.field(converter=_to_array, default=(0.083, 0.139, 0.1875, 0.139, 0.083))
    inertia: Float[Array, 5] = eqx.field(
        converter=_to_array, default=(0.0034, 0.0043, 0.3157, 0.0043, 0.0034)
    )
    gravity: float = 9.81
    rotor_inertia: float = 0.0
    gear_ratio: float = 1.0
    torque_limit: float = 40.0
    friction: float = 0.7

    def __check_init__(self):
        if _is_traced(self.mass, self.length, self.com, self.inertia):
            return  # built inside a transformation: validated where it was made concrete
        m = _as_vector(self.mass, "mass")
        ell = _as_vector(self.length, "length")
        s = _as_vector(self.com, "com")
        inertia = _as_vector(self.inertia, "inertia")
        if np.any(m <= 0):
            raise ValueError(f"`mass` must be > 0 for every link, got {m.tolist()}")
        if np.any(ell <= 0):
            raise ValueError(f"`length` must be > 0 for every link, got {ell.tolist()}")
        if np.any(s < 0) or np.any(s > ell):
            raise ValueError(f"`com` must satisfy 0 <= s_i <= l_i, got s={s.tolist()}, l={ell.tolist()}")
        if np.any(inertia < 0):
            raise ValueError(f"`inertia` must be >= 0 for every link, got {inertia.tolist()}")
        for name, lo, strict in (
            ("gravity", 0.0, True),
            ("rotor_inertia", 0.0, False),
            ("torque_limit", 0.0, True),
            ("friction", 0.0, True),
        ):
            v = float(getattr(self, name))
            if not np.isfinite(v) or (v <= lo if strict else v < lo):
                raise ValueError(f"`{name}` must be {'>' if strict else '>='} {lo}, got {v}")
        if not float(self.gear_ratio) >= 1.0:
            raise ValueError(f"`gear_ratio` must be >= 1, got {self.gear_ratio}")

    @property
    def total_mass(self) -> float:
        """Total mass Σ m_i [kg] (13.838 kg for Table 1)."""
        return float(np.sum(np.asarray(self.mass)))

    @property
    def leg_length(self) -> float:
        """Leg length l1 + l2 [m], used by the Froude number."""
        ell = np.asarray(self.length)
        return float(ell[0] + ell[1])
