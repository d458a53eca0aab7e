"""The switching supervisor's decision rule, as pure functions (jit-able, no state of their own).

At a decision point (an impact, optionally a phase boundary) the supervisor knows, per gait g of
the library, the state's transverse coordinates x⊥_g and weighted distance d_g
(:func:`.distance.distances`) and, where the gait was measured, its basin: the half-widths of the
initial errors its closed loop survives (``semiquad robustness``).  The rule (:func:`decide`):

1. the current gait's basin holds the state: stay;
2. else some gait's basin holds it: switch to the nearest (smallest d) of those;
3. else the nearest orbit, but a switch away from the current gait needs its distance to be below
   (1 − hysteresis) times the current one's (so that two nearly equidistant orbits do not chatter).

**What "the basin holds the state" means here** (:func:`basin_errors`, :func:`inside_basins`).  A
basin is measured as additive errors of the full state at the gait's nominal start (start of
phase 1: ``semiquad robustness`` adds them to (q, q̇)).  The state is compared with each orbit on
the moving section, at its own θ: the error is δx = x − x*_g(θ), x*_g(θ) = (θ, Φ(θ), θ̇*, Φ′(θ)θ̇*)
the orbit's point of that θ with θ̇* = ±√Y*_g(θ) (the phase's direction), so δθ = 0 and the other
nine entries are the basin's axes q2..q5, thetadot, dq2..dq5 (AXIS_COMPONENT).  At the start of
phase 1 at the orbit's own θ0 they are exactly the errors the basin was measured in; elsewhere
they are the same errors on the moving section, an approximation of the basin.  An axis the
robustness grid did not measure is bounded by `unmeasured` (default: unbounded, i.e. only measured
axes count); the floor axis is a property of the ground, not of the state, and is not used.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..control.transverse import hermite_speed
from ..full import ERROR_NAMES
from ..gait import PHASE_DIRECTION, PhaseCurve
from .distance import distances

__all__ = [
    "AXIS_COMPONENT",
    "REASONS",
    "basin_bounds",
    "basin_errors",
    "inside_basins",
    "decide",
    "supervise",
]

# Robustness-grid axis -> component of the basin-error vector (basin_errors): full.ERROR_NAMES
# without θ (zero on the moving section).
AXIS_COMPONENT = {name: i for i, name in enumerate(ERROR_NAMES[1:])}
# Absolute slack of the basin test [rad, rad/s]: the rounding of a robustness grid's points.
GRID_ROUNDING = 1e-9
REASONS = (
    "inside the current gait's basin",
    "inside another gait's basin (the nearest such)",
    "no basin holds the state: the nearest orbit, beyond the hysteresis",
    "no basin holds the state: the current orbit is the nearest",
    "no basin holds the state: a nearer orbit, but within the hysteresis",
    "commanded speed: the gait nearest it among those whose basin holds the state",
)


def basin_bounds(basins, unmeasured: float = np.inf):
    """(lower (G, 9), upper (G, 9), known (G,)) from per-gait basins (each None or a dict with
    ``half_widths`` {axis: {minus, plus}}, as the library index stores it).  Axes of AXIS_COMPONENT
    get the measured half-widths, the other components ±`unmeasured`; `known` is False for a gait
    without a basin (it then holds no state).  A side that is None counts as 0.

    Raises:
        ValueError: `unmeasured` negative or NaN.
    """
    if not (float(unmeasured) >= 0.0):
        raise ValueError(f"`unmeasured` must be >= 0, got {unmeasured}")
    basins = list(basins)
    lower = np.full((len(basins), 9), -float(unmeasured))
    upper = np.full((len(basins), 9), float(unmeasured))
    known = np.zeros(len(basins), dtype=bool)
    for g, basin in enumerate(basins):
        hws = (basin or {}).get("half_widths") or {}
        measured = {a: hw for a, hw in hws.items() if a in AXIS_COMPONENT}
        if not measured:
            continue
        known[g] = True
        for axis, hw in measured.items():
            j = AXIS_COMPONENT[axis]
            lower[g, j] = min(0.0, float(hw.get("minus") or 0.0))
            upper[g, j] = max(0.0, float(hw.get("plus") or 0.0))
    return lower, upper, known


def _orbit_error(orbit, x, k):
    curve = PhaseCurve(orbit.points[k], orbit.theta_a[k], orbit.theta_b[k])
    phi, dphi, _ = curve(x[0])
    y_star = hermite_speed(orbit.theta[k], orbit.y_nodes[k], orbit.y_slope[k], x[0])
    rate = jnp.asarray(PHASE_DIRECTION)[k] * jnp.sqrt(jnp.maximum(y_star, 0.0))
    return jnp.concatenate([x[1:5] - phi, jnp.reshape(x[5] - rate, (1,)), x[6:] - dphi * rate])


def basin_errors(stack, x, k=0):
    """The state's errors in the basin's axes against each orbit of `stack` (G, 9): x − x*_g(θ)
    without its θ entry, ordered as AXIS_COMPONENT (module docstring).  One vmap over the gaits."""
    x = jnp.asarray(x, dtype=float)
    return jax.vmap(_orbit_error, in_axes=(0, None, None))(stack.orbits, x, jnp.asarray(k))


def inside_basins(errors, lower, upper, known, margin: float = 0.0):
    """(G,) bool: gait g's basin holds the state, every component of `errors` (G, 9) within
    [(1 − margin)·lower, (1 − margin)·upper]; `margin` in [0, 1) shrinks the basins (a safety
    factor for the approximation of the module docstring).  The bounds are widened by
    GRID_ROUNDING: a half-width is a grid point written by floating-point arithmetic
    (0.4999999999999999 for the grid point 0.5), and an error at that grid point was measured."""
    scale = 1.0 - margin
    ok = (errors >= scale * lower - GRID_ROUNDING) & (errors <= scale * upper + GRID_ROUNDING)
    return jnp.all(ok, axis=-1) & known


def decide(d, inside, current, hysteresis: float = 0.2):
    """(the gait to use (index), the reason (index into REASONS)) from the distances `d` (G,), the
    basins that hold the state `inside` (G,) and the gait in use `current` (module docstring).
    Non-finite distances count as infinitely far.  Jit-able: every argument may be traced.

    Raises:
        ValueError: a concrete `hysteresis` outside [0, 1).
    """
    if isinstance(hysteresis, int | float) and not 0.0 <= hysteresis < 1.0:
        raise ValueError(f"`hysteresis` must be in [0, 1), got {hysteresis}")
    d = jnp.where(jnp.isfinite(d), d, jnp.inf)
    current = jnp.asarray(current)
    held = jnp.argmin(jnp.where(inside, d, jnp.inf))
    nearest = jnp.argmin(d)
    switch = d[nearest] < (1.0 - hysteresis) * d[current]
    far_choice = jnp.where(switch, nearest, current)
    far_reason = jnp.where(nearest == current, 3, jnp.where(switch, 2, 4))
    choice = jnp.where(inside[current], current, jnp.where(jnp.any(inside), held, far_choice))
    reason = jnp.where(inside[current], 0, jnp.where(jnp.any(inside), 1, far_reason))
    return choice, reason


@eqx.filter_jit
def supervise(stack, x, k, current, lower, upper, known, hysteresis=0.2, margin=0.0):
    """One decision: the distances of the full state `x` in phase `k` to every orbit of `stack`
    (:func:`.distance.distances`), the basins that hold it and :func:`decide`, compiled as one
    function.  Returns (choice, reason, d (G,), inside (G,))."""
    _, d = distances(stack, x, k)
    inside = inside_basins(basin_errors(stack, x, k), lower, upper, known, margin)
    choice, reason = decide(d, inside, current, hysteresis)
    return choice, reason, d, inside
