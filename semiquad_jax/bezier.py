"""Bezier curves in the standard Bernstein basis (thesis eq. 52, typo corrected).

A curve of degree n over the interval [θa, θb] with control points P_0..P_n is

    Φ(θ) = Σ_i C(n, i) (1 − s)^(n−i) s^i P_i,        s = (θ − θa) / (θb − θa).

θb < θa is allowed (phases 3 and 4 run with decreasing θ); s outside [0, 1]
extrapolates the polynomial, which the phase-1/3 convention of docs/model.md §3 needs.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["bernstein", "bezier", "bezier_derivative_points", "elevate", "reparametrise"]


def bernstein(degree: int, s: Float[Array, ""]) -> Float[Array, " n+1"]:
    """Bernstein basis values b_i(s) = C(n, i) (1 − s)^(n−i) s^i, i = 0..n."""
    # Python-int powers (lax.integer_pow): an array exponent would give NaN derivatives at
    # s = 0 and s = 1 (0 · 0⁻¹), exactly where every phase starts and ends.
    return jnp.stack([math.comb(degree, k) * (1.0 - s) ** (degree - k) * s**k for k in range(degree + 1)])


def bezier_derivative_points(points: Float[Array, "... n+1"]) -> Float[Array, "... n"]:
    """Control points of d/ds of a Bezier curve: n (P_{i+1} − P_i)."""
    degree = points.shape[-1] - 1
    return degree * (points[..., 1:] - points[..., :-1])


def elevate(points: Float[Array, "... n+1"], degree: int) -> Float[Array, "... m+1"]:
    """Control points of the same curve written with degree `degree` ≥ n (exact degree elevation).

    One step n → n + 1: Q_i = (i/(n+1)) P_{i−1} + (1 − i/(n+1)) P_i, i = 0..n+1; the curve, and
    so every derivative, is unchanged.  Each new point is a convex combination of old ones.

    Raises:
        ValueError: `degree` below the curve's degree.
    """
    n = points.shape[-1] - 1
    if int(degree) < n:
        raise ValueError(f"`degree` must be >= the curve's degree {n}, got {degree}")
    p = jnp.asarray(points)
    for m in range(n, int(degree)):  # m → m + 1
        a = jnp.arange(1, m + 1) / (m + 1)
        inner = a * p[..., :-1] + (1.0 - a) * p[..., 1:]
        p = jnp.concatenate([p[..., :1], inner, p[..., -1:]], axis=-1)
    return p


def reparametrise(points: Float[Array, "... n+1"], u0, u1) -> Float[Array, "... n+1"]:
    """Control points of the same polynomial over s ∈ [u0, u1] instead of [0, 1] (u0 ≠ u1; either
    may lie outside [0, 1], which extrapolates): the new curve at s′ is the old one at
    u0 + s′(u1 − u0).  Exact, by blossoming: Q_i = f(u0, …, u0, u1, …, u1) with n − i
    arguments u0 and i arguments u1, each blossom value a de Casteljau run with one parameter
    per level.  Used to move a lift phase's interval end to its actual stop point.
    """
    p = jnp.asarray(points)
    n = p.shape[-1] - 1
    columns = []
    for i in range(n + 1):
        level = p
        for t in (u0,) * (n - i) + (u1,) * i:
            level = (1.0 - t) * level[..., :-1] + t * level[..., 1:]
        columns.append(level[..., 0])
    return jnp.stack(columns, axis=-1)


def bezier(
    points: Float[Array, "j n+1"], theta_a, theta_b, theta
) -> tuple[Float[Array, " j"], Float[Array, " j"], Float[Array, " j"]]:
    """Value, first and second θ-derivative of a Bezier curve.

    Arguments:
        points: control points, one row per joint, degree = columns − 1 (≥ 2 in gaits; ≥ 0 here).
        theta_a, theta_b: interval ends (θa ≠ θb).
        theta: where to evaluate.

    Returns:
        (Φ(θ), Φ′(θ), Φ″(θ)), each with one entry per row of `points`.
    """
    degree = points.shape[-1] - 1
    width = theta_b - theta_a
    s = (theta - theta_a) / width
    value = points @ bernstein(degree, s)
    if degree >= 1:
        d1 = bezier_derivative_points(points)
        first = (d1 @ bernstein(degree - 1, s)) / width
    else:
        first = jnp.zeros(points.shape[:-1])
    if degree >= 2:
        d2 = bezier_derivative_points(bezier_derivative_points(points))
        second = (d2 @ bernstein(degree - 2, s)) / width**2
    else:
        second = jnp.zeros(points.shape[:-1])
    return value, first, second
