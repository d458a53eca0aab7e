"""Walking in MuJoCo under a toolkit torque law: phase logic, contact events, per-step report.

The MuJoCo model of :mod:`.mjcf` starts at the toolkit's nominal start state (plus errors), hind
foot at x = 0.  Every `control_period` physics steps the state is mapped into the toolkit's
coordinates for the current stance leg (:func:`.mapping.toolkit_state`) and the law gives the
torques, held over the period (:class:`.law.CompiledLaw`, saturated at the torque limit).  Phases
switch on events of MuJoCo's state, as in the toolkit's hybrid model:

* lift phases 1/3 end when θ̇ (toolkit coordinates) reaches 0;
* swing phases 2/4 end when the swing foot's contact is confirmed (normal force above
  `contact_force` for `debounce` seconds) after it had left the floor (confirmed likewise); the
  stance label then passes to the landed foot.  A trailing foot that never leaves the floor
  leaves the robot in double support, and the swing phase times out.  By default the *law*
  switches at the swing foot's first contact, as the toolkit's impact does: from then on it is the
  next phase's law in the landed foot's coordinates (`WalkSettings.law_switch`).

Outside single support (the stance foot off the floor, or both feet on it) the law can be
replaced by another one (`support_law`, e.g. the constraint PD): the transverse laws' feedback of
the integral of motion needs the pinned stance foot of their model.

A gait *step* here is one cycle of the gait (both feet land once; its step length is the toolkit's
d, the advance per cycle).  Per step the report gives the period and step length against the
nominal, the slip of each stance foot (the horizontal travel of the foot between its touchdown
and its lift-off), the largest friction ratio |F_t|/F_n and the smallest normal force of the stance
foot in single support, what the trailing foot did after each impact (whether and when it left
the floor: the double-support time), the peak torque and the distance ‖x − x*‖ of the state
(toolkit coordinates) from the nominal pre-impact state at each impact.  The walk fails when θ
leaves its bounds, a knee or hip reaches the floor, no foot touches the floor for `flight_time`,
or a phase lasts longer than `max_phase_time`.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from .. import model as toolkit_model
from ..gait import PHASE_DIRECTION
from ..hybrid import HybridSolution
from ..params import RobotParams
from .contact import Debounced, foot_forces
from .law import CompiledLaw
from .mapping import mujoco_state, mujoco_torque, stance_of_phase, toolkit_state
from .mjcf import LEGS, ContactSettings, FloorStep, build_model

__all__ = ["WalkSettings", "WalkResult", "walk", "nominal_cycle"]

_OTHER = {"hind": "front", "front": "hind"}
LAW_SWITCHES = ("contact", "confirmed")  # WalkSettings.law_switch


@dataclasses.dataclass(frozen=True)
class WalkSettings:
    """Settings of a MuJoCo walk.

    Arguments:
        steps: gait cycles to walk, ≥ 1.
        control_period: physics steps per law evaluation (zero-order hold), ≥ 1.
        contact_force: a foot touches the floor when its normal force exceeds this [N], > 0.
        debounce: hold time [s] of a contact change before it counts, ≥ 0.
        max_phase_time: a phase longer than this [s] fails the walk, > 0.
        flight_time: both feet off the floor for this long [s] fails the walk, > 0.
        theta_bounds: (θmin, θmax) [rad] of the stance ankle; outside, the robot fell.
        record_every: physics steps between stored trace samples (for plots and video), ≥ 1.
        stop_after_impacts: end the walk after this many confirmed impacts (None: `steps` cycles).
        initial_sink: the robot starts this much [m] lower than the nominal start, both feet pressed
            into the floor, ≥ 0.  MuJoCo's contact acts only at negative distance, and the nominal
            start has both feet exactly on the floor: with 0 the first physics step is a free fall
            of the whole robot, in which the torques spin the unloaded links (θ̇ falls from 3.71 to
            3.36 rad/s in 0.1 ms on the bundled realisable gait) and a transverse law fires.  The
            default, 20 µm, is what the stiff contact pushes out within a few steps; 0.2 mm delayed
            the first impact by 2.5 ms instead of 0.6 ms (with docs/model.md §13's contact).
        law_switch: when the law passes to the next phase at a landing: "contact", at the swing
            foot's first contact (the toolkit's impact; the phase's report still waits for the
            confirmation), or "confirmed", after the debounce (the law tracks the finished swing
            for those 2 ms).  On the bundled realisable gait (20 steps, the default contact) the
            SDP law of a `--weights 0.1 1600 8 0.01` controller walks 20 either way, at +0.4 %
            speed and 1.5 mm worst step-length error with "contact", −17 % and 9.4 mm with
            "confirmed"; the constraint PD walks 20 steps with "contact" and 9 with "confirmed".
    """

    steps: int = 20
    control_period: int = 5
    contact_force: float = 1.0
    debounce: float = 0.002
    max_phase_time: float = 2.0
    flight_time: float = 0.02
    theta_bounds: tuple[float, float] = (0.0, math.pi)
    record_every: int = 20
    stop_after_impacts: int | None = None
    initial_sink: float = 2e-5
    law_switch: str = "contact"

    def __post_init__(self):
        if int(self.steps) < 1:
            raise ValueError(f"`steps` must be >= 1, got {self.steps}")
        if int(self.control_period) < 1:
            raise ValueError(f"`control_period` must be >= 1 physics step, got {self.control_period}")
        if not self.contact_force > 0 or not self.debounce >= 0:
            raise ValueError(
                f"`contact_force` must be > 0 N and `debounce` >= 0 s, got {self.contact_force}, {self.debounce}"
            )
        if not self.max_phase_time > 0 or not self.flight_time > 0:
            raise ValueError("`max_phase_time` and `flight_time` must be > 0 s")
        if not 0.0 <= self.initial_sink < 0.01:
            raise ValueError(f"`initial_sink` must be in [0, 0.01) m, got {self.initial_sink}")
        if self.law_switch not in LAW_SWITCHES:
            raise ValueError(f"`law_switch` must be 'contact' or 'confirmed', got {self.law_switch!r}")
        if int(self.record_every) < 1:
            raise ValueError(f"`record_every` must be >= 1, got {self.record_every}")


@dataclasses.dataclass
class WalkResult:
    """What a walk did (see the module docstring); `trace` holds t, qpos, phase samples."""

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

    def summary(self) -> dict:
        """The JSON-able report (without the trace)."""
        steps = self.steps
        errors = [abs(s["step_length"] - self.nominal_step_length) for s in steps]
        slips = [s["slip_mm"] for s in self.stances if s["slip_mm"] is not None]
        return {
            "survived": self.survived,
            "steps_walked": self.steps_walked,
            "failure": self.failure,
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
            "sim_time_s": self.sim_time,
            "steps": steps,
            "stances": self.stances,
            "impacts": self.impacts,
        }


def _finite(v):
    return float(v) if np.isfinite(v) else None


def nominal_cycle(sol: HybridSolution, params: RobotParams):
    """(x0, pre-impact states (2, 10), landing x of the front and hind feet, period) of the nominal
    cycle, the hind foot at x = 0."""
    from ..full import nominal_start

    ph = sol.phases
    pre = []
    for k in (1, 3):
        q, dq, _ = ph.curve(k).full(ph.theta_end[k])
        pre.append(np.concatenate([np.asarray(q), np.asarray(dq) * float(ph.thetadot_end[k])]))
    x_front = float(toolkit_model.swing_foot(params, sol.impact_q[0])[0])
    x_hind = x_front + float(toolkit_model.swing_foot(params, sol.impact_q[1])[0])
    return np.asarray(nominal_start(sol)), np.stack(pre), (x_front, x_hind), float(np.sum(ph.duration))


class _Stance:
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

    def update(self, x, angle):
        self.max_travel = max(self.max_travel, abs(x - self.x_on))
        self.max_slip = max(self.max_slip, abs(x - self.x_on + self.radius * (angle - self.angle_on)))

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


def walk(
    sol: HybridSolution,
    law,
    params: RobotParams | None = None,
    contact: ContactSettings | None = None,
    settings: WalkSettings | None = None,
    x0=None,
    friction: float | None = None,
    floor_height: float | None = None,
    support_law=None,
) -> WalkResult:
    """Walk `settings.steps` gait cycles in MuJoCo under `law` (module docstring).

    Arguments:
        sol: nominal reduced solution of the gait (phases, nominal timing).
        law: a toolkit torque law (full.NominalTorque, full.ConstraintPD, TransverseFeedback, …).
        params: robot parameters (default Table 1); contact: MuJoCo settings; settings: the walk's.
        x0: initial toolkit state (10,) in hind-stance coordinates (default the nominal start).
        friction: μ of the feet (default params.friction).
        floor_height: a floor patch of this height [m] (±) around the first front-foot landing
            point (±2 cm): the front foot lands on it, the hind foot and the next landings do not.
        support_law: the law outside single support, when the stance foot is off the floor or the
            other foot is on it (None: `law` throughout).  The transverse laws assume a pinned
            stance foot and a free swing foot; outside that their integral-of-motion feedback
            acts on a θ̇ that the torques move directly, and it chatters at the torque limit.
    """
    import mujoco

    params = RobotParams() if params is None else params
    contact = ContactSettings() if contact is None else contact
    settings = WalkSettings() if settings is None else settings
    x_nom, pre_nom, (x_front_land, x_hind_land), period_nom = nominal_cycle(sol, params)
    x0 = x_nom if x0 is None else np.asarray(x0, dtype=float)
    step_patch = None
    if floor_height is not None and floor_height != 0.0:
        step_patch = FloorStep(x_front_land - 0.02, x_front_land + 0.02, float(floor_height))
    mj_model = build_model(params, contact, friction, step_patch)
    data = mujoco.MjData(mj_model)
    data.qpos[:], data.qvel[:] = mujoco_state(params, x0[:5], x0[5:], "hind", 0.0)
    data.qpos[1] -= settings.initial_sink  # both feet pressed into the floor: contact from step one
    mujoco.mj_forward(mj_model, data)

    dt = float(mj_model.opt.timestep)
    law_fn = CompiledLaw(law, sol, params, settings.control_period * dt)
    support_fn = (
        None if support_law is None else CompiledLaw(support_law, sol, params, settings.control_period * dt)
    )
    feet = {leg: mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_GEOM, f"{leg}_foot") for leg in LEGS}
    foot_site = {leg: data.site(f"{leg}_foot_site").id for leg in LEGS}
    joint_sites = [data.site(f"{leg}_{j}_site").id for leg in LEGS for j in ("knee", "hip")]
    rate_index = {leg: (3, 4) if leg == "hind" else (5, 6) for leg in LEGS}
    buffer = np.zeros(6)
    lo, hi = settings.theta_bounds
    hold = settings.debounce

    forces = foot_forces(mujoco, mj_model, data, feet, buffer)
    raw = dict.fromkeys(LEGS, True)  # the feet's raw contacts after the last physics step
    touching = {leg: Debounced(True, hold) for leg in LEGS}  # double support at the nominal start
    radius = contact.foot_radius

    def shank_angle(leg):  # absolute angle of the shank up to a constant
        a, b = rate_index[leg]
        return float(data.qpos[2] + data.qpos[a] + data.qpos[b])

    def new_stance(leg, t_on):
        return _Stance(leg, t_on, float(data.site_xpos[foot_site[leg]][0]), shank_angle(leg), radius)

    stance_of = {leg: new_stance(leg, 0.0) for leg in LEGS}
    airborne = dict.fromkeys(LEGS, False)  # a foot lands only after it has left the floor
    stances, impacts, steps = [], [], []
    k, phase_t, z = 0, 0.0, law_fn.nominal_start(0)
    z_phase = 0
    pending_impact = None  # the swing foot's first contact, not yet confirmed
    cycle_start_t, cycle_start_x, cycle_peak = 0.0, float(data.site_xpos[foot_site["hind"]][0]), 0.0
    trailing = {"hind": None, "front": {"impact": None, "t_impact": 0.0}}  # a foot that must lift off
    peak, u, failure, flight_since = 0.0, np.zeros(4), None, None
    trace_t, trace_qpos, trace_phase = [], [], []
    n_impacts, t, i = 0, 0.0, 0
    qpos_before, qvel_before = data.qpos.copy(), data.qvel.copy()
    wall0 = time.perf_counter()
    max_steps = int(round((settings.steps * period_nom * 3.0 + 1.0) / dt))

    while i < max_steps:
        stance = stance_of_phase(k)
        swing = "front" if stance == "hind" else "hind"
        if i % settings.control_period == 0:
            # From the swing foot's first contact on, the law is the next phase's, in the landed
            # foot's coordinates, as in the toolkit's hybrid model (the report still waits for
            # the debounced confirmation; a graze that is not confirmed hands back the phase).
            kc, tc = k, phase_t
            if pending_impact is not None and settings.law_switch == "contact":
                kc, tc = (k + 1) % 4, t - pending_impact["t"]
            if kc != z_phase:
                z, z_phase = law_fn.nominal_start(kc), kc
            sc = stance_of_phase(kc)
            q, qd = toolkit_state(data.qpos, data.qvel, sc)
            single = raw[sc] and not raw[_OTHER[sc]]
            fn = law_fn if support_fn is None or single else support_fn
            u, z = fn(kc, tc, q, qd, z)
            if not np.all(np.isfinite(u)):  # MuJoCo would warn and reset its state
                failure = f"the law gave a non-finite torque in phase {kc + 1} at t = {t:.4f} s"
                break
            data.ctrl[:] = mujoco_torque(u, sc)
            peak = max(peak, float(np.max(np.abs(u))))
            cycle_peak = max(cycle_peak, float(np.max(np.abs(u))))
        if i % settings.record_every == 0:
            trace_t.append(t)
            trace_qpos.append(data.qpos.copy())
            trace_phase.append(k)
        if k % 2 == 1:  # swing phase: keep the state before the step, the pre-impact state
            qpos_before, qvel_before = data.qpos.copy(), data.qvel.copy()
        mujoco.mj_step(mj_model, data)
        i += 1
        t += dt
        phase_t += dt
        forces = foot_forces(mujoco, mj_model, data, feet, buffer)
        raw = {leg: forces.normal[leg] > settings.contact_force for leg in LEGS}
        changed = {leg: touching[leg].update(raw[leg], t) for leg in LEGS}

        # Stances: slip of every foot on the floor; single-support forces of the stance foot.
        for leg in LEGS:
            st = stance_of.get(leg)
            if changed[leg] and touching[leg].on:
                st = stance_of[leg] = new_stance(leg, touching[leg].onset)
                airborne[leg] = False
            if st is None:
                continue
            st.update(float(data.site_xpos[foot_site[leg]][0]), shank_angle(leg))
            if changed[leg] and not touching[leg].on:
                airborne[leg] = True
                st.t_off = touching[leg].onset
                stances.append(st.as_dict())
                stance_of[leg] = None
                tr = trailing.get(leg)
                if tr is not None and tr.get("impact") is not None:
                    tr["impact"]["trailing_lift_off"] = True
                    tr["impact"]["double_support_s"] = st.t_off - tr["t_impact"]
                trailing[leg] = None
        st = stance_of.get(stance)
        single = touching[stance].on and not raw[swing] and not touching[swing].on
        if st is not None and single and t - touching[stance].onset > hold:
            fn = forces.normal[stance]
            st.min_normal = min(st.min_normal, fn)
            if fn > settings.contact_force:
                st.max_ratio = max(st.max_ratio, forces.tangential[stance] / fn)

        # Falls.
        theta = float(data.qpos[2] + data.qpos[rate_index[stance][0]] + data.qpos[rate_index[stance][1]])
        theta = (theta + (0.0 if stance == "hind" else math.pi) + 0.5 * math.pi) % (
            2 * math.pi
        ) - 0.5 * math.pi
        if not lo < theta < hi:
            failure = f"fell: θ = {theta:.3f} rad left ({lo:g}, {hi:g}) in phase {k + 1}"
        elif min(float(data.site_xpos[s][2]) for s in joint_sites) < 0.0:
            failure = f"fell: a knee or hip reached the floor in phase {k + 1}"
        elif phase_t > settings.max_phase_time:
            failure = f"phase {k + 1} did not end within {settings.max_phase_time:g} s" + (
                ""
                if airborne[swing]
                else f": the {swing} foot never left the floor (stuck in double support)"
            )
        if not (raw["hind"] or raw["front"]):
            flight_since = t if flight_since is None else flight_since
            if t - flight_since > settings.flight_time:
                failure = f"both feet off the floor for {settings.flight_time * 1000:g} ms in phase {k + 1} (lost the stance foot)"
        else:
            flight_since = None
        if not np.all(np.isfinite(data.qpos)):
            failure = f"MuJoCo state not finite in phase {k + 1}"
        if failure is not None:
            break

        # Phase switches.
        if k % 2 == 0:
            a, b = rate_index[stance]
            thetadot = float(data.qvel[2] + data.qvel[a] + data.qvel[b])
            if PHASE_DIRECTION[k] * thetadot <= 0.0:
                k, phase_t = k + 1, 0.0
                z, z_phase = law_fn.nominal_start(k), k
            continue
        if raw[swing] and pending_impact is None and airborne[swing]:
            q, qd = toolkit_state(qpos_before, qvel_before, stance)
            x_mj = np.concatenate([q, qd])
            pending_impact = {
                "foot": swing,
                "t": t,
                "x": float(data.site_xpos[foot_site[swing]][0]),
                "state": x_mj.tolist(),
                "state_error": float(np.linalg.norm(x_mj - pre_nom[k // 2])),
                "trailing_lift_off": False,
                "double_support_s": None,
            }
        elif not raw[swing] and not touching[swing].on:
            pending_impact = None  # a graze or a bounce before confirmation: not an impact yet
        if pending_impact is not None and touching[swing].on:
            impacts.append(pending_impact)
            if touching[stance].on:  # the old stance foot is now the trailing foot: watch it lift
                trailing[stance] = {"impact": pending_impact, "t_impact": pending_impact["t"]}
            else:  # it left the floor while the landing was being confirmed
                pending_impact["trailing_lift_off"] = True
                pending_impact["double_support_s"] = touching[stance].onset - pending_impact["t"]
            n_impacts += 1
            if k == 3:
                x_h = pending_impact["x"]
                steps.append(
                    dict(
                        t_start=cycle_start_t,
                        t_end=pending_impact["t"],
                        advance=x_h - cycle_start_x,
                        peak=cycle_peak,
                        impacts=impacts[-2:],
                    )
                )
                cycle_start_t, cycle_start_x, cycle_peak = pending_impact["t"], x_h, 0.0
            t_touch = pending_impact["t"]
            pending_impact = None
            k, phase_t = (k + 1) % 4, (t - t_touch if settings.law_switch == "contact" else 0.0)
            if z_phase != k:
                z, z_phase = law_fn.nominal_start(k), k
            if len(steps) >= settings.steps or (
                settings.stop_after_impacts is not None and n_impacts >= settings.stop_after_impacts
            ):
                break
    else:
        failure = failure or "time limit of the run reached"

    for leg in LEGS:
        if stance_of.get(leg) is not None:
            stances.append(stance_of[leg].as_dict())
    stances.sort(key=lambda s: s["t_on"])
    steps = [
        _step_record(n + 1, stances=stances, period_nom=period_nom, d_nom=x_hind_land, **raw)
        for n, raw in enumerate(steps)
    ]
    wall = time.perf_counter() - wall0
    walked = len(steps)
    done = walked >= settings.steps or (
        settings.stop_after_impacts is not None and n_impacts >= settings.stop_after_impacts
    )
    mean_speed = None
    if walked:
        mean_speed = abs(sum(s["step_length"] for s in steps)) / (steps[-1]["t_end"])
    ratios = [s["max_friction_ratio"] for s in stances if s["max_friction_ratio"] is not None]
    normals = [s["min_normal_force"] for s in stances if s["min_normal_force"] is not None]
    return WalkResult(
        survived=failure is None and done,
        steps_walked=walked,
        failure=failure,
        steps=steps,
        stances=stances,
        impacts=impacts,
        peak_torque=peak,
        mean_speed=mean_speed,
        nominal_speed=abs(x_hind_land) / period_nom,
        nominal_period=period_nom,
        nominal_step_length=abs(x_hind_land),
        max_friction_ratio=max(ratios) if ratios else float("nan"),
        min_normal_force=min(normals) if normals else float("nan"),
        wall_time=wall,
        sim_time=t,
        trace={"t": np.asarray(trace_t), "qpos": np.asarray(trace_qpos), "phase": np.asarray(trace_phase)},
        mj_model=mj_model,
    )


def _step_record(index, t_start, t_end, advance, peak, impacts, stances, period_nom, d_nom):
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
