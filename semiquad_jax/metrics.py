"""Metrics of a simulated gait cycle (docs/model.md §7): timing, periodicity, torques, clearance,
step length, speed, energy, impacts and the realisability checks the thesis never made.

Everything here is a pure function of a :class:`~semiquad_jax.hybrid.HybridSolution`, so it
can be jitted and vmapped together with the simulation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import model, reduced
from .gait import LIFT_PHASES, PhaseCurve
from .hybrid import RIGID_FLOOR_TOLERANCE, HybridSolution, Status, status_message
from .params import RobotParams

__all__ = [
    "phase_samples",
    "trajectory",
    "gait_metrics",
    "metrics_to_json",
    "gait_margins",
    "margins_from_metrics",
    "margins_to_json",
    "MARGIN_KEYS",
    "MARGIN_UNITS",
    "FEASIBILITY_TOL",
    "SWING_CONTACT_FRACTION",
    "JOINT_COORDINATES",
    "ACTUATED_JOINTS",
    "joint_speed_margin",
]

# Periodicity tolerance of a *feasible* gait (issue: periodic to 1e-9).
FEASIBILITY_TOL = 1e-9
# Share of each phase's time next to a floor contact (lift-off, impact) that `swing_clearance`
# and the `clearance` margin leave out.
SWING_CONTACT_FRACTION = 0.1
# The coordinates of q, in order (``max_joint_speed`` has one entry each), and the actuated ones,
# whose speeds a joint-speed limit bounds (θ is the passive stance ankle: no motor).
JOINT_COORDINATES = ("theta", "q2", "q3", "q4", "q5")
ACTUATED_JOINTS = JOINT_COORDINATES[1:]


def phase_samples(params: RobotParams, curve: PhaseCurve, theta, thetadot):
    """Quantities at one reduced state (θ, θ̇) of one phase: q, q̇, torques, heights, stance forces."""
    thetaddot = reduced.theta_acceleration(params, curve, theta, thetadot)
    q, qd, qdd = reduced.joint_state(curve, theta, thetadot, thetaddot)
    torque, _ = reduced.constraint_torques(params, curve, theta, thetadot, thetaddot)
    joints = model.joint_positions(params, q)
    force = model.stance_foot_force(params, q, qd, qdd)
    return dict(
        q=q,
        qdot=qd,
        torque=torque,
        foot_height=joints[5, 1],
        joint_height=jnp.min(joints[1:5, 1]),
        joint_heights=joints[1:5, 1],
        tangential_force=force[0],
        normal_force=force[1],
        friction_ratio=jnp.abs(force[0]) / jnp.maximum(force[1], 1e-12),
        thetaddot=thetaddot,
    )


def trajectory(sol: HybridSolution, params: RobotParams | None = None) -> dict:
    """Samples of the cycle on each phase's grid: q, q̇, torques, heights, stance forces.

    Returns a dict of arrays with leading axes (4 phases, grid points), plus `t`, the time from
    the start of the cycle.
    """
    params = RobotParams() if params is None else params
    ph = sol.phases

    def one_phase(points, ta, tb, thetas, thetadots):
        curve = PhaseCurve(points, ta, tb)
        return jax.vmap(lambda th, thd: phase_samples(params, curve, th, thd))(thetas, thetadots)

    out = jax.vmap(one_phase)(ph.points, ph.theta_a, ph.theta_b, ph.theta_grid, ph.thetadot_grid)
    offsets = jnp.concatenate([jnp.zeros(1), jnp.cumsum(ph.duration)[:-1]])
    out["t"] = ph.t_grid + offsets[:, None]
    out["theta"] = ph.theta_grid
    out["thetadot"] = ph.thetadot_grid
    return out


def gait_metrics(sol: HybridSolution, params: RobotParams | None = None) -> dict:
    """All metrics of one cycle as a dict of (jittable) arrays.

    Keys: T_tot, phase_times, periodicity_residual_theta / _thetadot, max_abs_torque,
    min_clearance (swing foot between lift-off and impact, end points excluded; negative: the
    deepest dip below the floor, allowed within SimConfig.floor_tolerance), swing_clearance (the
    same away from the floor contacts, see SWING_CONTACT_FRACTION), min_joint_height
    (knees and hips), max_joint_speed (max |q̇_i| per coordinate θ, q2..q5 [rad/s] over the
    grid, whose phase ends include the instants before the impacts), step_length d, speed
    v = d/T_tot, froude = v/√(g(l1+l2)), cost_of_transport = Σ∫max(τq̇, 0)dt/(m g d), cost_of_transport_abs (|τq̇|), torque_squared_per_distance
    = ∫‖τ‖²dt/d, thetadot_after_impacts, invariance_residual (max abs), min_normal_force,
    max_friction_ratio (stance), impact_normal_impulse, impact_friction_ratio,
    trailing_foot_vy, and the flags feasible / realisable.

    A swing-foot dip within the rigid simulator's numerical floor tolerance
    (hybrid.RIGID_FLOOR_TOLERANCE, 1 µm), which the simulator itself accepts as a completed cycle,
    is not a clearance violation for `feasible` either: one rule for both verdicts.  (The thesis
    mode's larger tolerance is a modelling allowance, not a numerical one, and is not extended.)
    """
    params = RobotParams() if params is None else params
    traj = trajectory(sol, params)
    ph = sol.phases
    grid = ph.t_grid.shape[1]
    m_tot = jnp.sum(params.mass)
    g = params.gravity

    interior = jnp.zeros(grid, bool).at[1:-1].set(True)
    min_clearance = jnp.min(jnp.where(interior[None, :], traj["foot_height"], jnp.inf))
    # The swing foot's height away from its floor contacts: the first SWING_CONTACT_FRACTION of
    # each lift phase (after lift-off) and the last of each swing phase (before the impact) are
    # left out, where the height goes to zero by construction (a grid-independent quantity,
    # unlike the interior minimum, which tends to 0 as the grid is refined).
    frac = jnp.linspace(0.0, 1.0, grid)
    lift = jnp.array(LIFT_PHASES)[:, None]
    away = jnp.where(lift, frac >= SWING_CONTACT_FRACTION, frac <= 1.0 - SWING_CONTACT_FRACTION)
    swing_clearance = jnp.min(jnp.where(away, traj["foot_height"], jnp.inf))
    if grid > 1:  # the height at the cut itself, interpolated linearly (the minimum often sits there)
        cut = jnp.where(lift[:, 0], SWING_CONTACT_FRACTION, 1.0 - SWING_CONTACT_FRACTION) * (grid - 1)
        j = jnp.clip(jnp.floor(cut).astype(int), 0, grid - 2)
        w = cut - j
        h = traj["foot_height"]
        rows = jnp.arange(h.shape[0])
        at_cut = (1.0 - w) * h[rows, j] + w * h[rows, j + 1]
        swing_clearance = jnp.minimum(swing_clearance, jnp.min(at_cut))
    x_front = model.swing_foot(params, sol.impact_q[0])[0]
    x_hind = model.swing_foot(params, sol.impact_q[1])[0]
    step = x_front + x_hind
    total_time = jnp.sum(ph.duration)
    speed = step / total_time
    work_pos = jnp.sum(ph.work_positive)
    impulse_t, impulse_n = sol.impulse[:, 0], sol.impulse[:, 1]
    residual = sol.periodicity_residual
    out = dict(
        status=sol.status,
        failed_phase=sol.failed_phase,
        T_tot=total_time,
        phase_times=ph.duration,
        periodicity_residual_theta=residual[0],
        periodicity_residual_thetadot=residual[1],
        max_abs_torque=jnp.max(jnp.abs(traj["torque"])),
        min_clearance=min_clearance,
        swing_clearance=swing_clearance,
        min_joint_height=jnp.min(traj["joint_height"]),
        max_joint_speed=jnp.max(jnp.abs(traj["qdot"]), axis=(0, 1)),
        step_length=step,
        speed=speed,
        froude=speed / jnp.sqrt(g * (params.length[0] + params.length[1])),
        cost_of_transport=work_pos / (m_tot * g * step),
        cost_of_transport_abs=jnp.sum(ph.work_absolute) / (m_tot * g * step),
        torque_squared_per_distance=jnp.sum(ph.torque_squared) / step,
        thetadot_after_impacts=sol.impact_qdot_plus[:, 0],
        thetadot_at_stops=ph.thetadot_end[jnp.array([0, 2])],
        invariance_residual=jnp.max(jnp.abs(sol.invariance_residual)),
        min_normal_force=jnp.min(traj["normal_force"]),
        max_friction_ratio=jnp.max(traj["friction_ratio"]),
        impact_normal_impulse=impulse_n,
        impact_friction_ratio=jnp.abs(impulse_t) / jnp.maximum(impulse_n, 1e-12),
        trailing_foot_vy=sol.trailing_foot_velocity[:, 1],
    )
    periodic = jnp.max(jnp.abs(residual)) < FEASIBILITY_TOL
    feasible = (
        (sol.status == Status.OK)
        & periodic
        & (out["max_abs_torque"] <= params.torque_limit)
        & (min_clearance > -RIGID_FLOOR_TOLERANCE)
    )
    realisable = (
        feasible
        & (out["min_normal_force"] > 0)
        & (out["max_friction_ratio"] <= params.friction)
        & jnp.all(impulse_n > 0)
        & jnp.all(out["impact_friction_ratio"] <= params.friction)
        & jnp.all(out["trailing_foot_vy"] >= 0)
    )
    out["feasible"] = feasible
    out["realisable"] = realisable
    return out


_KEEP_ON_FAILURE = (
    "status",
    "failed_phase",
    "T_tot",
    "phase_times",
    "periodicity_residual_theta",
    "periodicity_residual_thetadot",
    "feasible",
    "realisable",
)


def metrics_to_json(metrics: dict) -> dict:
    """Plain-Python version of :func:`gait_metrics` for JSON output (status as text,
    ``max_joint_speed`` a dict by coordinate name, :data:`JOINT_COORDINATES`)."""
    out = {}
    for key, value in metrics.items():
        arr = np.asarray(value)
        out[key] = arr.tolist() if arr.ndim else arr.item()
    if "max_joint_speed" in out:
        out["max_joint_speed"] = dict(zip(JOINT_COORDINATES, out["max_joint_speed"], strict=True))
    status = int(out["status"])
    if status != Status.OK:
        # After a failed phase the cycle metrics describe no gait: report them as null
        # (T_tot and phase_times still say how far the cycle got).
        for key in out:
            if key not in _KEEP_ON_FAILURE:
                out[key] = None
    out["status"] = "ok" if status == Status.OK else Status(status).name.lower()
    out["failed_phase"] = int(out["failed_phase"]) or None
    out["message"] = status_message(status, out["failed_phase"] or 0)
    out["periodicity_residual"] = {
        "theta": out.pop("periodicity_residual_theta"),
        "thetadot": out.pop("periodicity_residual_thetadot"),
    }
    return out


# ---------------------------------------------------------------------------- margins
MARGIN_KEYS = (
    "lift_off",
    "friction_stance",
    "friction_impact",
    "normal_force",
    "torque",
    "clearance",
    "joint_height",
)
MARGIN_UNITS = {
    "lift_off": "m/s",
    "friction_stance": "",
    "friction_impact": "",
    "normal_force": "N",
    "torque": "",
    "clearance": "m",
    "joint_height": "m",
}

# The gait_metrics keys that the margins read.
_MARGIN_INPUTS = (
    "trailing_foot_vy",
    "max_friction_ratio",
    "impact_normal_impulse",
    "impact_friction_ratio",
    "min_normal_force",
    "max_abs_torque",
    "swing_clearance",
    "min_joint_height",
)


def margins_from_metrics(metrics: dict, params: RobotParams | None = None) -> dict:
    """The margins of :func:`gait_margins` from an already computed :func:`gait_metrics` dict
    (arrays, or the lists of one :func:`metrics_to_json` record of a completed cycle).

    The one definition of the margins: every saved gait and ``semiquad simulate --json`` report
    these (through :func:`margins_to_json`); the raw ratios stay in the metrics
    (``max_friction_ratio``, ``impact_friction_ratio``)."""
    params = RobotParams() if params is None else params
    m = {key: jnp.asarray(metrics[key]) for key in _MARGIN_INPUTS}
    impulse_n = m["impact_normal_impulse"]
    ratio = jnp.where(impulse_n > 0, m["impact_friction_ratio"], jnp.inf)
    return dict(
        lift_off=jnp.min(m["trailing_foot_vy"]),
        friction_stance=params.friction - m["max_friction_ratio"],
        friction_impact=params.friction - jnp.max(ratio),
        normal_force=m["min_normal_force"],
        torque=1.0 - m["max_abs_torque"] / params.torque_limit,
        clearance=m["swing_clearance"],
        joint_height=m["min_joint_height"],
    )


def joint_speed_margin(max_joint_speed, limit: float) -> float:
    """`limit` − the largest actuated joint speed [rad/s] (positive = inside the limit) of a
    ``max_joint_speed`` of :func:`gait_metrics` (an array over :data:`JOINT_COORDINATES`) or of
    :func:`metrics_to_json` (a dict by name): the margin of a joint-speed limit on q2..q5."""
    if isinstance(max_joint_speed, dict):
        speeds = [max_joint_speed[name] for name in ACTUATED_JOINTS]
    else:
        speeds = np.asarray(max_joint_speed)[1:]
    return float(limit) - float(np.max(speeds))


def gait_margins(sol: HybridSolution, params: RobotParams | None = None) -> dict:
    """How far one simulated cycle is inside each physical constraint (jittable, vmap-able).

    Positive = inside the constraint, negative = violated, 0 = on its edge.  Keys (units):

    * ``lift_off`` [m/s]: the smallest vertical velocity of the trailing (old stance) foot right
      after the two impacts; ≥ 0 means the foot leaves the floor, as the single-support impact
      model assumes.
    * ``friction_stance`` [–]: μ − max |F_t|/F_n of the stance foot over the phases.
    * ``friction_impact`` [–]: μ − max |I_t|/I_n of the landing-foot impulses at the two impacts;
      −∞ where a normal impulse is ≤ 0 (outside the cone; always so with the thesis impact,
      which has no impulse).
    * ``normal_force`` [N]: the smallest stance normal force F_n.
    * ``torque`` [–]: 1 − max|τ|/τ_max, the unused fraction of the actuator limit.
    * ``clearance`` [m]: the smallest swing-foot height between lift-off and impact, away from the
      floor contacts: the first 10 % of each lift phase's time and the last 10 % of each swing
      phase's are left out (``SWING_CONTACT_FRACTION``), where the height goes to zero by
      construction.  (A dip below the floor anywhere fails the cycle or, within the floor
      tolerance, shows as a negative ``min_clearance`` of :func:`gait_metrics`.)
    * ``joint_height`` [m]: the smallest knee or hip height above the floor.

    ``lift_off`` and ``friction_impact`` are exact (impact quantities).  The other five are
    extrema over the dense grid of ``SimConfig.grid`` points per phase (uniform in time), so they
    can only overstate a margin (clearance: up to the interpolation at its cut, either sign).
    Measured sampling error of the default 48-point grid against a 2022-point one, largest over
    the bundled gait (rigid) and the five published gaits (thesis), ``python
    benchmarks/margins_grid.py --out benchmarks/results/margins_grid.json``: friction_stance
    1.9e-3, torque 2.5e-4 (0.01 N m), clearance 5.1e-5 m; normal_force and joint_height 0 (their
    extrema sat on phase ends, which every grid has); at 96 points 1.0e-3, 4.5e-5, 1.5e-5.  A failed cycle's margins
    describe no gait (see :func:`margins_to_json`).
    """
    return margins_from_metrics(gait_metrics(sol, params), params)


def margins_to_json(margins: dict, status_ok: bool = True) -> dict | None:
    """Plain floats for JSON (``None`` for a failed cycle, and for −∞: no finite ratio)."""
    if not status_ok:
        return None
    out = {}
    for key in MARGIN_KEYS:
        v = float(np.asarray(margins[key]))
        out[key] = v if np.isfinite(v) else None
    return out
