"""A batched safeguarded PHR augmented-Lagrangian solver in JAX (docs/model.md §12).

For min f(z) s.t. h(z) = 0, g(z) ≤ 0 (rows scaled to O(1)), each member minimises

    L(z) = f + ρ/2 Σ (h + λ/ρ)² + ρ/2 Σ max(0, g + μ/ρ)²

with a damped Gauss–Newton / Levenberg–Marquardt inner solve (ρ JᵀJ over the equalities and
the active inequalities from one forward-mode Jacobian of (f, h, g), plus a damping δ·max diag;
several damping values tried per iteration, the first that lowers L taken), then updates
(ALGENCAN style)

    λ ← λ + ρh,   μ ← max(0, μ + ρg),   ρ ← 10ρ  when max(‖h‖∞, ‖g₊‖∞, ‖min(−g, μ/ρ)‖∞)
    did not fall below half its previous value,

with ρ capped at `rho_max`, the multipliers safeguarded (clipped to ±`multiplier_max`, reset to 0
when non-finite) and the inner tolerance tightened ×0.1 per outer step.  Members that converged
(feasibility and complementarity ≤ `tol`, inner stationarity ≤ `stationarity_tol`) or failed
(non-finite values; ρ at its cap without progress; the outer-iteration limit) are masked: their
state no longer changes.

The shape follows optimistix: :meth:`ALSolver.init` makes a small state pytree of one member,
:meth:`ALSolver.step` is one outer iteration, :meth:`ALSolver.terminate` says whether it is done;
``batched_step`` is the jitted vmap the driver (:mod:`.search`) iterates, checkpoints and reports.
Everything is float64.
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = ["ALSettings", "ALState", "ALSolver", "ALStatus", "largest_violation", "phr_update"]


class ALStatus(enum.IntEnum):
    RUNNING = 0
    CONVERGED = 1
    MAX_ITERATIONS = 2
    NOT_FINITE = 3
    STALLED = 4  # ρ at its cap and feasibility no longer improving


@dataclasses.dataclass(frozen=True)
class ALSettings:
    """Settings of :class:`ALSolver`."""

    outer_iterations: int = 10
    inner_iterations: int = 6
    tol: float = 1e-6  # feasibility and complementarity (scaled rows)
    stationarity_tol: float = 1e-3  # ‖∇L‖∞ / max(1, ρ)
    inner_tol0: float = 1e-2
    rho0: float | None = None  # None: 10·max(1, |f|)/max(1, ½(‖h‖² + ‖g₊‖²))
    rho_min: float = 1.0
    rho_max: float = 1e8
    multiplier_max: float = 1e6
    damping0: float = 1e-3
    step_max: float = 2.0  # largest ‖Δz‖∞ per inner step

    def __post_init__(self):
        if self.outer_iterations < 1 or self.inner_iterations < 1:
            raise ValueError(
                f"`outer_iterations` and `inner_iterations` must be >= 1, got "
                f"{self.outer_iterations}, {self.inner_iterations}"
            )
        if not (0 < self.tol < 1 and self.rho_max > 0):
            raise ValueError(f"`tol` must be in (0, 1) and `rho_max` > 0, got {self.tol}, {self.rho_max}")


class ALState(NamedTuple):
    z: jax.Array
    lam: jax.Array
    mu: jax.Array
    rho: jax.Array
    damping: jax.Array
    inner_tol: jax.Array
    previous: jax.Array  # max(feasibility, complementarity) at the last outer update
    feasibility: jax.Array
    complementarity: jax.Array
    stationarity: jax.Array
    f: jax.Array
    outer: jax.Array
    status: jax.Array
    binding: jax.Array  # index into [h rows, g rows] of the largest violation


def largest_violation(h, g):
    """max(‖h‖∞, max g₊) of scaled rows (0 without rows): how far from feasible a point is."""
    return jnp.maximum(jnp.max(jnp.abs(h), initial=0.0), jnp.max(jnp.maximum(g, 0.0), initial=0.0))


def phr_update(h, g, lam, mu, rho, previous, rho_max: float, multiplier_max: float):
    """One PHR multiplier and penalty update (the rules of the module docstring).

    Returns (λ, μ, ρ, measure) with measure = max(‖h‖∞, ‖g₊‖∞, ‖min(−g, μ/ρ)‖∞) taken with
    the multipliers before the update."""
    feas = largest_violation(h, g)
    compl = jnp.max(jnp.abs(jnp.minimum(-g, mu / rho)), initial=0.0)
    measure = jnp.maximum(feas, compl)
    lam_new = jnp.clip(lam + rho * h, -multiplier_max, multiplier_max)
    mu_new = jnp.clip(jnp.maximum(0.0, mu + rho * g), 0.0, multiplier_max)
    lam_new = jnp.where(jnp.isfinite(lam_new), lam_new, 0.0)
    mu_new = jnp.where(jnp.isfinite(mu_new), mu_new, 0.0)
    rho_new = jnp.where(measure > 0.5 * previous, jnp.minimum(10.0 * rho, rho_max), rho)
    return lam_new, mu_new, rho_new, measure


class ALSolver:
    """The solver for one member (vmap it).

    Arguments:
        fun: z ↦ (f, h, g), scalar and two vectors; pure and differentiable.
        settings: :class:`ALSettings`.
    """

    def __init__(self, fun: Callable, settings: ALSettings | None = None):
        self.fun = fun
        self.settings = ALSettings() if settings is None else settings

    # ------------------------------------------------------------------ pieces
    def _clean(self, z):
        f, h, g = self.fun(z)
        ok = jnp.isfinite(f) & jnp.all(jnp.isfinite(h)) & jnp.all(jnp.isfinite(g))
        return f, jnp.where(jnp.isfinite(h), h, 1e6), jnp.where(jnp.isfinite(g), g, 1e6), ok

    def _lagrangian(self, z, lam, mu, rho):
        f, h, g, ok = self._clean(z)
        val = (
            f
            + 0.5 * rho * jnp.sum((h + lam / rho) ** 2)
            + 0.5 * rho * jnp.sum(jnp.maximum(0.0, g + mu / rho) ** 2)
        )
        return jnp.where(ok, val, jnp.inf)

    def _inner_step(self, z, lam, mu, rho, damping):
        """One LM iteration of the AL's inner problem. Returns (z, damping, ‖∇L‖∞)."""
        f, h, g = self.fun(z)
        jac_f, jac_h, jac_g = jax.jacfwd(self.fun)(z)  # forward mode: one pass per entry of z
        clean = lambda a: jnp.where(jnp.isfinite(a), a, 0.0)  # noqa: E731
        grad_f, jac_h, jac_g = clean(jac_f), clean(jac_h), clean(jac_g)
        h = jnp.where(jnp.isfinite(h), h, 1e6)
        g = jnp.where(jnp.isfinite(g), g, 1e6)
        shifted_h = h + lam / rho
        shifted_g = g + mu / rho
        active = (shifted_g > 0).astype(z.dtype)
        grad = grad_f + rho * (jac_h.T @ shifted_h) + rho * (jac_g.T @ (active * shifted_g))
        # Gauss–Newton on the penalty terms; the cost enters through its gradient (its curvature
        # is left to the damping: the polish takes care of optimality).
        gn = rho * (jac_h.T @ jac_h) + rho * ((jac_g * active[:, None]).T @ jac_g)
        scale = jnp.maximum(jnp.max(jnp.abs(jnp.diag(gn))), 1.0)
        eye = jnp.eye(z.shape[0])
        l0 = self._lagrangian(z, lam, mu, rho)
        s = self.settings

        def trial(carry, factor):
            z_best, l_best, d_used, done = carry
            d = damping * factor
            dz = -jnp.linalg.solve(gn + d * scale * eye, grad)
            dz = jnp.where(jnp.all(jnp.isfinite(dz)), dz, 0.0)
            dz = dz * jnp.minimum(1.0, s.step_max / jnp.maximum(jnp.max(jnp.abs(dz)), 1e-30))
            z_try = z + dz
            l_try = self._lagrangian(z_try, lam, mu, rho)
            accept = (~done) & (l_try < l_best)
            return (
                jnp.where(accept, z_try, z_best),
                jnp.where(accept, l_try, l_best),
                jnp.where(accept, d, d_used),
                done | accept,
            ), None

        factors = jnp.array([1.0, 10.0, 100.0, 1e3, 1e4, 1e5])
        (z_new, _, d_used, accepted), _ = jax.lax.scan(trial, (z, l0, damping, False), factors)
        damping_new = jnp.where(accepted, jnp.maximum(d_used * 0.3, 1e-12), jnp.minimum(damping * 1e6, 1e6))
        return z_new, damping_new, jnp.max(jnp.abs(grad))

    # ------------------------------------------------------------------ optimistix-like API
    def init(self, z0) -> ALState:
        """State of one member at z0 (ρ0 from the module-docstring rule unless set)."""
        s = self.settings
        z0 = jnp.asarray(z0, dtype=jnp.float64)
        f, h, g, ok = self._clean(z0)
        f = jnp.where(ok, f, 0.0)
        viol = 0.5 * (jnp.sum(h**2) + jnp.sum(jnp.maximum(g, 0.0) ** 2))
        rho0 = 10.0 * jnp.maximum(1.0, jnp.abs(f)) / jnp.maximum(1.0, viol) if s.rho0 is None else s.rho0
        rho0 = jnp.clip(rho0, s.rho_min, s.rho_max)
        feas = largest_violation(h, g)
        return ALState(
            z=z0,
            lam=jnp.zeros_like(h),
            mu=jnp.zeros_like(g),
            rho=jnp.asarray(rho0, dtype=z0.dtype),
            damping=jnp.asarray(s.damping0, dtype=z0.dtype),
            inner_tol=jnp.asarray(s.inner_tol0, dtype=z0.dtype),
            previous=jnp.asarray(jnp.inf, dtype=z0.dtype),
            feasibility=feas,
            complementarity=jnp.asarray(jnp.inf, dtype=z0.dtype),
            stationarity=jnp.asarray(jnp.inf, dtype=z0.dtype),
            f=f,
            # Integer fields with their dtype given (not weakly typed): the state after a step, or
            # one read from a checkpoint, then has the types of this one and the jitted step
            # compiles once per run (a weak type here compiled the whole step a second time).
            outer=jnp.asarray(0, dtype=int),
            status=jnp.asarray(int(ALStatus.RUNNING), dtype=int),
            binding=jnp.asarray(0, dtype=int),
        )

    def terminate(self, state: ALState):
        return state.status != ALStatus.RUNNING

    def step(self, state: ALState) -> ALState:
        """One outer iteration (inner LM solve, then the PHR update); a finished member is unchanged."""
        s = self.settings

        def inner(carry, _):
            z, damping, stat, done = carry
            z_new, d_new, stat_new = self._inner_step(z, state.lam, state.mu, state.rho, damping)
            keep = done
            done = done | (stat_new < state.inner_tol)
            return (
                jnp.where(keep, z, z_new),
                jnp.where(keep, damping, d_new),
                jnp.where(keep, stat, stat_new),
                done,
            ), None

        (z, damping, stat, _), _ = jax.lax.scan(
            inner,
            (state.z, state.damping, jnp.asarray(jnp.inf, state.z.dtype), False),
            None,
            s.inner_iterations,
        )
        f, h, g, ok = self._clean(z)
        lam, mu, rho, measure = phr_update(
            h, g, state.lam, state.mu, state.rho, state.previous, s.rho_max, s.multiplier_max
        )
        feas = largest_violation(h, g)
        compl = jnp.max(jnp.abs(jnp.minimum(-g, mu / rho)), initial=0.0)
        viol = jnp.concatenate([jnp.abs(h), jnp.maximum(g, 0.0)])
        binding = jnp.argmax(jnp.where(feas > s.tol, viol, jnp.concatenate([jnp.zeros_like(h), g + 1.0])))
        outer = state.outer + 1
        converged = (
            ok & (feas <= s.tol) & (compl <= s.tol) & (stat <= s.stationarity_tol * jnp.maximum(1.0, rho))
        )
        stalled = (state.rho >= s.rho_max) & (measure > 0.5 * state.previous)
        status = jnp.where(
            ~ok,
            ALStatus.NOT_FINITE,
            jnp.where(
                converged,
                ALStatus.CONVERGED,
                jnp.where(
                    stalled,
                    ALStatus.STALLED,
                    jnp.where(outer >= s.outer_iterations, ALStatus.MAX_ITERATIONS, ALStatus.RUNNING),
                ),
            ),
        )
        new = ALState(
            z=jnp.where(ok, z, state.z),
            lam=lam,
            mu=mu,
            rho=rho,
            damping=jnp.minimum(damping, 1.0),
            inner_tol=jnp.maximum(state.inner_tol * 0.1, s.stationarity_tol),
            previous=measure,
            feasibility=feas,
            complementarity=compl,
            stationarity=stat,
            f=jnp.where(ok, f, state.f),
            outer=outer,
            status=status.astype(state.status.dtype),
            binding=binding.astype(state.binding.dtype),
        )
        done = self.terminate(state)
        return jax.tree_util.tree_map(lambda old, nw: jnp.where(done, old, nw), state, new)

    def batched(self):
        """(init, step) jitted over a batch (vmap)."""
        return jax.jit(jax.vmap(self.init)), jax.jit(jax.vmap(self.step))
