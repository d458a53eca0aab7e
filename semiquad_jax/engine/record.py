"""What a MuJoCo walk reports: the stances of the feet, the gait cycles and the whole walk.

A gait *step* is one cycle of the gait (both feet land once; its step length is the toolkit's d,
the advance per cycle).  Per step the report gives the period and step length against the
nominal, the slip of each stance foot (the horizontal travel of the foot between its touchdown
and its lift-off), the largest friction ratio |F_t|/F_n and the smallest normal force of the stance
foot in single support, what the trailing foot did after each impact (whether and when it left
the floor: the double-support time), the peak torque and the distance ‖x − x*‖ of the state
(toolkit coordinates) from the nominal pre-impact state at each impact.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = ["WalkResult", "Stance", "step_record"]


@dataclasses.dataclass
class WalkResult:
    """What a walk did (see the module docstring); `trace` holds t, qpos, phase samples.

    `wall_time` and `cpu_time` [s] are those of the walking loop (the model and the law built).
    """

    survived: bool
    steps_walked: int
    failure: str | None
    steps: list
    stances: list
    impacts: list
    peak_torque: float
    mean_speed: float | None
    nominal_speed: float
    nominal_period: float
    nominal_step_length: float
    max_friction_ratio: float
    min_normal_force: float
    wall_time: float
    sim_time: float
    trace: dict
    mj_model: object = None
    cpu_time: float = float("nan")
    failed_phase: int | None = None

    def summary(self) -> dict:
        """The JSON-able report (without the trace)."""
        steps = self.steps
        errors = [abs(s["step_length"] - self.nominal_step_length) for s in steps]
        slips = [s["slip_mm"] for s in self.stances if s["slip_mm"] is not None]
        return {
            "survived": self.survived,
            "steps_walked": self.steps_walked,
            "failure": self.failure,
            "failed_phase": self.failed_phase,
            "mean_speed": self.mean_speed,
            "nominal_speed": self.nominal_speed,
            "speed_error": None if self.mean_speed is None else self.mean_speed / self.nominal_speed - 1.0,
            "nominal_period": self.nominal_period,
            "nominal_step_length": self.nominal_step_length,
            "step_length_error_mm": 1000.0 * max(errors) if errors else None,
            "max_slip_mm": max(slips) if slips else None,
            "max_friction_ratio": _finite(self.max_friction_ratio),
            "min_normal_force": _finite(self.min_normal_force),
            "peak_torque": self.peak_torque,
            "max_impact_state_error": max((i["state_error"] for i in self.impacts), default=None),
            "wall_time_s": self.wall_time,
            "wall_time_per_step_s": self.wall_time / max(self.steps_walked, 1),
            "cpu_time_s": self.cpu_time,
            "sim_time_s": self.sim_time,
            "steps": steps,
            "stances": self.stances,
            "impacts": self.impacts,
        }


def _finite(v):
    return float(v) if np.isfinite(v) else None


class Stance:
    """One stance of one foot: touchdown to lift-off.

    The spherical foot (radius r) turns with its shank, by the shank's absolute angle a; rolling
    moves its centre by −r Δa without any sliding.  The slip is the sliding of the contact point,
    Δx + r Δa; the travel of the centre (the toolkit's foot point), Δx, is kept beside it."""

    def __init__(self, leg, t_on, x_on, angle_on, radius):
        self.leg, self.t_on, self.x_on, self.angle_on, self.radius = leg, t_on, x_on, angle_on, radius
        self.t_off = None
        self.max_slip = 0.0
        self.max_travel = 0.0
        self.max_ratio = 0.0
        self.min_normal = math.inf

    def slip(self, x, angle) -> float:
        """The slide of the contact point since touchdown for the foot centre at x, shank angle."""
        return abs(x - self.x_on + self.radius * (angle - self.angle_on))

    def update(self, x, angle):
        self.max_travel = max(self.max_travel, abs(x - self.x_on))
        self.max_slip = max(self.max_slip, self.slip(x, angle))

    def as_dict(self):
        return {
            "leg": self.leg,
            "t_on": self.t_on,
            "t_off": self.t_off,
            "slip_mm": 1000.0 * self.max_slip,
            "foot_travel_mm": 1000.0 * self.max_travel,
            "max_friction_ratio": self.max_ratio if self.max_ratio > 0 else None,
            "min_normal_force": None if math.isinf(self.min_normal) else self.min_normal,
        }


def step_record(index, t_start, t_end, advance, peak, impacts, stances, period_nom, d_nom):
    """One gait cycle's numbers (stances that began in the cycle)."""
    mine = [s for s in stances if t_start - 1e-9 <= s["t_on"] < t_end]
    ratios = [s["max_friction_ratio"] for s in mine if s["max_friction_ratio"] is not None]
    normals = [s["min_normal_force"] for s in mine if s["min_normal_force"] is not None]
    period = t_end - t_start
    length = abs(advance)
    return {
        "step": index,
        "survived": True,
        "t_start": t_start,
        "t_end": t_end,
        "period": period,
        "period_nominal": period_nom,
        "step_length": length,
        "step_length_nominal": abs(d_nom),
        "speed": length / period,
        "slip_mm": [s["slip_mm"] for s in mine],
        "stance_legs": [s["leg"] for s in mine],
        "max_friction_ratio": max(ratios) if ratios else None,
        "min_normal_force": min(normals) if normals else None,
        "peak_torque": peak,
        "impacts": [
            {
                "foot": imp["foot"],
                "t": imp["t"],
                "state_error": imp["state_error"],
                "trailing_lift_off": imp["trailing_lift_off"],
                "double_support_s": imp["double_support_s"],
            }
            for imp in impacts
        ],
    }
