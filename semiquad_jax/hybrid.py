"""Hybrid zero dynamics: the four-phase reduced simulation with diffrax events (thesis §4.2).

One call simulates one gait cycle of the reduced model α θ̈ + β θ̇² + γ = 0:

* phases 1 and 3 end where θ̇ = 0 (root-found event); the next phase starts at rest;
* phases 2 and 4 end at the swing-foot impact, where θ reaches the curve's end θ_end (the
  swing foot is on the floor there by construction; docs/model.md §4), then the impact map (rigid or
  thesis) and the relabelling F²⁻³ / F⁴⁻¹; the reduced model restarts with θ̇⁺ = first component of the relabelled rates.

The four phases are data scanned by one ``lax.scan`` over one ``diffeqsolve``, so the function
compiles once, is ``jit``-able and ``vmap``-able over gaits, and never raises inside: each gait
gets a :class:`Status` and the phase that failed.  Failed members continue on safe dummy
values with a zero-length solve, so they neither poison a batch with NaNs nor slow it down.
"""

from __future__ import annotations

import dataclasses
import enum
import math

import equinox as eqx
import jax
import jax.numpy as jnp

from . import model
from .gait import LIFT_PHASES, PHASE_DIRECTION, Gait, PhaseCurve, double_support_angle
from .impact import IMPACT_MODES, impact_map, relabel
from .params import RobotParams

__all__ = [
    "Status",
    "SimConfig",
    "PhaseLog",
    "HybridSolution",
    "simulate_reduced",
    "status_message",
    "RIGID_FLOOR_TOLERANCE",
    "THESIS_FLOOR_TOLERANCE",
]

# Floor tolerances ε [m] (SimConfig.floor_tolerance): numerical in rigid mode, the thesis's in
# thesis mode.
RIGID_FLOOR_TOLERANCE = 1e-6
THESIS_FLOOR_TOLERANCE = 0.01


class Status(enum.IntEnum):
    """Outcome of a simulated cycle (per gait; the failing phase is reported beside it)."""

    OK = 0
    NO_STOP = 1
    NO_IMPACT = 2
    FELL = 3
    FOOT_THROUGH_FLOOR = 4
    SINGULAR = 5
    STEP_LIMIT = 6
    SOLVER_FAILURE = 7
    INVALID_INPUT = 8


_MESSAGES = {
    Status.OK: "cycle completed",
    Status.NO_STOP: "lift phase never came to rest (θ̇ did not reach 0 within the phase time limit)",
    Status.NO_IMPACT: "swing phase never reached the floor (the ankle stopped, turned back or ran out of time)",
    Status.FELL: "the robot fell (θ left its bounds or |θ̇| exceeded 50 rad/s)",
    Status.FOOT_THROUGH_FLOOR: "the swing foot went below the floor (deeper than the floor tolerance) "
    "before the end of its curve",
    Status.SINGULAR: "the reduced dynamics became singular (α(θ) crossed zero)",
    Status.STEP_LIMIT: "the ODE solver hit its step limit",
    Status.SOLVER_FAILURE: "the ODE solver failed",
    Status.INVALID_INPUT: "invalid input (non-finite values, θ̇0 ≤ 0 or θ0 out of bounds)",
}


def status_message(status, failed_phase=0) -> str:
    """A sentence for a status code, naming the phase."""
    s = Status(int(status))
    if s == Status.OK:
        return _MESSAGES[s]
    where = f"phase {int(failed_phase)}: " if int(failed_phase) else ""
    return f"{s.name.lower()}: {where}{_MESSAGES[s]}"


class SimConfig(eqx.Module):
    """Settings of the reduced simulation.  `impact`, `max_steps` and `grid` are part of the
    compiled simulator (changing one recompiles); the tolerances, the phase time limit, the θ
    range and the floor tolerance enter it as values (:data:`VALUE_FIELDS`).

    Arguments:
        impact: "rigid" (default, physical) or "thesis" (velocity-preserving, compatibility).
        rtol, atol: tolerances of the adaptive Tsit5 solver.
        max_phase_time: time limit of each phase [s].
        max_steps: step limit of each phase.
        theta_bounds: (θmin, θmax) [rad]; leaving them means the robot fell.
        grid: points per phase at which the dense solution is sampled for metrics; 0 turns dense
            output off (the cheaper setting for gradients; grid-based metrics then unavailable).
            The default (0, π) is physical (the stance shank above the floor); the thesis's gait
            2_velocity_long rotates past π in phase 1 (its published P2 first column matches
            Φ1 at θ ≈ 3.17), so :meth:`thesis` widens them.
        touchdown_tol: kept for the reference solver of the tests (benchmarks/scipy_baseline.py),
            whose rigid-mode impact is the swing-foot height's root within this distance [rad] of
            θ_end; this simulator ends the swing at θ_end itself and checks the floor separately.
        floor_tolerance: ε [m]: the swing foot may dip to −ε below the floor between lift-off and
            impact without failing (the deepest dip is then reported as a negative
            `min_clearance`); below −ε the phase fails with FOOT_THROUGH_FLOOR.  Rigid default
            1e-6 m, numerical only (a foot that leaves the floor at +0.1 mm/s and grazes it by a
            fraction of a micrometre is rounding, not a fall); :meth:`thesis` default 0.01 m, the
            ε of the thesis's y_sw ≥ −ε (its eq. 58).  The impact itself is where θ reaches the
            curve's end θ_end, at which the swing foot is on the floor by construction.
    """

    impact: str = eqx.field(static=True, default="rigid")
    rtol: float = eqx.field(static=True, default=1e-10)
    atol: float = eqx.field(static=True, default=1e-10)
    max_phase_time: float = eqx.field(static=True, default=2.0)
    max_steps: int = eqx.field(static=True, default=2048)
    theta_bounds: tuple[float, float] = eqx.field(static=True, default=(0.0, math.pi))
    grid: int = eqx.field(static=True, default=48)
    touchdown_tol: float = eqx.field(static=True, default=1e-6)
    floor_tolerance: float = eqx.field(static=True, default=RIGID_FLOOR_TOLERANCE)

    @classmethod
    def thesis(cls, **kwargs) -> SimConfig:
        """The thesis-compatibility setting: velocity-preserving impact, θ allowed past π, the
        floor tolerance ε = THESIS_FLOOR_TOLERANCE (1 cm) unless `floor_tolerance` is given."""
        kwargs.setdefault("theta_bounds", (0.0, 3.5))
        kwargs.setdefault("floor_tolerance", THESIS_FLOOR_TOLERANCE)
        return cls(impact="thesis", **kwargs)

    @classmethod
    def for_impact(cls, impact: str, **kwargs) -> SimConfig:
        """`SimConfig.thesis()` for "thesis", the physical default otherwise."""
        return cls.thesis(**kwargs) if impact == "thesis" else cls(impact=impact, **kwargs)

    def __check_init__(self):
        if self.impact not in IMPACT_MODES:
            raise ValueError(f"`impact` must be one of {IMPACT_MODES}, got {self.impact!r}")
        if not (0 < self.rtol < 1 and 0 < self.atol < 1):
            raise ValueError(f"`rtol` and `atol` must be in (0, 1), got {self.rtol}, {self.atol}")
        if not self.max_phase_time > 0:
            raise ValueError(f"`max_phase_time` must be > 0 s, got {self.max_phase_time}")
        lo, hi = self.theta_bounds
        if not -math.pi <= lo < hi <= 2 * math.pi:
            raise ValueError(f"`theta_bounds` must satisfy -pi <= min < max <= 2 pi, got {self.theta_bounds}")
        if not (math.isfinite(self.floor_tolerance) and 0.0 < self.floor_tolerance <= 0.1):
            raise ValueError(f"`floor_tolerance` must be in (0, 0.1] m, got {self.floor_tolerance}")
        if self.impact == "rigid" and self.floor_tolerance > RIGID_FLOOR_TOLERANCE:
            raise ValueError(
                f"`floor_tolerance` of the rigid impact is numerical only: at most {RIGID_FLOOR_TOLERANCE} m, "
                f"got {self.floor_tolerance}"
            )
        if self.grid != 0 and self.grid < 4:
            raise ValueError(f"`grid` must be 0 (no dense output) or >= 4, got {self.grid}")


class PhaseLog(eqx.Module):
    """Per-phase results, stacked over the four phases (leading axis 4)."""

    points: jax.Array  # effective control points (4, 4, n+1) after the run-time rules
    theta_a: jax.Array  # interval start (4,)
    theta_b: jax.Array  # interval end (4,)
    duration: jax.Array  # phase time [s] (4,)
    theta_start: jax.Array
    thetadot_start: jax.Array
    theta_end: jax.Array
    thetadot_end: jax.Array  # θ̇ just before the switch (before the impact map)
    status: jax.Array  # Status per phase (4,)
    work_positive: jax.Array  # Σ∫max(τ_i q̇_i, 0) dt [J]
    work_absolute: jax.Array  # Σ∫|τ_i q̇_i| dt [J]
    torque_squared: jax.Array  # ∫‖τ‖² dt [N² m² s]
    t_grid: jax.Array  # (4, grid) sample times within each phase
    theta_grid: jax.Array
    thetadot_grid: jax.Array

    def curve(self, k: int) -> PhaseCurve:
        return PhaseCurve(self.points[k], self.theta_a[k], self.theta_b[k])


class HybridSolution(eqx.Module):
    """One simulated cycle of the hybrid zero dynamics.

    Attributes:
        status, failed_phase: the first failure (0 = none; phases are 1..4).
        phases: :class:`PhaseLog`.
        impact_qdot_minus, impact_qdot_plus: joint rates before the two impacts and after them
            (relabelled into the new stance coordinates), shape (2, 5).
        impulse: impulse (tangential, normal) on the landing foot [N s], (2, 2).
        trailing_foot_velocity: old stance foot velocity after each impact [m/s], (2, 2).
        invariance_residual: q̇⁺_{2..5} − Φ′(θ⁺) θ̇⁺ of the next phase after each impact, (2, 4).
        impact_q: configurations at the two impacts (pre-impact coordinates), (2, 5).
        theta0, thetadot0: the cycle's initial reduced state.
        theta_final, thetadot_final: the reduced state after the closing impact F⁴⁻¹.
    """

    status: jax.Array
    failed_phase: jax.Array
    phases: PhaseLog
    impact_qdot_minus: jax.Array
    impact_qdot_plus: jax.Array
    impulse: jax.Array
    trailing_foot_velocity: jax.Array
    invariance_residual: jax.Array
    impact_q: jax.Array
    theta0: jax.Array
    thetadot0: jax.Array
    theta_final: jax.Array
    thetadot_final: jax.Array

    @property
    def ok(self):
        return self.status == Status.OK

    @property
    def total_time(self):
        return jnp.sum(self.phases.duration)

    @property
    def periodicity_residual(self):
        """(θ_final − θ0, θ̇_final − θ̇0)."""
        return jnp.stack([self.theta_final - self.theta0, self.thetadot_final - self.thetadot0])


# A stance-ankle rate beyond this [rad/s] means the robot is falling over (the published gaits
# stay below 5 rad/s); the event stops the phase before the solution blows up.
_THETADOT_MAX = 50.0


def _state_norm(error):
    """RMS norm of the scaled error of (θ, θ̇), the first two components of the state."""
    return jnp.sqrt(jnp.mean(error[:2] ** 2))


def _reduced_field(params: RobotParams, curve: PhaseCurve, theta, thetadot):
    """θ̈, torques and joint rates along the constraint (one mass-matrix evaluation)."""
    q, dq, ddq = curve.full(theta)
    mass, bias, grav = model.dynamics_terms(params, q, dq)  # bias = C(q̄, q̄′) q̄′, scales with θ̇²
    alpha = mass[0] @ dq
    beta = mass[0] @ ddq + bias[0]
    thetaddot = -(beta * thetadot**2 + grav[0]) / alpha
    generalized = mass @ (dq * thetaddot + ddq * thetadot**2) + bias * thetadot**2 + grav
    return thetaddot, generalized[1:], dq[1:] * thetadot, alpha


def _set_column(points, column, values, apply):
    return points.at[:, column].set(jnp.where(apply, values, points[:, column]))


def simulate_reduced(
    gait: Gait, params: RobotParams | None = None, config: SimConfig | None = None
) -> HybridSolution:
    """Simulate one cycle of the hybrid zero dynamics of `gait` (jit-compiled, vmap-able).

    Arguments:
        gait: the gait (its `rules` say which columns are derived at run time).
        params: robot parameters (default Table 1).
        config: solver settings and the impact mode (default rigid).

    Returns:
        A :class:`HybridSolution`; it never raises on a failing gait: check `status`.
    """
    params = RobotParams() if params is None else params
    config = SimConfig() if config is None else config
    # The name is metadata; dropping it keeps one compiled function for all gaits.
    static, values = _split_config(config)
    return _simulate(dataclasses.replace(gait, name=""), params, static, values)


# The settings that enter the compiled simulator as values, not as part of its key: one compile
# serves every tolerance, phase time limit, θ range and floor tolerance (a cold `make test`
# compiled the simulator 19 times, mostly for such settings).
VALUE_FIELDS = ("rtol", "atol", "max_phase_time", "theta_bounds", "floor_tolerance")
_DEFAULT_VALUES = {k: SimConfig.__dataclass_fields__[k].default for k in VALUE_FIELDS}


# The entries of the values array, in its order (θ_bounds as its two ends).
_VALUE_NAMES = ("rtol", "atol", "max_phase_time", "theta_lo", "theta_hi", "floor_tolerance")


def _split_config(config: SimConfig) -> tuple[SimConfig, jax.Array]:
    """(config with VALUE_FIELDS at their defaults: the compiled simulator's key, their values as
    one array in `_VALUE_NAMES` order)."""
    values = jnp.asarray(
        [config.rtol, config.atol, config.max_phase_time, *config.theta_bounds, config.floor_tolerance],
        dtype=float,
    )
    return dataclasses.replace(config, **_DEFAULT_VALUES), values


@eqx.filter_jit
def _simulate(gait: Gait, params: RobotParams, config: SimConfig, values: jax.Array) -> HybridSolution:
    """One cycle: the start (:func:`_cycle_start`), the four phases scanned (:func:`_phase`), the
    solution assembled (:func:`_solution`)."""
    limits = dict(zip(_VALUE_NAMES, values, strict=True))  # see _split_config
    theta0, theta_b, valid = _cycle_start(gait, params, limits["theta_lo"], limits["theta_hi"])

    def phase_step(carry, xs):
        return _phase(params, config, gait.rules, gait.degree, limits, carry, xs)

    init = (theta0, gait.thetadot0, gait.points[0, :, 0], jnp.zeros(4), ~valid)
    xs = (
        gait.points,
        jnp.array(LIFT_PHASES),
        jnp.array(PHASE_DIRECTION),
        jnp.array([0.0, 1.0, 0.0, -1.0]),  # the relabelling's sign
        theta_b,
        jnp.array([False, True, True, True]),  # not the first phase: continuity applies
        jnp.array([False, True, False, True]),  # after a stop: C¹ at the stop
        jnp.array([False, False, True, False]),  # after the front impact: HZD invariance
    )
    (theta_f, thetadot_f, _, _, _), log = jax.lax.scan(phase_step, init, xs)
    return _solution(gait, theta0, valid, theta_f, thetadot_f, log)


def _cycle_start(gait: Gait, params: RobotParams, theta_lo, theta_hi):
    """(θ0, the four phases' end angles θ_b, whether the gait is valid input: finite, θ̇0 > 0,
    θ0 inside the θ range)."""
    theta0 = double_support_angle(params, gait.points[0, :, 0])
    theta_b = jnp.stack(
        [
            gait.theta_e1,
            double_support_angle(params, gait.points[1, :, -1]),
            gait.theta_e3,
            double_support_angle(params, gait.points[3, :, -1]),
        ]
    )
    valid = (
        jnp.all(jnp.isfinite(gait.points))
        & jnp.isfinite(gait.thetadot0)
        & (gait.thetadot0 > 0)
        & (theta0 > theta_lo)
        & (theta0 < theta_hi)
        & jnp.all(jnp.isfinite(theta_b))
    )
    return theta0, theta_b, valid


def _reduced_terms(params: RobotParams):
    """The phase ODE's vector field: (θ, θ̇, positive work, absolute work, ∫τ²) at the curve in
    `args`."""

    def terms_fn(t, y, args):
        curve = args
        thetaddot, tau, qa_dot, _ = _reduced_field(params, curve, y[0], y[1])
        # Keep a diverging member finite (it is stopped by the events below): a NaN would
        # reach the event root find and, under vmap, the backward pass of the whole batch.
        finite = jnp.isfinite(thetaddot) & jnp.all(jnp.isfinite(tau))
        thetaddot = jnp.where(finite, jnp.clip(thetaddot, -1e6, 1e6), 0.0)
        tau = jnp.where(finite, jnp.clip(tau, -1e6, 1e6), 0.0)
        power = tau * qa_dot
        return jnp.stack(
            [y[1], thetaddot, jnp.sum(jnp.maximum(power, 0.0)), jnp.sum(jnp.abs(power)), jnp.sum(tau**2)]
        )

    return terms_fn


def _phase(params, config, rules, degree, limits, carry, xs):
    """One phase of the scan: its constraint (the derived columns set), the integration to its
    event, its status, and the switch to the next phase (rest, or impact and relabelling).
    Returns (the next phase's carry, the phase's log)."""
    theta_s, thetadot_s, q_start, slope, failed = carry
    points, lift_k, d_k, sign_k, tb_k, cont_k, c1_k, hzd_k = xs

    # Safe dummy start for members that already failed: a short, benign interval.
    theta_s = jnp.where(failed, tb_k - 0.1 * d_k, theta_s)
    thetadot_s = jnp.where(failed, d_k, thetadot_s)
    slope = jnp.where(failed, 0.0, slope)
    q_start = jnp.where(failed, points[:, 0], q_start)

    width = tb_k - theta_s
    points = _set_column(points, 0, q_start, cont_k & rules.continuity)
    derived_second = points[:, 0] + slope * width / degree
    points = _set_column(
        points, 1, derived_second, (c1_k & rules.c1_at_stop) | (hzd_k & rules.hzd_invariance)
    )
    curve = PhaseCurve(points, theta_s, tb_k)

    thetaddot0, _, _, alpha0 = _reduced_field(params, curve, theta_s, thetadot_s)
    # A swing phase starts at rest and must accelerate in its own direction.
    wrong_start = (~lift_k) & (d_k * thetaddot0 <= 0)
    skip = failed | wrong_start | (width * d_k <= 0)
    sol = _integrate_phase(
        params, config, limits, curve, theta_s, thetadot_s, lift_k, d_k, tb_k, alpha0, skip
    )
    y_end = sol.ys[-1]
    t_end = sol.ts[-1]
    theta_e, thetadot_e = y_end[0], y_end[1]
    code = _phase_status(sol, lift_k)
    code = jnp.where(wrong_start, Status.NO_IMPACT, code)
    code = jnp.where(failed, Status.OK, code)  # only the first failure is reported
    failed_now = failed | (code != Status.OK)

    # Grid for metrics (dense interpolation of the accepted solution).
    if config.grid > 0:
        t_grid = jnp.linspace(0.0, t_end, config.grid)
        y_grid = jax.vmap(sol.evaluate)(t_grid)
    else:  # no dense output (cheaper gradients): the end point only
        t_grid = t_end[None]
        y_grid = y_end[None]

    # Switch to the next phase: rest (identity) or impact + relabel.
    q_minus, dq_minus, _ = curve.full(theta_e)
    qdot_minus = dq_minus * thetadot_e
    hit = impact_map(config.impact)(params, q_minus, qdot_minus)
    q_new, qdot_new = relabel(q_minus, hit.qdot, sign_k)
    safe_rate = jnp.where(jnp.abs(qdot_new[0]) > 0, qdot_new[0], 1.0)
    next_theta = jnp.where(lift_k, theta_e, q_new[0])
    next_thetadot = jnp.where(lift_k, 0.0, qdot_new[0])
    next_q = jnp.where(lift_k, q_minus[1:], q_new[1:])
    next_slope = jnp.where(lift_k, dq_minus[1:], qdot_new[1:] / safe_rate)
    nonfinite = ~jnp.all(jnp.isfinite(jnp.concatenate([next_q, next_slope, qdot_new])))
    code = jnp.where((code == Status.OK) & ~failed & nonfinite, Status.SOLVER_FAILURE, code)
    failed_now = failed_now | nonfinite

    log = dict(
        points=points,
        theta_a=theta_s,
        theta_b=tb_k,
        duration=t_end,
        theta_start=theta_s,
        thetadot_start=thetadot_s,
        theta_end=theta_e,
        thetadot_end=thetadot_e,
        status=code,
        work_positive=y_end[2],
        work_absolute=y_end[3],
        torque_squared=y_end[4],
        t_grid=t_grid,
        theta_grid=y_grid[:, 0],
        thetadot_grid=y_grid[:, 1],
        q_minus=q_minus,
        qdot_minus=qdot_minus,
        qdot_plus=qdot_new,
        impulse=hit.impulse,
        trailing=hit.trailing_foot_velocity,
    )
    return (next_theta, next_thetadot, next_q, next_slope, failed_now), log


def _integrate_phase(params, config, limits, curve, theta_s, thetadot_s, lift_k, d_k, tb_k, alpha0, skip):
    """diffrax's solution of one phase from (θ_s, θ̇_s) to its first event (a zero-length solve
    where `skip`): rest, impact, the foot through the floor, θ out of range, α changing sign, θ̇
    running away."""
    # Imported here, not at the top: a warm `semiquad simulate` runs a stored executable and never
    # traces this function, and diffrax is a second of its start-up.
    import diffrax
    import optimistix as optx

    theta_lo, theta_hi = limits["theta_lo"], limits["theta_hi"]
    max_phase_time = limits["max_phase_time"]

    def impact_guard(t, y, args, **kwargs):
        # The impact: θ reaches the curve's end θ_end, where the swing foot is on the floor by
        # construction (double-support angle).  Never in a lift phase.
        return jnp.where(lift_k, 1.0, d_k * (tb_k - y[0]))

    def floor_guard(t, y, args, **kwargs):
        q = curve.full(y[0])[0]
        return model.swing_foot_height(params, q) + limits["floor_tolerance"]

    def alpha_sign(t, y, args, **kwargs):
        return _reduced_field(params, curve, y[0], y[1])[3] * jnp.sign(alpha0)

    event = diffrax.Event(
        cond_fn=(
            lambda t, y, args, **kw: d_k * y[1],  # rest: success of a lift, failure of a swing
            impact_guard,
            floor_guard,
            lambda t, y, args, **kw: y[0] - theta_lo,
            lambda t, y, args, **kw: theta_hi - y[0],
            alpha_sign,
            lambda t, y, args, **kw: _THETADOT_MAX - jnp.abs(y[1]),
        ),
        root_finder=optx.Newton(rtol=1e-12, atol=1e-12),
        direction=False,
    )
    t1 = jnp.where(skip, 1e-9, max_phase_time)
    y0 = jnp.stack([theta_s, thetadot_s, 0.0, 0.0, 0.0])
    return diffrax.diffeqsolve(
        diffrax.ODETerm(_reduced_terms(params)),
        diffrax.Tsit5(),
        t0=0.0,
        t1=t1,
        dt0=None,
        y0=y0,
        args=curve,
        saveat=diffrax.SaveAt(t1=True, dense=config.grid > 0),
        # Error control on (θ, θ̇) only: the work and torque integrals have kinks (max, |·|)
        # that would otherwise force 2–4× more steps without changing the motion.
        stepsize_controller=diffrax.PIDController(
            rtol=limits["rtol"], atol=limits["atol"], dtmax=0.05 * max_phase_time, norm=_state_norm
        ),
        event=event,
        max_steps=config.max_steps,
        # Full checkpointing: with the default binomial checkpoints the event-time gradients
        # came out wrong by up to 20% here (they depended on max_steps); exact with this.
        adjoint=diffrax.RecursiveCheckpointAdjoint(checkpoints=config.max_steps),
        throw=False,
    )


def _phase_status(sol, lift_k):
    """The :class:`Status` of a phase's solution: success (a lift at rest, a swing at its
    impact, no failure event), else the failure that decides."""
    import diffrax

    at_rest, touched, sunk, low, high, singular, runaway = sol.event_mask
    low = low | runaway
    solver_ok = sol.result == diffrax.RESULTS.successful
    event_ok = sol.result == diffrax.RESULTS.event_occurred
    finished = solver_ok | event_ok
    success = finished & jnp.where(lift_k, at_rest, touched) & ~(sunk | low | high | singular)
    return jnp.select(
        # A triggered failure event decides even if its root find did not converge.
        [
            success,
            low | high,
            singular,
            sunk,
            sol.result == diffrax.RESULTS.max_steps_reached,
            ~finished,
            lift_k,
        ],
        [
            Status.OK,
            Status.FELL,
            Status.SINGULAR,
            Status.FOOT_THROUGH_FLOOR,
            Status.STEP_LIMIT,
            Status.SOLVER_FAILURE,
            Status.NO_STOP,
        ],
        Status.NO_IMPACT,
    )


def _solution(gait: Gait, theta0, valid, theta_f, thetadot_f, log) -> HybridSolution:
    """The :class:`HybridSolution` of the scanned phases' logs: the first failure and its phase,
    the impacts, and the invariance residual against the constraint each next phase uses."""
    codes = jnp.where(valid, log["status"], jnp.array([Status.INVALID_INPUT, 0, 0, 0]))
    failed_any = codes != Status.OK
    first = jnp.argmax(failed_any)
    status = jnp.where(jnp.any(failed_any), codes[first], Status.OK)
    failed_phase = jnp.where(jnp.any(failed_any), first + 1, 0)

    phases = PhaseLog(**{k: log[k] for k in PhaseLog.__dataclass_fields__ if k in log})
    impacts = jnp.array([1, 3])
    # Invariance residual against the constraint that the next phase actually uses.
    next_curves = [phases.curve(2), PhaseCurve(gait.points[0], theta0, gait.theta_e1)]
    residual = []
    for j, k in enumerate((1, 3)):
        qd_plus = log["qdot_plus"][k]
        theta_plus = phases.theta_start[2] if k == 1 else theta_f
        slope_next = next_curves[j](theta_plus)[1]
        residual.append(qd_plus[1:] - slope_next * qd_plus[0])
    return HybridSolution(
        status=status,
        failed_phase=failed_phase,
        phases=phases,
        impact_qdot_minus=log["qdot_minus"][impacts],
        impact_qdot_plus=log["qdot_plus"][impacts],
        impulse=log["impulse"][impacts],
        trailing_foot_velocity=log["trailing"][impacts],
        invariance_residual=jnp.stack(residual),
        impact_q=log["q_minus"][impacts],
        theta0=theta0,
        thetadot0=gait.thetadot0,
        theta_final=theta_f,
        thetadot_final=thetadot_f,
    )
