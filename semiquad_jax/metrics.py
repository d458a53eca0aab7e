"""Metrics of a simulated gait cycle (DESIGN.md §7): timing, periodicity, torques, clearance,
step length, speed, energy, impacts and the realisability checks the thesis never made.

Everything here is a pure function of a :class:`~semiquad_jax.hybrid.HybridSolution`, so it
can be jitted and vmapped together with the simulation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import model, reduced
from .gait import PhaseCurve
from .hybrid import HybridSolution, Status, status_message
from .params import RobotParams

__all__ = ["phase_samples", "trajectory", "gait_metrics", "metrics_to_json", "FEASIBILITY_TOL"]

# Periodicity tolerance of a *feasible* gait (issue: periodic to 1e-9).
FEASIBILITY_TOL = 1e-9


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
    min_clearance (swing foot between lift-off and impact, end points excluded), min_joint_height
    (knees and hips), step_length d, speed v = d/T_tot, froude = v/√(g(l1+l2)), cost_of_transport
    = Σ∫max(τq̇, 0)dt/(m g d), cost_of_transport_abs (|τq̇|), torque_squared_per_distance
    = ∫‖τ‖²dt/d, thetadot_after_impacts, invariance_residual (max abs), min_normal_force,
    max_friction_ratio (stance), impact_normal_impulse, impact_friction_ratio,
    trailing_foot_vy, and the flags feasible / realisable.
    """
    params = RobotParams() if params is None else params
    traj = trajectory(sol, params)
    ph = sol.phases
    grid = ph.t_grid.shape[1]
    m_tot = jnp.sum(params.mass)
    g = params.gravity

    interior = jnp.zeros(grid, bool).at[1:-1].set(True)
    min_clearance = jnp.min(jnp.where(interior[None, :], traj["foot_height"], jnp.inf))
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
        min_joint_height=jnp.min(traj["joint_height"]),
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
        & (min_clearance > 0)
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
    """Plain-Python version of :func:`gait_metrics` for JSON output (status as text)."""
    out = {}
    for key, value in metrics.items():
        arr = np.asarray(value)
        out[key] = arr.tolist() if arr.ndim else arr.item()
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
