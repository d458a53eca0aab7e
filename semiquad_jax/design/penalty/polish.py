"""The penalty search's polish: damped minimum-norm Gauss–Newton on the fast path's equality
residuals r(z) = [periodicity, stop_residual_3] of every member (vmap),
Δz = −Jᵀ(JJᵀ + λI)⁻¹ r with backtracking, until ‖r‖∞ < `tol`."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ...params import RobotParams
from ..space import DesignSpace

__all__ = ["polish_periodicity"]


def _fast_residual(space, params, nodes):

    def residual(z):
        f = space.cycle(space.to_gait(z), params, nodes)
        r = jnp.stack([f["periodicity"], f["stop_residual_3"]])
        return jnp.where(jnp.isfinite(r), r, 1e3)

    return residual


def polish_periodicity(
    space: DesignSpace, zs, params=None, iterations=20, tol=1e-12, damping=1e-14, nodes: int = 33
):
    """Damped minimum-norm Gauss–Newton on the fast path's [periodicity, stop_residual_3], per
    member (vmap).  A step that increases the residual is halved (up to 6 times) and otherwise
    rejected.  Returns (z, residual ∞-norm)."""
    params = RobotParams() if params is None else params
    residual = _fast_residual(space, params, nodes)

    def member(z):
        def body(carry, _):
            z, r = carry
            jac = jax.jacfwd(residual)(z)
            jac = jnp.where(jnp.isfinite(jac), jac, 0.0)
            gram = jac @ jac.T + damping * jnp.eye(2)
            dz = -jac.T @ jnp.linalg.solve(gram, r)
            dz = jnp.where(jnp.all(jnp.isfinite(dz)), dz, 0.0)
            # Cap the step: the linearisation is only local.
            dz = dz * jnp.minimum(1.0, 1.0 / jnp.maximum(jnp.max(jnp.abs(dz)), 1e-30))
            norm = jnp.max(jnp.abs(r))

            def try_step(c, scale):
                z_best, r_best, n_best, done = c
                z_try = z + scale * dz
                r_try = residual(z_try)
                n_try = jnp.max(jnp.abs(r_try))
                accept = (~done) & (n_try < n_best)
                return (
                    jnp.where(accept, z_try, z_best),
                    jnp.where(accept, r_try, r_best),
                    jnp.where(accept, n_try, n_best),
                    done | accept,
                ), None

            converged = norm < tol
            (z_new, r_new, _, _), _ = jax.lax.scan(
                try_step, (z, r, jnp.where(converged, -1.0, norm), converged), 0.5 ** jnp.arange(7.0)
            )
            return (z_new, r_new), None

        (z, r), _ = jax.lax.scan(body, (z, residual(z)), None, iterations)
        return z, jnp.max(jnp.abs(r))

    return jax.jit(jax.vmap(member))(zs)
