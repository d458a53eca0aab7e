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

The physics runs a control period at a time inside MuJoCo (``mj_step`` with ``nstep``) where
the period starts settled (a foot on the floor, no contact change being debounced) and ends as it
started (the feet's raw contacts, the sign of θ̇ in a lift phase, no time limit or fall).  Any
other period is stepped again from its saved start one physics step at a time (MuJoCo is
deterministic given ``mjSTATE_INTEGRATION``), so the contact events, their times and the phase
logic are those of a loop that looks after every physics step (`WalkSettings.every_step`).  In a
quiet period the running extremes of the stances (slip, friction ratio, normal force) and the
fall checks are sampled at its end only.

The report is that of :mod:`.record`.  The walk fails when θ leaves its bounds, a knee or hip
reaches the floor, the stance foot slides farther than `max_slip`, no foot touches the floor for
`flight_time`, or a phase lasts longer than `max_phase_time`.
"""

from __future__ import annotations

import dataclasses
import math
import operator
import time

import numpy as np

from .. import model as toolkit_model
from ..gait import PHASE_DIRECTION
from ..hybrid import HybridSolution
from ..params import RobotParams
from .contact import Debounced, FootSensor
from .law import BACKENDS, CompiledLaw
from .mapping import mujoco_state, mujoco_torque, stance_of_phase, toolkit_state
from .mjcf import LEGS, ContactSettings, FloorStep, build_model
from .record import Stance, WalkResult, step_record

__all__ = ["WalkSettings", "WalkResult", "walk", "nominal_cycle", "floor_patch"]

_OTHER = {"hind": "front", "front": "hind"}
_UNCHANGED = dict.fromkeys(LEGS, False)  # no debounced contact changed
_RATES = {"hind": (3, 4), "front": (5, 6)}  # qpos/qvel indices of each leg's hip and knee
LAW_SWITCHES = ("contact", "confirmed")  # WalkSettings.law_switch
PATCH_HALF_WIDTH = 0.02  # [m] the floor patch of `floor_height` around the first front landing


@dataclasses.dataclass(frozen=True)
class WalkSettings:
    """Settings of a MuJoCo walk.

    Arguments:
        steps: gait cycles to walk, ≥ 1.
        control_period: physics steps per law evaluation (zero-order hold), ≥ 1.  The default,
            5 (0.25 ms at the default 5e-5 s time step): with 20 (1 ms) the constraint PD reaches
            the realisable gait's first impact 9 ms late and 51 away in ‖Δx‖ (0.08 ms early and
            0.23 with 5).
        contact_force: a foot touches the floor when its normal force exceeds this [N], > 0.
        debounce: hold time [s] of a contact change before it counts, ≥ 0.
        max_phase_time: a phase longer than this [s] fails the walk, > 0.
        flight_time: both feet off the floor for this long [s] fails the walk, > 0.
        theta_bounds: (θmin, θmax) [rad] of the stance ankle; outside, the robot fell.
        max_slip: the stance foot sliding farther than this [m] within its stance (the slide of
            the contact point, :class:`.record.Stance`) fails the walk as slipped, > 0: the
            counterpart of the full model's friction-cone verdict, measured as what sliding does
            (10 mm, a sixth of the realisable gait's 63.6 mm step; its walks slide < 1 mm).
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
        every_step: look at the state after every physics step, quiet or not (the reference the
            default's replay of eventful periods reproduces; slower).
        law_backend: how the law is evaluated (:class:`.law.CompiledLaw`): "auto" (numpy for the
            toolkit's laws, else jitted JAX), "numpy" or "jax".
    """

    steps: int = 20
    control_period: int = 5
    contact_force: float = 1.0
    debounce: float = 0.002
    max_phase_time: float = 2.0
    flight_time: float = 0.02
    theta_bounds: tuple[float, float] = (0.0, math.pi)
    max_slip: float = 0.01
    record_every: int = 20
    stop_after_impacts: int | None = None
    initial_sink: float = 2e-5
    law_switch: str = "contact"
    every_step: bool = False
    law_backend: str = "auto"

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
        if not self.max_slip > 0:
            raise ValueError(f"`max_slip` must be > 0 m, got {self.max_slip}")
        if not 0.0 <= self.initial_sink < 0.01:
            raise ValueError(f"`initial_sink` must be in [0, 0.01) m, got {self.initial_sink}")
        if self.law_switch not in LAW_SWITCHES:
            raise ValueError(f"`law_switch` must be 'contact' or 'confirmed', got {self.law_switch!r}")
        if self.law_backend not in BACKENDS:
            raise ValueError(f"`law_backend` must be one of {', '.join(BACKENDS)}, got {self.law_backend!r}")
        if int(self.record_every) < 1:
            raise ValueError(f"`record_every` must be >= 1, got {self.record_every}")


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


def floor_patch(x_front_landing: float, height: float | None) -> FloorStep | None:
    """The floor patch of :func:`walk`'s `floor_height`: ± PATCH_HALF_WIDTH around the first
    front-foot landing point, the floor of ``full.bump_floor(height, cycles)`` (the front foot
    lands on it and lifts off it in the next cycle; the hind foot stays on the level floor)."""
    if height is None or height == 0.0:
        return None
    return FloorStep(x_front_landing - PATCH_HALF_WIDTH, x_front_landing + PATCH_HALF_WIDTH, float(height))


class _Walker:
    """One walk's MuJoCo model, law and bookkeeping between physics steps (driven by :func:`walk`)."""

    def __init__(self, sol, law, params, contact, settings, x0, friction, floor_height, support_law):
        import mujoco

        self.mujoco, self.settings = mujoco, settings
        x_nom, self.pre_nom, (x_front_land, self.d_nom), self.period_nom = nominal_cycle(sol, params)
        x0 = x_nom if x0 is None else np.asarray(x0, dtype=float)
        self.model = m = build_model(params, contact, friction, floor_patch(x_front_land, floor_height))
        self.data = d = mujoco.MjData(m)
        d.qpos[:], d.qvel[:] = mujoco_state(params, x0[:5], x0[5:], "hind", 0.0)
        d.qpos[1] -= settings.initial_sink  # both feet pressed into the floor: contact from step one
        mujoco.mj_forward(m, d)
        self.dt = float(m.opt.timestep)
        hold_time = settings.control_period * self.dt
        backend = settings.law_backend
        self.law = CompiledLaw(law, sol, params, hold_time, backend)
        self.support = (
            None if support_law is None else CompiledLaw(support_law, sol, params, hold_time, backend)
        )
        self.feet = {leg: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{leg}_foot") for leg in LEGS}
        self.foot_site = {leg: d.site(f"{leg}_foot_site").id for leg in LEGS}
        self.joint_heights = operator.itemgetter(
            *(d.site(f"{leg}_{j}_site").id for leg in LEGS for j in ("knee", "hip"))
        )
        self.qpos, self.qvel, self.site_xpos = d.qpos, d.qvel, d.site_xpos  # views, fixed buffers
        self.radius = contact.foot_radius
        self.buffer = np.zeros(6)
        self.state_spec = mujoco.mjtState.mjSTATE_INTEGRATION
        self.saved = np.zeros(mujoco.mj_stateSize(m, self.state_spec))

        self.sense = FootSensor(mujoco, m, d, self.feet, self.buffer)
        self.forces = self.sense()
        self.raw = dict.fromkeys(LEGS, True)  # the feet's raw contacts after the last physics step
        self.touching = {leg: Debounced(True, settings.debounce) for leg in LEGS}  # double support
        self.stance_of = {leg: self._new_stance(leg, 0.0) for leg in LEGS}
        self.airborne = dict.fromkeys(LEGS, False)  # a foot lands only after it has left the floor
        self.trailing = {"hind": None, "front": {"impact": None, "t_impact": 0.0}}  # must lift off
        self.stances, self.impacts, self.cycles = [], [], []
        self.k, self.phase_start = 0, 0.0
        self.z, self.z_phase = self.law.nominal_start(0), 0
        self.pending = None  # the swing foot's first contact, not yet confirmed
        self.cycle_start_t, self.cycle_start_x, self.cycle_peak = 0.0, self._foot_x("hind"), 0.0
        self.peak, self.failure, self.failed_phase, self.flight_since = 0.0, None, None, None
        self.trace_t, self.trace_qpos, self.trace_phase = [], [], []
        self.n_impacts, self.i, self.t = 0, 0, 0.0
        self.qpos_before, self.qvel_before = d.qpos.copy(), d.qvel.copy()
        self.max_steps = int(round((settings.steps * self.period_nom * 3.0 + 1.0) / self.dt))

    # --- MuJoCo's state, read -------------------------------------------------------------
    def _foot_x(self, leg):
        return float(self.site_xpos[self.foot_site[leg], 0])

    def _shank_angle(self, leg):  # absolute angle of the shank up to a constant
        a, b = _RATES[leg]
        qpos = self.qpos
        return float(qpos[2] + qpos[a] + qpos[b])

    def _theta(self, stance):
        """θ of stance leg `stance` in (−π/2, 3π/2]."""
        offset = 0.0 if stance == "hind" else math.pi
        return (self._shank_angle(stance) + offset + 0.5 * math.pi) % (2 * math.pi) - 0.5 * math.pi

    def _thetadot(self, stance):
        a, b = _RATES[stance]
        qvel = self.qvel
        return float(qvel[2] + qvel[a] + qvel[b])

    def _new_stance(self, leg, t_on):
        return Stance(leg, t_on, self._foot_x(leg), self._shank_angle(leg), self.radius)

    def _fall(self, stance) -> str | None:
        """Why the robot has fallen (None: it has not)."""
        lo, hi = self.settings.theta_bounds
        theta = self._theta(stance)
        if not lo < theta < hi:
            return f"fell: θ = {theta:.3f} rad left ({lo:g}, {hi:g}) in phase {self.k + 1}"
        if min(self.joint_heights(self.site_xpos[:, 2].tolist())) < 0.0:
            return f"fell: a knee or hip reached the floor in phase {self.k + 1}"
        if not math.isfinite(sum(self.qpos.tolist())):  # a NaN or an infinity anywhere
            return f"MuJoCo state not finite in phase {self.k + 1}"
        st = self.stance_of.get(stance)
        if st is not None and self.touching[stance].on:
            slide = st.slip(self._foot_x(stance), self._shank_angle(stance))
            if slide > self.settings.max_slip:
                return (
                    f"slipped: the {stance} foot slid {1000 * slide:.1f} mm in its stance "
                    f"(limit {1000 * self.settings.max_slip:g} mm) in phase {self.k + 1}"
                )
        return None

    def _fail(self, why: str, phase: int) -> None:
        self.failure, self.failed_phase = why, phase + 1

    # --- the law --------------------------------------------------------------------------
    def control(self) -> bool:
        """Evaluate the law and set MuJoCo's motors; False when it gave a non-finite torque.

        From the swing foot's first contact on, the law is the next phase's, in the landed foot's
        coordinates, as in the toolkit's hybrid model (the report still waits for the debounced
        confirmation; a graze that is not confirmed hands back the phase)."""
        kc, tc = self.k, self.t - self.phase_start
        if self.pending is not None and self.settings.law_switch == "contact":
            kc, tc = (self.k + 1) % 4, self.t - self.pending["t"]
        if kc != self.z_phase:
            self.z, self.z_phase = self.law.nominal_start(kc), kc
        sc = stance_of_phase(kc)
        q, qd = toolkit_state(self.qpos, self.qvel, sc)
        single = self.raw[sc] and not self.raw[_OTHER[sc]]
        fn = self.law if self.support is None or single else self.support
        u, self.z = fn(kc, tc, q, qd, self.z)
        values = u.tolist()
        if not math.isfinite(sum(values)):  # MuJoCo would warn and reset its state
            self._fail(f"the law gave a non-finite torque in phase {kc + 1} at t = {self.t:.4f} s", kc)
            return False
        self.data.ctrl[:] = mujoco_torque(u, sc)
        u_max = max(map(abs, values))
        self.peak, self.cycle_peak = max(self.peak, u_max), max(self.cycle_peak, u_max)
        return True

    # --- one period of physics --------------------------------------------------------------
    def advance(self, n: int) -> bool:
        """Step the physics `n` steps with the motors held; True when the walk has ended."""
        mujoco, m, d = self.mujoco, self.model, self.data
        every = self.settings.record_every
        if not self.settings.every_step and (-self.i) % every < n:
            self._record()  # a trace sample falls in the period: its start's state
        if not self.settings.every_step and self._settled():
            mujoco.mj_getState(m, d, self.saved, self.state_spec)
            mujoco.mj_step(m, d, nstep=n)
            forces = self.sense()
            if self._quiet(forces):
                self.i += n
                self._after_quiet(forces)
                return False
            mujoco.mj_setState(m, d, self.saved, self.state_spec)
        for _ in range(n):
            if self.settings.every_step and self.i % every == 0:
                self._record()
            if self.k % 2 == 1:  # swing phase: keep the state before the step, the pre-impact state
                self.qpos_before[:], self.qvel_before[:] = d.qpos, d.qvel
            mujoco.mj_step(m, d)
            self.i += 1
            if self._after_step():
                return True
        return False

    def _record(self):
        self.trace_t.append(self.t)
        self.trace_qpos.append(self.data.qpos.copy())
        self.trace_phase.append(self.k)

    def _settled(self) -> bool:
        """Whether a period may be stepped at once: no contact change is being debounced and a
        foot is on the floor.  A raw contact that flips and flips back inside the period then
        changes nothing in the step-by-step loop either (it starts no debounce that could come
        due, cancels none, and resets no flight timer), so the period's ends tell it all."""
        raw, touching = self.raw, self.touching
        return (
            (raw["hind"] or raw["front"])
            and touching["hind"].pending_since is None
            and touching["front"].pending_since is None
        )

    def _quiet(self, forces) -> bool:
        """Whether the period just stepped from a settled start changed nothing discrete (module
        docstring), its end's contact `forces` given: then its end stands for all its steps."""
        s, t, normal = self.settings, float(self.data.time), forces.normal
        if (normal["hind"] > s.contact_force) != self.raw["hind"] or (
            normal["front"] > s.contact_force
        ) != self.raw["front"]:
            return False
        stance = stance_of_phase(self.k)
        if self.k % 2 == 0 and PHASE_DIRECTION[self.k] * self._thetadot(stance) <= 0.0:
            return False
        return not (t - self.phase_start > s.max_phase_time or self._fall(stance) is not None)

    # --- bookkeeping after a physics step ---------------------------------------------------
    def _after_quiet(self, forces) -> None:
        """The bookkeeping of a quiet period's end (:meth:`_quiet`): no contact, debounce, phase
        or fall changed, so of :meth:`_after_step` only the time, the forces and the stances'
        running extremes move."""
        self.t = float(self.data.time)
        self.forces = forces
        self._update_stances(_UNCHANGED, stance_of_phase(self.k))

    def _after_step(self) -> bool:
        """Contacts, stances, falls and phase switches after a physics step; True when the walk
        has ended (failed, or walked its steps)."""
        s, d = self.settings, self.data
        self.t = t = float(d.time)
        self.forces = self.sense()
        self.raw = {leg: self.forces.normal[leg] > s.contact_force for leg in LEGS}
        changed = {leg: self.touching[leg].update(self.raw[leg], t) for leg in LEGS}
        stance = stance_of_phase(self.k)
        self._update_stances(changed, stance)
        why = self._fall(stance)
        if why is None and t - self.phase_start > s.max_phase_time:
            swing = _OTHER[stance]
            why = f"phase {self.k + 1} did not end within {s.max_phase_time:g} s" + (
                ""
                if self.airborne[swing]
                else f": the {swing} foot never left the floor (stuck in double support)"
            )
        if not (self.raw["hind"] or self.raw["front"]):
            self.flight_since = t if self.flight_since is None else self.flight_since
            if t - self.flight_since > s.flight_time:
                why = (
                    f"both feet off the floor for {s.flight_time * 1000:g} ms in phase {self.k + 1} "
                    "(lost the stance foot)"
                )
        else:
            self.flight_since = None
        if why is not None:
            self._fail(why, self.k)
            return True
        if self.k % 2 == 0:
            if PHASE_DIRECTION[self.k] * self._thetadot(stance) <= 0.0:
                self.k, self.phase_start = self.k + 1, t
                self.z, self.z_phase = self.law.nominal_start(self.k), self.k
            return False
        return self._landing(stance)

    def _update_stances(self, changed, stance):
        """Slip of every foot on the floor; single-support forces of the stance foot."""
        t, hold = self.t, self.settings.debounce
        qpos, foot_x = self.qpos.tolist(), self.site_xpos[:, 0].tolist()
        for leg in LEGS:
            touching, st = self.touching[leg], self.stance_of.get(leg)
            if changed[leg] and touching.on:
                st = self.stance_of[leg] = self._new_stance(leg, touching.onset)
                self.airborne[leg] = False
            if st is None:
                continue
            i, j = _RATES[leg]
            st.update(foot_x[self.foot_site[leg]], qpos[2] + qpos[i] + qpos[j])
            if changed[leg] and not touching.on:
                self.airborne[leg] = True
                st.t_off = touching.onset
                self.stances.append(st.as_dict())
                self.stance_of[leg] = None
                tr = self.trailing.get(leg)
                if tr is not None and tr.get("impact") is not None:
                    tr["impact"]["trailing_lift_off"] = True
                    tr["impact"]["double_support_s"] = st.t_off - tr["t_impact"]
                self.trailing[leg] = None
        swing = _OTHER[stance]
        st = self.stance_of.get(stance)
        single = self.touching[stance].on and not self.raw[swing] and not self.touching[swing].on
        if st is not None and single and t - self.touching[stance].onset > hold:
            normal = self.forces.normal[stance]
            st.min_normal = min(st.min_normal, normal)
            if normal > self.settings.contact_force:
                st.max_ratio = max(st.max_ratio, self.forces.tangential[stance] / normal)

    def _landing(self, stance) -> bool:
        """A swing phase's landing: the first contact (pending), its confirmation (the impact,
        the phase switch, a completed cycle after phase 4); True when the walk has its steps."""
        s, t, swing = self.settings, self.t, _OTHER[stance]
        if self.raw[swing] and self.pending is None and self.airborne[swing]:
            q, qd = toolkit_state(self.qpos_before, self.qvel_before, stance)
            x_mj = np.concatenate([q, qd])
            self.pending = {
                "foot": swing,
                "t": t,
                "x": self._foot_x(swing),
                "state": x_mj.tolist(),
                "state_error": float(np.linalg.norm(x_mj - self.pre_nom[self.k // 2])),
                "trailing_lift_off": False,
                "double_support_s": None,
            }
        elif not self.raw[swing] and not self.touching[swing].on:
            self.pending = None  # a graze or a bounce before confirmation: not an impact yet
        if self.pending is None or not self.touching[swing].on:
            return False
        impact, self.pending = self.pending, None
        self.impacts.append(impact)
        if self.touching[stance].on:  # the old stance foot is now the trailing foot: watch it lift
            self.trailing[stance] = {"impact": impact, "t_impact": impact["t"]}
        else:  # it left the floor while the landing was being confirmed
            impact["trailing_lift_off"] = True
            impact["double_support_s"] = self.touching[stance].onset - impact["t"]
        self.n_impacts += 1
        if self.k == 3:
            x_h = impact["x"]
            self.cycles.append(
                dict(
                    t_start=self.cycle_start_t,
                    t_end=impact["t"],
                    advance=x_h - self.cycle_start_x,
                    peak=self.cycle_peak,
                    impacts=self.impacts[-2:],
                )
            )
            self.cycle_start_t, self.cycle_start_x, self.cycle_peak = impact["t"], x_h, 0.0
        self.k = (self.k + 1) % 4
        self.phase_start = impact["t"] if s.law_switch == "contact" else t
        if self.z_phase != self.k:
            self.z, self.z_phase = self.law.nominal_start(self.k), self.k
        return self.done()

    def done(self) -> bool:
        s = self.settings
        return len(self.cycles) >= s.steps or (
            s.stop_after_impacts is not None and self.n_impacts >= s.stop_after_impacts
        )

    # --- the report -----------------------------------------------------------------------
    def result(self, wall: float, cpu: float) -> WalkResult:
        stances = list(self.stances)
        for leg in LEGS:
            if self.stance_of.get(leg) is not None:
                stances.append(self.stance_of[leg].as_dict())
        stances.sort(key=lambda s: s["t_on"])
        steps = [
            step_record(n + 1, stances=stances, period_nom=self.period_nom, d_nom=self.d_nom, **raw)
            for n, raw in enumerate(self.cycles)
        ]
        mean_speed = abs(sum(s["step_length"] for s in steps)) / steps[-1]["t_end"] if steps else None
        ratios = [s["max_friction_ratio"] for s in stances if s["max_friction_ratio"] is not None]
        normals = [s["min_normal_force"] for s in stances if s["min_normal_force"] is not None]
        return WalkResult(
            survived=self.failure is None and self.done(),
            steps_walked=len(steps),
            failure=self.failure,
            steps=steps,
            stances=stances,
            impacts=self.impacts,
            peak_torque=self.peak,
            mean_speed=mean_speed,
            nominal_speed=abs(self.d_nom) / self.period_nom,
            nominal_period=self.period_nom,
            nominal_step_length=abs(self.d_nom),
            max_friction_ratio=max(ratios) if ratios else float("nan"),
            min_normal_force=min(normals) if normals else float("nan"),
            wall_time=wall,
            sim_time=self.t,
            trace={
                "t": np.asarray(self.trace_t),
                "qpos": np.asarray(self.trace_qpos),
                "phase": np.asarray(self.trace_phase),
            },
            mj_model=self.model,
            cpu_time=cpu,
            failed_phase=self.failed_phase,
        )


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
            point (:func:`floor_patch`): the front foot lands on it, the hind foot and the next
            landings do not.
        support_law: the law outside single support, when the stance foot is off the floor or the
            other foot is on it (None: `law` throughout).  The transverse laws assume a pinned
            stance foot and a free swing foot; outside that their integral-of-motion feedback
            acts on a θ̇ that the torques move directly, and it chatters at the torque limit.
    """
    params = RobotParams() if params is None else params
    contact = ContactSettings() if contact is None else contact
    settings = WalkSettings() if settings is None else settings
    walker = _Walker(sol, law, params, contact, settings, x0, friction, floor_height, support_law)
    return run_walker(walker)


def run_walker(walker: _Walker) -> WalkResult:
    """Drive a prepared walker to its end: the law every control period, the physics between."""
    period = int(walker.settings.control_period)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    ended = False
    while walker.i < walker.max_steps and not ended:
        if walker.i % period == 0 and not walker.control():
            break
        ended = walker.advance(min(period - walker.i % period, walker.max_steps - walker.i))
    if not ended and walker.failure is None:
        walker._fail("time limit of the run reached", walker.k)
    return walker.result(time.perf_counter() - wall0, time.process_time() - cpu0)
