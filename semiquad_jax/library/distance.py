"""The transverse coordinates of one full-model state with respect to every gait of a library, in
one vmapped call.

For gait g, phase k, the state x = (q, q̇) ∈ R¹⁰ is compared with the point of g's orbit that has
the same stance-ankle angle θ = q₁ (the moving Poincaré section of :mod:`..control.transverse`:
each orbit parametrised by its own θ, no clock time):

    x⊥_g = [θ̇² − Y*_g,k(θ),  q₂..₅ − Φ_g,k(θ),  q̇₂..₅ − Φ′_g,k(θ) θ̇] ∈ R⁹,

with Φ_g,k the phase's effective Bezier constraint and Y*_g,k the nominal θ̇² as a function of θ
(a Hermite table on the orbit's samples, as the feedback law uses,
:func:`~semiquad_jax.control.transverse.transverse_coordinates_table`).  The distance is the
weighted norm d_g = √(x⊥_gᵀ W_g x⊥_g), by default W_g = the Q of gait g's controller.

**Stacking gaits of different shapes.**  A vmap needs equal array shapes, and gaits differ in Bezier
degree and in the number of samples of their transverse model.  Both are padded exactly, so that
every gait of a library goes into one call:

* a curve of degree n is written with the library's highest degree m by degree elevation
  (:func:`~semiquad_jax.bezier.elevate`): the same polynomial, so Φ, Φ′ and x⊥ are unchanged;
* a Y* table of N nodes is extended to the longest table's length by nodes placed beyond its last
  node on the line the Hermite interpolant already continues with there
  (:func:`~semiquad_jax.control.transverse.hermite_speed` extrapolates linearly with the end
  slope); the cubic through two points of a line with the line's slope is the line, so Y*(θ) is
  unchanged everywhere.

Equal results with and without padding are tested (``tests/test_library.py``).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..bezier import elevate
from ..control.transverse import N_PERP, transverse_coordinates_table
from ..gait import PhaseCurve
from ..reduced import alpha_beta_gamma

__all__ = [
    "OrbitTable",
    "OrbitStack",
    "table_from_model",
    "orbit_table",
    "pad_table",
    "stack_orbits",
    "check_weights",
    "transverse_all",
    "distances",
]


class OrbitTable(eqx.Module):
    """What x⊥ needs of one orbit, per phase (axis 0 = phase).

    Attributes:
        theta: θ* at the orbit's samples (4, N).
        y_nodes: Y* = θ̇*² at the samples (4, N).
        y_slope: dY*/dθ at the samples (4, N).
        points, theta_a, theta_b: the effective phase curves (4, 4, n+1), (4,), (4,).
    """

    theta: jax.Array
    y_nodes: jax.Array
    y_slope: jax.Array
    points: jax.Array
    theta_a: jax.Array
    theta_b: jax.Array

    @property
    def samples(self) -> int:
        return int(self.theta.shape[1])

    @property
    def degree(self) -> int:
        return int(self.points.shape[-1]) - 1


def table_from_model(tm) -> OrbitTable:
    """The table of a :class:`~semiquad_jax.control.transverse.TransverseModel` (a controller's)."""
    return OrbitTable(
        jnp.asarray(tm.theta),
        jnp.asarray(tm.thetadot) ** 2,
        jnp.asarray(tm.y_slope),
        jnp.asarray(tm.points),
        jnp.asarray(tm.theta_a),
        jnp.asarray(tm.theta_b),
    )


@eqx.filter_jit
def _slopes(params, points, theta_a, theta_b, theta, y):
    def one(k):
        curve = PhaseCurve(points[k], theta_a[k], theta_b[k])

        def slope(th, y_):
            alpha, beta, gamma = alpha_beta_gamma(params, curve, th)
            return -2.0 * (beta * y_ + gamma) / alpha  # dY/dθ from α θ̈ + β θ̇² + γ = 0

        return jax.vmap(slope)(theta[k], y[k])

    return jnp.stack([one(k) for k in range(4)])


def orbit_table(sol, params=None) -> OrbitTable:
    """The table of a reduced cycle `sol` (simulated with a dense grid, ``SimConfig(grid=N)``): its
    samples uniform in time per phase, as :func:`~semiquad_jax.control.transverse.linearise_orbit`
    takes them, without the linearisation (no controller needed).

    Raises:
        ValueError: `sol` is not a completed cycle, or was simulated without a grid (grid < 4).
    """
    from ..params import RobotParams

    params = RobotParams() if params is None else params
    if int(sol.status) != 0:
        raise ValueError(f"`sol` must be a completed cycle (status 0), got status {int(sol.status)}")
    ph = sol.phases
    if ph.theta_grid.shape[1] < 4:
        raise ValueError(
            f"`sol` must be simulated with a dense grid (SimConfig grid >= 4), got {ph.theta_grid.shape[1]} points"
        )
    y = ph.thetadot_grid**2
    slope = _slopes(params, ph.points, ph.theta_a, ph.theta_b, ph.theta_grid, y)
    return OrbitTable(ph.theta_grid, y, slope, ph.points, ph.theta_a, ph.theta_b)


def pad_table(theta, y, slope, length: int):
    """Rows (…, N) of Hermite nodes extended to `length` ≥ N nodes that leave the interpolant
    unchanged: the new nodes continue past the last node, a mean node spacing apart, on the line
    y_N + s_N (θ − θ_N) that :func:`hermite_speed` extrapolates with there."""
    theta, y, slope = (np.asarray(a, dtype=float) for a in (theta, y, slope))
    n = theta.shape[-1]
    if length < n:
        raise ValueError(f"`length` must be >= the table's {n} nodes, got {length}")
    if length == n:
        return theta, y, slope
    step = (theta[..., -1:] - theta[..., :1]) / (n - 1)  # signed: the nodes' direction
    offsets = step * np.arange(1, length - n + 1)
    last_t, last_y, last_s = theta[..., -1:], y[..., -1:], slope[..., -1:]
    extra_t = last_t + offsets
    extra_y = last_y + last_s * offsets
    extra_s = np.broadcast_to(last_s, extra_t.shape)
    return (
        np.concatenate([theta, extra_t], axis=-1),
        np.concatenate([y, extra_y], axis=-1),
        np.concatenate([slope, extra_s], axis=-1),
    )


class OrbitStack(eqx.Module):
    """The tables of G orbits stacked (axis 0 = gait), padded to one degree and one table length.

    Attributes:
        orbits: an :class:`OrbitTable` whose every array has a leading gait axis: theta, y_nodes,
            y_slope (G, 4, N), points (G, 4, 4, m+1) at the highest degree m, theta_a, theta_b (G, 4).
        weights: W_g of the distance (G, 9, 9).
        ids: the gaits' ids, in stack order (static).
    """

    orbits: OrbitTable
    weights: jax.Array
    ids: tuple = eqx.field(static=True, default=())

    def __len__(self) -> int:
        return int(self.weights.shape[0])


def check_weights(weights, count: int, name: str = "weights") -> np.ndarray:
    """Distance weights as (count, 9, 9): one (9,) diagonal, one (9, 9) matrix, or one per gait
    ((count, 9) diagonals or (count, 9, 9)); each symmetric positive semidefinite and finite.

    Raises:
        ValueError: naming `name`, on another shape, non-finite values, an asymmetric or
            indefinite matrix.
    """
    w = np.asarray(weights, dtype=float)
    if w.shape == (N_PERP,) or w.shape == (count, N_PERP):
        w = np.eye(N_PERP) * w[..., None, :]
    if w.shape == (N_PERP, N_PERP):
        w = np.broadcast_to(w, (count, N_PERP, N_PERP))
    if w.shape != (count, N_PERP, N_PERP):
        raise ValueError(
            f"`{name}` must have shape (9,), (9, 9), ({count}, 9) or ({count}, 9, 9), got {np.shape(weights)}"
        )
    if not np.all(np.isfinite(w)):
        raise ValueError(f"`{name}` must be finite")
    if not np.allclose(w, np.swapaxes(w, -1, -2), rtol=1e-12, atol=1e-12 * max(1.0, np.abs(w).max())):
        raise ValueError(f"`{name}` must be symmetric")
    low = np.linalg.eigvalsh(w).min(axis=-1)
    scale = np.abs(w).max(axis=(-1, -2))
    if np.any(low < -1e-12 * np.maximum(scale, 1.0)):
        raise ValueError(f"`{name}` must be positive semidefinite (smallest eigenvalue {low.min():.3g})")
    return np.array(w)


def stack_orbits(tables, weights=None, ids=None) -> OrbitStack:
    """Stack orbit tables (:class:`OrbitTable`) into one :class:`OrbitStack`: every curve elevated
    to the highest degree among them, every table padded to the longest (:func:`pad_table`).

    Arguments:
        tables: one OrbitTable per gait (at least one).
        weights: the distance weights (:func:`check_weights`; default the identity for each gait).
        ids: names of the gaits (default "0", "1", …).

    Raises:
        ValueError: no tables, ids of the wrong count, or bad weights.
    """
    tables = list(tables)
    if not tables:
        raise ValueError("`tables` is empty: stack at least one orbit")
    ids = tuple(str(i) for i in range(len(tables))) if ids is None else tuple(str(i) for i in ids)
    if len(ids) != len(tables):
        raise ValueError(f"`ids` must name each of the {len(tables)} tables, got {len(ids)}")
    degree = max(t.degree for t in tables)
    length = max(t.samples for t in tables)
    rows = [pad_table(t.theta, t.y_nodes, t.y_slope, length) for t in tables]
    w = check_weights(np.ones(N_PERP) if weights is None else weights, len(tables))
    orbits = OrbitTable(
        theta=jnp.asarray(np.stack([r[0] for r in rows])),
        y_nodes=jnp.asarray(np.stack([r[1] for r in rows])),
        y_slope=jnp.asarray(np.stack([r[2] for r in rows])),
        points=jnp.stack([elevate(t.points, degree) for t in tables]),
        theta_a=jnp.stack([jnp.asarray(t.theta_a) for t in tables]),
        theta_b=jnp.stack([jnp.asarray(t.theta_b) for t in tables]),
    )
    return OrbitStack(orbits, jnp.asarray(w), ids)


def _coordinates(orbit: OrbitTable, x, k):
    curve = PhaseCurve(orbit.points[k], orbit.theta_a[k], orbit.theta_b[k])
    return transverse_coordinates_table(curve, orbit.theta[k], orbit.y_nodes[k], orbit.y_slope[k], x)


def transverse_all(stack: OrbitStack, x, k=0):
    """x⊥ (G, 9) of the full state `x` (10,) in phase `k` (0..3, may be traced) against every
    orbit of `stack`: one vmap over the gaits."""
    x = jnp.asarray(x, dtype=float)
    return jax.vmap(_coordinates, in_axes=(0, None, None))(stack.orbits, x, k)


@eqx.filter_jit
def distances(stack: OrbitStack, x, k=0, weights=None):
    """(x⊥ (G, 9), d (G,)) of the full state `x` in phase `k` against every orbit of `stack`, with
    d_g = √(x⊥_gᵀ W_g x⊥_g); W = `weights` (G, 9, 9) if given (:func:`check_weights` makes one),
    else the stack's.  Compiled once per stack shape; `k` is traced (one compile for all phases)."""
    xp = transverse_all(stack, x, jnp.asarray(k))
    w = stack.weights if weights is None else jnp.asarray(weights)
    quad = jnp.einsum("gi,gij,gj->g", xp, w, xp)
    return xp, jnp.sqrt(jnp.maximum(quad, 0.0))
