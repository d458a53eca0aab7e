"""A batched feasibility phase: projected Levenberg–Marquardt on the rows of a
:class:`~..problem.constraints.ConstrainedProblem`, every start at once on the fast path.

For each start it lowers the squared violation of the scaled rows

    φ(x) = ½‖h(x)‖² + ½‖max(0, g(x) + ε)‖²,     lower ≤ x ≤ upper,  x[0] fixed,

(ε a small inward margin) by Gauss–Newton steps (JᵀJ + λ·D) δ = −Jᵀr, with J the rows' exact
forward-mode Jacobian (the equalities and the active inequalities) and D = max diag(JᵀJ)·10⁻³ /
width² (a trust region in box-relative units), several dampings λ tried at once each iteration
and the best trial point taken where it lowers φ (otherwise the next iteration's dampings are
100 times larger), each step clipped into the box.  A fixed number of iterations runs as one
`lax.scan` per member, `vmap`ped and chunked over the batch (:func:`..fast.chunked_vmap`), on one
device (split across two host devices with shard_map, its first call hung).

It brings the screened starts nearer the rows before the per-start solve (SearchSettings's
`feasibility_iterations`; none by default: the elastic method gets through from the screened
starts themselves); on its own it does not reach the rows (most stop with the lift-off rows just
violated, a point that Gauss–Newton steps do not leave).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..problem.constraints import ConstrainedProblem, largest_violation

__all__ = ["FeasibilitySettings", "batched_feasibility", "stacked_rows"]


@dataclasses.dataclass(frozen=True)
class FeasibilitySettings:
    """Settings of :func:`batched_feasibility`."""

    iterations: int = 10
    margin: float = 1e-4  # ε: the inequalities are aimed at g ≤ −ε (scaled rows)
    dampings: tuple = (1e-8, 1e-5, 1e-3, 1e-1, 10.0)  # λ tried at each iteration
    chunk: int = 64  # members per chunk of the batch

    def __post_init__(self):
        if self.iterations < 1:
            raise ValueError(f"`iterations` must be >= 1, got {self.iterations}")
        if not self.margin >= 0:
            raise ValueError(f"`margin` must be >= 0, got {self.margin}")
        if not self.dampings or not min(self.dampings) > 0:
            raise ValueError(f"`dampings` must be positive numbers, got {self.dampings}")


_BIG = 1e3  # a non-finite row counts as this violation (as the polishers' `_clean`)


def stacked_rows(problem: ConstrainedProblem):
    """(rows, rows_and_jacobian) in y = x[1:] with x[0] = `fixed` (the fast path derives θ̇0):
    ``rows(y, fixed)`` the equalities then the inequalities as one vector, and
    ``rows_and_jacobian(y, fixed)`` (∂rows/∂y by forward mode, rows) from one pass."""

    def rows(y, fixed):
        _, h, g = problem.rows(jnp.concatenate([fixed[None], y]))
        return jnp.concatenate([h, g])

    def rows_twice(y, fixed):  # the rows as output and as aux: jacfwd then gives both at once
        c = rows(y, fixed)
        return c, c

    def rows_and_jacobian(y, fixed):
        return jax.jacfwd(rows_twice, has_aux=True)(y, fixed)

    return rows, rows_and_jacobian


def member_solver(problem: ConstrainedProblem, settings: FeasibilitySettings):
    """One member's solve: x0 (physical) → (x, largest scaled violation, φ after each iteration)."""
    lower, upper = jnp.asarray(problem.lower), jnp.asarray(problem.upper)
    eps = settings.margin
    dampings = jnp.asarray(settings.dampings, dtype=float)
    nh = len(problem.h_names)
    rows, rows_and_jacobian = stacked_rows(problem)

    def residual(c):
        c = jnp.where(jnp.isfinite(c), c, _BIG)
        return c.at[nh:].set(jnp.maximum(c[nh:] + eps, 0.0))

    def phi(y, fixed):
        r = residual(rows(y, fixed))
        f = 0.5 * jnp.dot(r, r)
        return jnp.where(jnp.isfinite(f), f, jnp.inf)

    def violation(y, fixed):
        c = rows(y, fixed)
        c = jnp.where(jnp.isfinite(c), c, _BIG)
        return largest_violation(c[:nh], c[nh:])

    def solve(x0):
        x0 = jnp.clip(x0, lower, upper)
        fixed, y0 = x0[0], x0[1:]
        lo, hi = lower[1:], upper[1:]

        def step(carry, _):
            y, f, boost = carry
            jac, c = rows_and_jacobian(y, fixed)
            r = residual(c)
            active = jnp.isfinite(c) & jnp.concatenate([jnp.ones(nh, bool), c[nh:] + eps > 0.0])
            usable = active & jnp.all(jnp.isfinite(jac), axis=1)
            jr = jnp.where(usable[:, None], jac, 0.0)
            a, b = jr.T @ jr, jr.T @ r
            scale = jnp.max(jnp.diag(a)) * 1e-3 / (hi - lo) ** 2 + 1e-300

            def trial(lam):
                delta = jnp.linalg.solve(a + (lam * boost) * jnp.diag(scale), -b)
                yt = jnp.clip(y + jnp.where(jnp.isfinite(delta), delta, 0.0), lo, hi)
                return yt, phi(yt, fixed)

            ys, fs = jax.vmap(trial)(dampings)
            k = jnp.argmin(fs)
            better = fs[k] < f
            boost = jnp.where(better, jnp.maximum(boost / 100.0, 1.0), jnp.minimum(boost * 100.0, 1e8))
            y, f = jnp.where(better, ys[k], y), jnp.where(better, fs[k], f)
            return (y, f, boost), f

        init = (y0, phi(y0, fixed), jnp.asarray(1.0, dtype=y0.dtype))
        (y, _, _), history = jax.lax.scan(step, init, None, length=settings.iterations)
        return jnp.concatenate([fixed[None], y]), violation(y, fixed), history

    return solve


def batched_feasibility(
    problem: ConstrainedProblem, xs, settings: FeasibilitySettings | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`member_solver` on every row of `xs` (physical parameters, (K, n)); returns
    (x (K, n), largest scaled violation (K,), φ after each iteration (K, iterations)).

    Raises:
        ValueError: `xs` has not one column per parameter of the problem.
    """
    from ..fast import chunked_vmap

    settings = FeasibilitySettings() if settings is None else settings
    xs = jnp.atleast_2d(jnp.asarray(xs, dtype=float))
    if xs.ndim != 2 or xs.shape[1] != len(problem.lower):
        raise ValueError(
            f"`xs` must have shape (K, {len(problem.lower)}) (the space's parameters), got {xs.shape}"
        )
    fn = jax.jit(chunked_vmap(member_solver(problem, settings), settings.chunk))
    x, viol, hist = fn(xs)
    return np.asarray(x), np.asarray(viol), np.asarray(hist)
