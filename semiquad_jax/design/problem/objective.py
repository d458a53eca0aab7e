"""Differentiable gait-design objectives: costs plus smooth penalty constraints (docs/model.md §7).

:func:`make_objective` (the default) evaluates the cycle with the θ-domain fast path
:func:`~semiquad_jax.design.fast.fast_cycle`: no ODE solver, no events, smooth in z everywhere.
The stop points θ*₁, θ*₃ are design variables, θ̇0 is derived (the z entry of θ̇0 is ignored),
and the cycle's conditions become penalties:

* equalities, weighted squares: periodicity (θ̇ after the closing impact − θ̇0) and the phase-3
  stop residual r₃ (phase 3 stops exactly at θ*₃);
* no early stop: Y/w² ≥ `speed_margin` at every node w > 0 of every phase (Y = θ̇², w = 0 the
  phase's rest end, where Y ∝ w²), and Y0 = θ̇0² ≥ `speed_margin`;
* swing-foot clearance h/(1 − w²) ≥ `clearance_margin` at every node but w = 1 (lift-off or
  impact, where h = 0 by construction), so the foot also leaves / meets the floor transversally;
* the rest (torque limit, knees/hips, θ bounds, step length of a free configuration,
  realisability extras, below), sampled on the Chebyshev nodes.

Costs (``kind``):

* ``"periodicity"`` — only the periodicity residual (find any periodic gait);
* ``"energy"`` — specific cost of transport from positive work, Σ∫max(τ_i q̇_i, 0) dt /(m g d);
* ``"torque"`` — ∫‖τ‖² dt / d [N² m s], scaled by 1/`torque_scale`;
* ``"speed"`` — the cycle time T_tot [s];
* a dict of weights over these names, e.g. ``{"energy": 1.0, "speed": 0.5}`` (a mix).

Every cost is added to w_per·‖(θ_T − θ0, θ̇_T − θ̇0)‖² and to squared-hinge penalties
(each zero when satisfied, C¹ across the boundary):

* |τ_i| ≤ (1 − margin)·τ_max, swing-foot height > 0 between lift-off and impact, knees and hips
  at least `joint_margin` above the floor, θ within `theta_bounds` with a margin, a free
  configuration's step length d = `space.step_length`;
* with a joint-speed limit (``joint_speed_limit``): |q̇_i| ≤ the limit for q2..q5 at every node;
* with ``realisable=True`` also: stance normal force > 0 and |f_t| ≤ μ f_n in single support,
  impact impulse with I_n > 0 and |I_t| ≤ μ I_n, trailing-foot lift-off v_y ≥ 0 after both
  impacts.

Inputs to every nonlinear step are cleaned with ``jnp.where``; the optimiser also zeroes
non-finite gradient entries, so failing members never produce NaNs in a batch.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax.numpy as jnp

from ...gait import Gait
from ...hybrid import SimConfig
from ...params import RobotParams
from ..space import DesignSpace

__all__ = [
    "ObjectiveWeights",
    "COST_KINDS",
    "make_objective",
    "fast_gait",
    "joint_speed_rows",
]

COST_KINDS = ("periodicity", "energy", "torque", "speed")


@dataclasses.dataclass(frozen=True)
class ObjectiveWeights:
    """Weights and margins of the penalty terms (all dimensionless unless stated)."""

    periodicity: float = 100.0
    torque: float = 100.0
    torque_margin: float = 0.02  # fraction of τ_max kept free (grid sampling is not exhaustive)
    clearance: float = 1e5  # per m² of violation
    clearance_margin: float = 2e-4  # [m]
    joint_height: float = 1e4
    joint_margin: float = 0.02  # [m]
    theta: float = 100.0
    theta_margin: float = 0.05  # [rad]
    step_length: float = 1e5  # per m² (free configuration only)
    normal_force: float = 100.0  # per (m g)²
    normal_margin: float = 0.02  # fraction of m g
    friction: float = 100.0  # per (m g)²
    friction_margin: float = 0.05  # μ used in the penalty is (1 − margin) μ
    impulse: float = 100.0  # per (N s)²
    trailing_velocity: float = 1e5  # per (m/s)²
    trailing_margin: float = 1e-4  # [m/s]
    # Fast path: trailing-foot lift-off v_y ≥ this [m/s] after both impacts even without
    # `realisable` (a margin against rate errors that would push the lifting foot down), weighted
    # by `trailing_velocity`; None = off.
    lift_off_margin: float | None = None
    invariance: float = 0.0  # phase-1 post-impact invariance residual (full velocity periodicity)
    torque_scale: float = 1e3  # divides ∫‖τ‖² dt / d for kind "torque"
    stop: float = 100.0  # fast path: phase-3 stop residual² (relative)
    speed: float = 100.0  # fast path: per (rad/s)⁴ of Y/w² below `speed_margin`
    speed_margin: float = 0.02  # [rad²/s²]
    ordering: float = 100.0  # fast path: θ*₁ > θ0, θ*₃ < θ⁺ (free configuration)
    max_cycle_time: float | None = None  # fast path: T_tot ≤ this [s] (e.g. "no slower than a reference")
    cycle_time: float = 1e3  # per s² of T_tot above `max_cycle_time`
    # Fast path: |q̇_i| ≤ this [rad/s] for q2..q5 at every node (None = off), weighted by
    # `joint_speed` per unit² of the joint-speed rows (joint_speed_rows).
    joint_speed_limit: float | None = None
    joint_speed: float = 100.0


def _hinge2(x):
    """max(x, 0)²: zero when satisfied, C¹."""
    return jnp.square(jnp.maximum(x, 0.0))


def joint_speed_rows(f: dict, limit: float):
    """(q̇_i²/L² − 1)/2 ≤ 0 for the actuated joints q2..q5 at every node of every phase
    (4, N, 4), L = `limit` [rad/s]: |q̇_i| ≤ L, in squares (q̇_i² = Φ′_i² Y, smooth where √Y is
    not, at the rest nodes), ≈ (|q̇_i| − L)/L near the edge (a unit violation: a speed of √3 L).  The nodes include each swing phase's w = 1, the instant before its impact."""
    s = f["samples"]
    return 0.5 * (s["joint_slope"] ** 2 * jnp.maximum(s["y"], 0.0)[..., None] / limit**2 - 1.0)


def _realisability_penalties(
    w: ObjectiveWeights,
    mg: float,
    mu: float,
    impact: str,
    normal_force,
    tangential_force,
    impulse,
    trailing_vy,
) -> dict:
    """Squared-hinge penalties of realisability (shared by both objectives): stance normal force
    ≥ margin·m g and |f_t| ≤ (1 − margin) μ f_n at the samples; in rigid mode impulses with I_n > 0
    inside the friction cone; trailing-foot lift-off v_y ≥ margin after both impacts."""
    fn, ft = normal_force / mg, tangential_force / mg
    imp_t, imp_n = impulse[:, 0], impulse[:, 1]
    pen = dict(
        normal_force=w.normal_force * jnp.sum(_hinge2(w.normal_margin - fn)),
        friction=w.friction * jnp.sum(_hinge2(jnp.sqrt(ft**2 + 1e-12) - (1 - w.friction_margin) * mu * fn)),
    )
    if impact == "rigid":
        pen["impulse"] = w.impulse * jnp.sum(
            _hinge2(1e-3 - imp_n) + _hinge2(jnp.sqrt(imp_t**2 + 1e-12) - (1 - w.friction_margin) * mu * imp_n)
        )
    pen["trailing_velocity"] = w.trailing_velocity * jnp.sum(_hinge2(w.trailing_margin - trailing_vy))
    return pen


def _cost_weights(kind) -> dict:
    if isinstance(kind, str):
        if kind not in COST_KINDS:
            raise ValueError(f"`kind` must be one of {COST_KINDS} or a dict of weights, got {kind!r}")
        return {} if kind == "periodicity" else {kind: 1.0}
    if isinstance(kind, dict):
        bad = [k for k in kind if k not in COST_KINDS]
        if bad:
            raise ValueError(f"`kind` weights must be named from {COST_KINDS}, got {bad}")
        return {k: float(v) for k, v in kind.items() if k != "periodicity"}
    raise ValueError(f"`kind` must be a string or a dict of weights, got {kind!r}")


def fast_gait(
    space: DesignSpace,
    z,
    fast: dict | None = None,
    params: RobotParams | None = None,
    nodes: int = 33,
    name: str = "",
) -> Gait:
    """The simulator-ready gait of z: effective control points and the derived θ̇0 of the fast path."""
    gait = space.to_gait(z, name)
    if fast is None:
        fast = space.cycle(gait, params, nodes)
    return Gait(fast["points"], fast["thetadot0"], gait.theta_e1, gait.theta_e3, space.rules, name)


def make_objective(
    space: DesignSpace,
    kind="energy",
    realisable: bool = False,
    params: RobotParams | None = None,
    weights: ObjectiveWeights | None = None,
    nodes: int = 33,
    theta_bounds: tuple[float, float] | None = None,
) -> tuple[Callable, Callable]:
    """(loss, terms) of the fast path: ``loss(z)`` a scalar, ``terms(z)`` a dict of its parts.

    Pure, jit-, grad- and vmap-able functions of z; smooth everywhere (see the module docstring).
    `theta_bounds` default to the simulator's (``SimConfig.for_impact(space.impact)``).
    """
    params = RobotParams() if params is None else params
    weights = ObjectiveWeights() if weights is None else weights
    if theta_bounds is None:
        theta_bounds = SimConfig.for_impact(space.impact).theta_bounds
    cost_w = _cost_weights(kind)
    w = weights
    mg = float(jnp.sum(params.mass)) * params.gravity
    tau_max = params.torque_limit
    mu = params.friction
    lo, hi = theta_bounds

    def terms(z):
        gait = space.to_gait(z)
        f = space.cycle(gait, params, nodes)
        s = f["samples"]
        wn = f["nodes_w"]
        not_rest = wn > 0
        not_end = wn < 1
        step = f["step_length"]
        safe_step = jnp.maximum(step, 1e-3)
        t_tot = jnp.minimum(f["T_tot"], 20.0)
        costs = dict(
            energy=f["work_positive"] / (mg * safe_step),
            torque=f["torque_squared"] / safe_step / w.torque_scale,
            speed=t_tot,
        )
        cost = sum(weight * costs[name] for name, weight in cost_w.items()) if cost_w else jnp.zeros(())
        y_ratio = s["y"] / jnp.where(not_rest, wn, 1.0) ** 2
        clear = s["foot_height"] / jnp.where(not_end, 1.0 - wn**2, 1.0)
        theta = s["theta"]
        pen = dict(
            periodicity=w.periodicity * (f["periodicity"] ** 2 + f["theta_closure"] ** 2),
            stop=w.stop * f["stop_residual_3"] ** 2,
            speed=w.speed
            * (jnp.sum(not_rest * _hinge2(w.speed_margin - y_ratio)) + _hinge2(w.speed_margin - f["y0"])),
            torque=w.torque * jnp.sum(_hinge2(jnp.abs(s["torque"]) / tau_max - (1 - w.torque_margin))),
            clearance=w.clearance * jnp.sum(not_end * _hinge2(w.clearance_margin - clear)),
            joint_height=w.joint_height * jnp.sum(_hinge2(w.joint_margin - s["joint_height"])),
            theta=w.theta
            * jnp.sum(_hinge2(lo + w.theta_margin - theta) + _hinge2(theta - hi + w.theta_margin)),
            ordering=w.ordering
            * (_hinge2(f["theta0"] + 0.02 - gait.theta_e1) + _hinge2(gait.theta_e3 - f["theta_plus"] + 0.02)),
        )
        if space.free_configuration:
            pen["step_length"] = w.step_length * (step - space.step_length) ** 2
        if w.invariance:
            pen["invariance"] = w.invariance * jnp.sum(f["invariance_residual"] ** 2)
        if w.max_cycle_time is not None:
            pen["cycle_time"] = w.cycle_time * _hinge2(f["T_tot"] - w.max_cycle_time)
        if realisable:
            pen.update(
                _realisability_penalties(
                    w,
                    mg,
                    mu,
                    space.impact,
                    s["normal_force"],
                    s["tangential_force"],
                    f["impulse"],
                    f["trailing_vy"],
                )
            )
        if w.lift_off_margin is not None:
            pen["lift_off"] = w.trailing_velocity * jnp.sum(_hinge2(w.lift_off_margin - f["trailing_vy"]))
        if w.joint_speed_limit is not None:
            pen["joint_speed"] = w.joint_speed * jnp.sum(_hinge2(joint_speed_rows(f, w.joint_speed_limit)))
        total = cost + sum(pen.values())
        finite = jnp.isfinite(total)
        # log(1 + ·): monotone, so the minimiser is unchanged, but far-off members (penalties up
        # to 1e100 near a singular α) get gradients of sensible size.
        loss = jnp.where(finite, jnp.log1p(jnp.maximum(jnp.where(finite, total, 0.0), 0.0)), 50.0)
        return dict(
            loss=loss,
            cost=cost,
            step_length=step,
            T_tot=f["T_tot"],
            thetadot0=f["thetadot0"],
            periodicity=jnp.abs(f["periodicity"]),
            stop_residual_3=jnp.abs(f["stop_residual_3"]),
            max_abs_torque=jnp.max(jnp.abs(s["torque"])),
            min_speed_ratio=jnp.min(jnp.where(not_rest, y_ratio, jnp.inf)),
            min_clearance=jnp.min(jnp.where(not_end, clear, jnp.inf)),
            **{f"cost_{name}": value for name, value in costs.items()},
            **{f"penalty_{name}": value for name, value in pen.items()},
        )

    def loss(z):
        return terms(z)["loss"]

    return loss, terms
