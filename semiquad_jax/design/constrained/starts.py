"""Stage 1 of the constrained search: the starts.  Each is the best of a number of random draws of
the space by its largest scaled row violation (:func:`screened_starts`, batched on the fast path),
optionally followed by batched Levenberg–Marquardt steps on the rows of every start at once
(:mod:`.feasibility`)."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from ..problem.constraints import largest_violation, make_constraints

__all__ = ["screened_starts", "search_starts"]


def screened_starts(space, problem, keys, draws: int, spread: float = 0.1, chunk: int = 256):
    """Start i is the best of `draws` random draws of `space`
    (:meth:`~..space.DesignSpace.random_start`, keys ``fold_in(keys[i], j)``), the one whose
    largest scaled row violation of `problem` is smallest.  A draw whose ankle dynamics is
    singular somewhere (α crosses zero) has rows of 1e3 and more and leads the solvers nowhere;
    the screen keeps the draws near a well-posed gait.  Returns (x (K, n) physical, score (K,))."""
    from ..fast import chunked_vmap

    def score(key):
        x = space.to_physical(space.random_start(key, spread))
        _, h, g = problem.rows(x)
        worst = largest_violation(h, g)
        return x, jnp.where(jnp.isfinite(worst), worst, jnp.inf)

    k = keys.shape[0]
    sub = jax.vmap(lambda key: jax.vmap(lambda j: jax.random.fold_in(key, j))(jnp.arange(draws)))(keys)
    xs, sc = jax.jit(chunked_vmap(score, chunk))(sub.reshape(k * draws, *keys.shape[1:]))
    xs = np.asarray(xs).reshape(k, draws, -1)
    sc = np.asarray(sc).reshape(k, draws)
    best = np.argmin(sc, axis=1)
    return xs[np.arange(k), best], sc[np.arange(k), best]


def _feasibility_phase(problem, xs, iterations: int):
    """:func:`.feasibility.batched_feasibility` on the screened starts (on one device)."""
    from .feasibility import FeasibilitySettings, batched_feasibility

    x, viol, _ = batched_feasibility(problem, xs, FeasibilitySettings(iterations=iterations))
    return x, viol


def search_starts(space, kind, imposed, params, settings, keys, t0, timings, log):
    """The starts of the search: screened random starts (:func:`screened_starts`, `settings.draws`
    a start), then `settings.feasibility_iterations` batched Levenberg–Marquardt steps on all of
    them; physical x (K, n).  Adds the stage's timings to `timings`."""
    coarse = make_constraints(space, kind, True, imposed, params, settings.ipopt_nodes)
    xs, score = screened_starts(space, coarse, keys, settings.draws, settings.spread)
    timings["screen_s"] = time.perf_counter() - t0
    log(
        f"screened {settings.draws} draws a start: median largest violation of the kept draws {np.median(score):.3g}"
    )
    if settings.feasibility_iterations > 0:
        xs, score = _feasibility_phase(coarse, xs, settings.feasibility_iterations)
        timings["feasibility_s"] = time.perf_counter() - t0 - timings["screen_s"]
        log(
            f"{settings.feasibility_iterations} batched Levenberg–Marquardt steps on every start: median "
            f"largest violation {np.median(score):.3g}"
        )
    return xs
