"""A toolkit torque law as a cheap function for a MuJoCo loop: one jitted call per control period.

The toolkit's laws are modules ``law(params, k, curve, t, q, q̇, z) -> u`` (:mod:`semiquad_jax.full`):
k the phase, `curve` its constraint Φ_k, t the time within the phase and z = (θ, θ̇) of the nominal
reduced motion from the phase's nominal start (open loop uses it).  :class:`CompiledLaw` packs the
law, the saturation and one RK4 step of z over the control period into one jitted function of a
single float64 vector, so that a call costs one dispatch (tens of µs on a CPU) instead of the
several a pytree call would; the MuJoCo loop holds u constant over the period (zero-order hold).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..gait import PhaseCurve
from ..hybrid import HybridSolution, _reduced_field
from ..params import RobotParams

__all__ = ["CompiledLaw"]


class CompiledLaw:
    """u = sat(law(params, k, Φ_k, t, q, q̇, z)) and z advanced over `period` seconds, jitted.

    Arguments:
        law: a torque law of :mod:`semiquad_jax.full` or :mod:`semiquad_jax.control.closed_loop`.
        sol: the nominal reduced solution (effective phase curves, nominal phase starts).
        params: robot parameters (torque limit for the saturation).
        period: control period [s] (the hold time of u, also the RK4 step of z), > 0.
    """

    def __init__(self, law, sol: HybridSolution, params: RobotParams, period: float):
        if not period > 0:
            raise ValueError(f"`period` must be > 0 s, got {period}")
        ph = sol.phases
        points, theta_a, theta_b = ph.points, ph.theta_a, ph.theta_b
        limit = float(params.torque_limit)
        self.period = float(period)
        self.theta_start = np.asarray(ph.theta_start, dtype=float)
        self.thetadot_start = np.asarray(ph.thetadot_start, dtype=float)

        def evaluate(packed):
            k = packed[0].astype(jnp.int32)
            t, q, qdot, z = packed[1], packed[2:7], packed[7:12], packed[12:14]
            curve = PhaseCurve(points[k], theta_a[k], theta_b[k])
            u = jnp.clip(law(params, k, curve, t, q, qdot, z), -limit, limit)

            def field(zz):
                return jnp.stack([zz[1], _reduced_field(params, curve, zz[0], zz[1])[0]])

            h = self.period
            k1 = field(z)
            k2 = field(z + 0.5 * h * k1)
            k3 = field(z + 0.5 * h * k2)
            k4 = field(z + h * k3)
            z_next = z + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            return jnp.concatenate([u, z_next])

        self._evaluate = jax.jit(evaluate)
        self._buffer = np.zeros(14)

    def nominal_start(self, k: int) -> np.ndarray:
        """z = (θ, θ̇) at the nominal start of phase k."""
        return np.array([self.theta_start[k], self.thetadot_start[k]])

    def __call__(self, k: int, t: float, q, qdot, z) -> tuple[np.ndarray, np.ndarray]:
        """(u (4,), z after one period) for phase k at phase time t and toolkit state (q, q̇)."""
        b = self._buffer
        b[0], b[1], b[2:7], b[7:12], b[12:14] = k, t, q, qdot, z
        out = np.asarray(self._evaluate(b))
        return out[:4], out[4:]
