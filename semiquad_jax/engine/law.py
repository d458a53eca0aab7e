"""A toolkit torque law as a cheap function for a MuJoCo loop: one call per control period.

The toolkit's laws are modules ``law(params, k, curve, t, q, q̇, z) -> u`` (:mod:`semiquad_jax.full`):
k the phase, `curve` its constraint Φ_k, t the time within the phase and z = (θ, θ̇) of the nominal
reduced motion from the phase's nominal start (open loop uses it).  :class:`CompiledLaw` gives
the saturated law and z one RK4 step of the control period on: for the toolkit's own laws in
numpy (:mod:`.fastlaw`, ~35 µs a call on a loaded 2-core machine), for any other law as one jitted
function of a single float64 vector (one dispatch, 250–600 µs a call there: XLA's per-kernel
cost).  The MuJoCo loop holds u constant over the period (zero-order hold).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..gait import PhaseCurve
from ..hybrid import HybridSolution, _reduced_field
from ..params import RobotParams
from .fastlaw import numpy_law, reduced_field

__all__ = ["CompiledLaw", "BACKENDS"]

BACKENDS = ("auto", "numpy", "jax")


class CompiledLaw:
    """u = sat(law(params, k, Φ_k, t, q, q̇, z)) and z advanced over `period` seconds, in numpy
    or jitted (module docstring).

    Arguments:
        law: a torque law of :mod:`semiquad_jax.full` or :mod:`semiquad_jax.control.closed_loop`.
        sol: the nominal reduced solution (effective phase curves, nominal phase starts).
        params: robot parameters (torque limit for the saturation).
        period: control period [s] (the hold time of u, also the RK4 step of z), > 0.
        backend: "numpy" (the toolkit's laws only), "jax", or "auto" (numpy where it can).
    """

    def __init__(self, law, sol: HybridSolution, params: RobotParams, period: float, backend: str = "auto"):
        if not period > 0:
            raise ValueError(f"`period` must be > 0 s, got {period}")
        if backend not in BACKENDS:
            raise ValueError(f"`backend` must be one of {', '.join(BACKENDS)}, got {backend!r}")
        ph = sol.phases
        points, theta_a, theta_b = ph.points, ph.theta_a, ph.theta_b
        limit = float(params.torque_limit)
        self.period = float(period)
        self.theta_start = np.asarray(ph.theta_start, dtype=float)
        self.thetadot_start = np.asarray(ph.thetadot_start, dtype=float)
        self._limit = limit
        self._numpy = None if backend == "jax" else numpy_law(law, sol, params)
        if backend == "numpy" and self._numpy is None:
            raise ValueError(f"`backend` 'numpy' covers the toolkit's laws only, not {type(law).__name__}")
        self.backend = "jax" if self._numpy is None else "numpy"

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
        """(u (4,), z after one period) for phase k at phase time t and toolkit state (q, q̇);
        with the numpy form of a law that does not read z, z is returned as it came."""
        fast = self._numpy
        if fast is not None:
            u = np.minimum(np.maximum(fast(k, t, q, qdot, z), -self._limit), self._limit)
            return u, (self._rk4(k, z) if fast.uses_z else z)
        b = self._buffer
        b[0], b[1], b[2:7], b[7:12], b[12:14] = k, t, q, qdot, z
        out = np.asarray(self._evaluate(b))
        return out[:4], out[4:]

    def _rk4(self, k: int, z) -> np.ndarray:
        """z one control period on along the nominal reduced motion of phase k (numpy)."""
        fast, h = self._numpy, self.period

        def field(zz):
            return np.array([zz[1], reduced_field(fast.dyn, fast.curves, k, zz[0], zz[1])[0]])

        k1 = field(z)
        k2 = field(z + 0.5 * h * k1)
        k3 = field(z + 0.5 * h * k2)
        k4 = field(z + h * k3)
        return z + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
