"""The design problem as data: cost f(x), equalities h(x) = 0 and inequalities g(x) ≤ 0.

Built on the θ-domain fast path (:func:`~semiquad_jax.design.fast.fast_cycle`, through
``space.cycle``), in the *physical* parameters x of a :class:`~.space.DesignSpace` (its box is a
bound constraint of the solver, x[0] = θ̇0 is ignored: the fast path derives it).  Every row is
scaled to O(1) (a unit violation is a physically large one) and every margin is a parameter of
:class:`Margins`.  Rows, with their scales (``ROW_SCALES``):

equalities
    periodicity (θ̇ after the closing impact − θ̇0 [rad/s]; θ closes by construction), the phase-3
    stop residual r₃ (relative), and with a free configuration the step length (d − d* [cm]).
inequalities (each ≤ 0)
    * ``speed``: no early stop, `speed_margin` − Y/w² ≤ 0 at every node w > 0, and at θ̇0²;
    * ``torque``: ±τ_i/τ_max − (1 − torque margin) ≤ 0 at every node (two smooth rows);
    * ``clearance``: clearance margin − h/(1 − w²) [cm] ≤ 0 at every node but the touch-down;
    * ``joint_height``: joint-height margin − min height of knees and hips [cm] ≤ 0;
    * ``theta``: θ inside the simulator's bounds by 0.05 rad; ``ordering``: θ*₁ > θ0, θ*₃ < θ⁺;
    * with ``realisable``: ``normal_force`` (N margin − F_n)/(m g) ≤ 0 at every node;
      ``friction_stance`` (±F_t − μ′F_n)/(m g) ≤ 0 at every node (μ′ = μ − friction margin);
      ``impulse_normal`` 1e-3 − I_n [N s] and ``friction_impact`` ±I_t − μ′I_n [N s] at both
      impacts (rigid impact only); ``lift_off`` (lift-off margin − v_y) [cm/s] ≤ 0 of the
      trailing foot after both impacts;
    * with a joint-speed limit L (``Margins.joint_speed``): ``joint_speed`` (q̇_i²/L² − 1)/2 ≤ 0
      for q2..q5 at every node (:func:`joint_speed_rows`).

:func:`make_constraints` returns a :class:`ConstrainedProblem` of pure, jit-, vmap- and
differentiable functions.  Every row and the cost pass through c·asinh(·/c) (c = `SOFT_SCALE`):
the same feasible set and minimiser, identical near 0, but a start near a singular α whose rows
reach 1e30 gets values and gradients of sensible size.  :func:`achieved_margins` reads the margins a gait achieves from the
same samples, by the simulator's definition (:func:`semiquad_jax.metrics.margins_from_metrics`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ... import metrics
from ...hybrid import SimConfig
from ...params import RobotParams
from ..space import DesignSpace
from .objective import COST_KINDS, ObjectiveWeights, joint_speed_rows

__all__ = [
    "MARGIN_FIELDS",
    "margin_vector",
    "Margins",
    "ConstrainedProblem",
    "flat_rows",
    "make_constraints",
    "achieved_margins",
    "largest_violation",
    "penalty_weights",
    "joint_speed_rows",
    "ROW_SCALES",
]

# Rows and the cost pass through c·asinh(·/c) with this c (identity to 1e-3 relative below 0.4).
SOFT_SCALE = 10.0
# Physical size of a unit row violation.
ROW_SCALES = dict(length=0.01, lift_off=0.01, impulse=1.0)


@dataclasses.dataclass(frozen=True)
class Margins:
    """Margins of the constraints (SI units unless stated).

    lift_off: trailing-foot v_y after both impacts ≥ this [m/s]; friction: μ used = μ − this;
    normal_force: stance F_n ≥ this [N]; torque: |τ| ≤ (1 − this)·τ_max (a fraction);
    clearance: swing-foot height/(1 − w²) ≥ this [m]; joint_height: knees and hips ≥ this [m];
    speed: Y/w² ≥ this [rad²/s²] (no early stop); joint_speed: |q̇_i| ≤ this [rad/s] for the
    four actuated joints q2..q5 at every node (None, the default: no limit and no rows).
    """

    lift_off: float = 0.0
    friction: float = 0.0
    normal_force: float = 0.0
    torque: float = 0.02
    clearance: float = 2e-4
    joint_height: float = 0.02
    speed: float = 0.02
    theta: float = 0.05
    joint_speed: float | None = None

    def __post_init__(self):
        v = self.joint_speed
        if v is not None and not (isinstance(v, int | float) and np.isfinite(v) and v > 0):
            raise ValueError(f"margin `joint_speed` must be a finite number > 0 [rad/s], got {v!r}")
        checks = dict(
            lift_off=(0.0, 1.0),
            friction=(0.0, 0.55),
            normal_force=(0.0, 130.0),
            torque=(0.0, 0.9),
            clearance=(0.0, 0.1),
            joint_height=(0.0, 0.2),
            speed=(0.0, 1.0),
            theta=(0.0, 0.5),
        )
        for name, (lo, hi) in checks.items():
            v = getattr(self, name)
            if not (np.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"margin `{name}` must be in [{lo}, {hi}], got {v!r}")


MARGIN_FIELDS = (
    "lift_off",
    "friction",
    "normal_force",
    "torque",
    "clearance",
    "joint_height",
    "speed",
    "theta",
)


def margin_vector(margins: Margins):
    """The margins as a float64 array in `MARGIN_FIELDS` order."""
    return jnp.asarray([float(getattr(margins, k)) for k in MARGIN_FIELDS])


class ConstrainedProblem(NamedTuple):
    """``evaluate(x)`` → dict(f, h, g, terms); ``f``, ``h``, ``g`` alone; names of the rows;
    the bounds of x and the space."""

    evaluate: Callable
    f: Callable
    h: Callable
    g: Callable
    h_names: tuple
    g_names: tuple
    lower: np.ndarray
    upper: np.ndarray
    space: DesignSpace
    margins: Margins

    def rows(self, x, mv=None):
        """(f, h, g) at x, h and g flat in the order of `h_names` and `g_names` (:func:`flat_rows`)."""
        return flat_rows(self.evaluate(x, mv))


def flat_rows(d: dict):
    """(f, h, g) of an ``evaluate`` result, each family of rows raveled and concatenated in the
    order the dicts were built (that of `h_names` and `g_names`)."""
    flat = lambda v: jnp.concatenate([jnp.ravel(a) for a in v.values()])  # noqa: E731
    return d["f"], flat(d["h"]), flat(d["g"])


def _cost(kind, f, mg, safe_step, torque_scale):
    costs = dict(
        energy=f["work_positive"] / (mg * safe_step),
        torque=f["torque_squared"] / safe_step / torque_scale,
        speed=jnp.minimum(f["T_tot"], 20.0),
    )
    if isinstance(kind, str):
        if kind not in COST_KINDS:
            raise ValueError(f"`kind` must be one of {COST_KINDS} or a dict of weights, got {kind!r}")
        weights = {} if kind == "periodicity" else {kind: 1.0}
    else:
        bad = [k for k in kind if k not in COST_KINDS]
        if bad:
            raise ValueError(f"`kind` weights must be named from {COST_KINDS}, got {bad}")
        weights = {k: float(v) for k, v in kind.items() if k != "periodicity"}
    total = sum(w * costs[k] for k, w in weights.items()) if weights else jnp.zeros(())
    return total, costs


def _equality_rows(f: dict, space: DesignSpace, invariance: bool) -> dict:
    """The equality rows of a fast-path cycle `f`: periodicity, the phase-3 stop, with
    `invariance` the closing impact's HZD residual, with a free configuration the step length."""
    eq = dict(
        # θ after the closing impact equals θ0 by construction (the hind-impact configuration
        # is the relabelled start): its row would be identically zero, a singular Jacobian row.
        periodicity=jnp.reshape(f["periodicity"], (1,)),
        stop=jnp.reshape(f["stop_residual_3"], (1,)),
    )
    if invariance:
        eq["invariance"] = f["invariance_residual"]
    if space.free_configuration:
        eq["step_length"] = jnp.reshape((f["step_length"] - space.step_length) / ROW_SCALES["length"], (1,))
    return eq


def _motion_rows(f: dict, gait, mm: dict, theta_bounds, tau_max: float) -> dict:
    """The inequality rows every space has, at the nodes of `f` with the margins `mm`: speed (no
    early stop), torque, clearance, joint height, θ bounds, the ordering of the stops.  Rows that
    a node cannot violate by construction are set to a satisfied value (−1), so every space has
    the same row count."""
    s = f["samples"]
    wn = f["nodes_w"]
    not_rest = (wn > 0)[None, :]
    not_end = (wn < 1)[None, :]
    length = ROW_SCALES["length"]
    lo_th, hi_th = theta_bounds
    y_ratio = s["y"] / jnp.where(not_rest, wn, 1.0) ** 2
    clear = s["foot_height"] / jnp.where(not_end, 1.0 - wn**2, 1.0)
    tau = s["torque"] / tau_max
    return dict(
        speed=jnp.concatenate(
            [
                jnp.where(not_rest, mm["speed"] - y_ratio, -1.0).ravel(),
                jnp.reshape(mm["speed"] - f["y0"], (1,)),
            ]
        ),
        torque=jnp.concatenate([(tau - (1 - mm["torque"])).ravel(), (-tau - (1 - mm["torque"])).ravel()]),
        clearance=jnp.where(not_end, (mm["clearance"] - clear) / length, -1.0).ravel(),
        joint_height=((mm["joint_height"] - s["joint_height"]) / length).ravel(),
        theta=jnp.concatenate(
            [
                (lo_th + mm["theta"] - s["theta"]).ravel(),
                (s["theta"] - hi_th + mm["theta"]).ravel(),
            ]
        ),
        ordering=jnp.stack([f["theta0"] + 0.02 - gait.theta_e1, gait.theta_e3 - f["theta_plus"] + 0.02]),
    )


def _contact_rows(f: dict, mm: dict, mu, mg: float, rigid: bool) -> dict:
    """The realisability rows of `f` with the margins `mm` and the friction coefficient `mu`
    used: stance normal force and friction at every node, with the rigid impact the impulses'
    normal and friction rows at both impacts, the trailing foot's lift-off."""
    s = f["samples"]
    imp = ROW_SCALES["impulse"]
    fn, ft = s["normal_force"] / mg, s["tangential_force"] / mg
    rows = dict(
        normal_force=(mm["normal_force"] / mg - fn).ravel(),
        friction_stance=jnp.concatenate([(ft - mu * fn).ravel(), (-ft - mu * fn).ravel()]),
    )
    if rigid:
        i_t, i_n = f["impulse"][:, 0], f["impulse"][:, 1]
        rows["impulse_normal"] = (1e-3 - i_n) / imp
        rows["friction_impact"] = jnp.concatenate([(i_t - mu * i_n) / imp, (-i_t - mu * i_n) / imp])
    rows["lift_off"] = (mm["lift_off"] - f["trailing_vy"]) / ROW_SCALES["lift_off"]
    return rows


def _soft(v):
    """c·asinh(v/c), c = `SOFT_SCALE`: far from feasible (near a singular α) rows reach 1e30 and
    more; this keeps their sign (the feasible set) and their value and slope near 0, and grows
    only logarithmically."""
    return SOFT_SCALE * jnp.arcsinh(v / SOFT_SCALE)


def _row_names(evaluate, x) -> tuple[tuple, tuple]:
    """The names of the flat h and g rows of `evaluate`, one a row, from one abstract evaluation
    at `x`: the order of the dicts as built (a pytree of a dict would come back with its keys
    sorted, not in the order `flat_rows` concatenates them)."""
    order = {}

    def shapes(x):
        d = evaluate(x)
        order["h"], order["g"] = list(d["h"]), list(d["g"])
        return [d["h"][k] for k in order["h"]], [d["g"][k] for k in order["g"]]

    sh = jax.eval_shape(shapes, x)
    names = lambda keys, shapes: tuple(  # noqa: E731
        k for k, v in zip(keys, shapes, strict=True) for _ in range(int(np.prod(v.shape)))
    )
    return names(order["h"], sh[0]), names(order["g"], sh[1])


def make_constraints(
    space: DesignSpace,
    kind="energy",
    realisable: bool = True,
    margins: Margins | None = None,
    params: RobotParams | None = None,
    nodes: int = 33,
    invariance: bool = False,
) -> ConstrainedProblem:
    """The cost, equality and inequality rows of a design space (see the module docstring).

    Arguments:
        space: the design space (x are its physical parameters).
        kind: a cost name of `COST_KINDS` or a dict of weights.
        realisable: add the contact rows (forces, impulses, lift-off).
        margins: :class:`Margins` (default: no realisability margins, the design defaults).
        nodes: Chebyshev nodes per phase.
        invariance: add the closing impact's HZD invariance residual (4 equality rows, rad/s):
            for a space without the closing rule (``hzd_closing=False``), whose solutions then
            map exactly into the space with the rule (:func:`.warmstart.to_space`).
    """
    if invariance and space.hzd_closing:
        raise ValueError("`invariance` rows need a space without the closing rule (hzd_closing=False)")
    params = RobotParams() if params is None else params
    margins = Margins() if margins is None else margins
    theta_bounds = SimConfig.for_impact(space.impact).theta_bounds
    mg = float(np.sum(params.mass)) * params.gravity
    tau_max = float(params.torque_limit)
    torque_scale = ObjectiveWeights().torque_scale
    rigid = space.impact == "rigid"

    def evaluate(x, mv=None):
        """Rows at x; `mv` (optional) the margins as an array in MARGIN_FIELDS order (traced, so
        that one compile serves every margin: a continuation in the margins)."""
        mv = margin_vector(margins) if mv is None else mv
        mm = dict(zip(MARGIN_FIELDS, (mv[i] for i in range(len(MARGIN_FIELDS))), strict=True))
        gait = space.physical_to_gait(x)
        # Each phase differentiated by its own curve and interval (fast_cycle's local_jacobians):
        # the rows' forward-mode Jacobians, which every solver here takes, carry 18 tangents
        # through a phase's nodes instead of one a parameter.
        f = space.cycle(gait, params, nodes, local_jacobians=True)
        step = f["step_length"]
        cost, costs = _cost(kind, f, mg, jnp.maximum(step, 1e-3), torque_scale)
        eq = _equality_rows(f, space, invariance)
        ineq = _motion_rows(f, gait, mm, theta_bounds, tau_max)
        if realisable:
            ineq.update(_contact_rows(f, mm, float(params.friction) - mm["friction"], mg, rigid))
        if margins.joint_speed is not None:
            ineq["joint_speed"] = joint_speed_rows(f, float(margins.joint_speed)).ravel()
        terms = dict(
            cost=cost,
            T_tot=f["T_tot"],
            step_length=step,
            thetadot0=f["thetadot0"],
            **{f"cost_{k}": v for k, v in costs.items()},
        )
        return dict(
            f=_soft(cost),
            h={k: _soft(v) for k, v in eq.items()},
            g={k: _soft(v) for k, v in ineq.items()},
            terms=terms,
            fast=f,
        )

    def f_fn(x):
        return evaluate(x)["f"]

    def h_fn(x):
        return flat_rows(evaluate(x))[1]

    def g_fn(x):
        return flat_rows(evaluate(x))[2]

    h_names, g_names = _row_names(evaluate, jnp.asarray(space.lower))
    return ConstrainedProblem(
        evaluate,
        f_fn,
        h_fn,
        g_fn,
        h_names,
        g_names,
        space.lower.copy(),
        space.upper.copy(),
        space,
        margins,
    )


def achieved_margins(fast: dict, params: RobotParams | None = None) -> dict:
    """Margins a fast-path cycle achieves at its nodes, as the simulator's
    (:func:`~semiquad_jax.metrics.margins_from_metrics`, :func:`~semiquad_jax.metrics.margins_to_json`:
    floats, positive = inside, in the units of the margin flags), so each is how far the gait is
    from the edge of its rows: lift_off (min trailing v_y [m/s]), friction_stance /
    friction_impact (μ − max |F_t|/F_n, μ − max |I_t|/I_n; None without a positive normal
    impulse), normal_force (min stance F_n [N]), torque (1 − max|τ|/τ_max), joint_height (min
    knee/hip height [m]), and clearance the quantity of the clearance rows: min swing-foot
    height/(1 − w²) over the nodes before the floor contact [m] (the simulator's ``clearance``
    leaves out 10 % of the time next to each contact instead)."""
    s = fast["samples"]
    wn = np.asarray(fast["nodes_w"])
    imp = np.asarray(fast["impulse"])
    fn, ft = np.asarray(s["normal_force"]), np.asarray(s["tangential_force"])
    before_contact = wn < 1
    height = np.asarray(s["foot_height"])[:, before_contact] / (1.0 - wn[before_contact] ** 2)
    at_nodes = dict(
        trailing_foot_vy=fast["trailing_vy"],
        max_friction_ratio=np.max(np.abs(ft) / np.maximum(fn, 1e-12)),
        impact_normal_impulse=imp[:, 1],
        impact_friction_ratio=np.abs(imp[:, 0]) / np.maximum(imp[:, 1], 1e-12),
        min_normal_force=np.min(fn),
        max_abs_torque=np.max(np.abs(s["torque"])),
        swing_clearance=np.min(height),
        min_joint_height=np.min(s["joint_height"]),
    )
    return metrics.margins_to_json(metrics.margins_from_metrics(at_nodes, params))


def largest_violation(h, g):
    """max(‖h‖∞, max g₊) of scaled rows (0 without rows): how far from feasible a point is."""
    return jnp.maximum(jnp.max(jnp.abs(h), initial=0.0), jnp.max(jnp.maximum(g, 0.0), initial=0.0))


def penalty_weights(margins: Margins) -> ObjectiveWeights:
    """The penalty objective's weights (:class:`.objective.ObjectiveWeights`) that ask for the
    margins of `margins`: the same limits as soft terms."""
    mg = float(np.sum(RobotParams().mass)) * RobotParams().gravity
    mu = float(RobotParams().friction)
    return ObjectiveWeights(
        torque_margin=margins.torque,
        clearance_margin=margins.clearance,
        joint_margin=margins.joint_height,
        normal_margin=margins.normal_force / mg,
        friction_margin=margins.friction / mu,
        trailing_margin=max(margins.lift_off, 1e-4),
        trailing_velocity=1e6,
        joint_speed_limit=margins.joint_speed,
    )
