"""Full-order (10-state) hybrid simulation driven by a torque law (thesis ch. 7, §10).

The state is x = (q, q̇) ∈ R¹⁰ in the current stance coordinates.  Phases, guards and switches are
those of :mod:`hybrid`, applied to the full state: phases 1/3 end at θ̇ = 0, phases 2/4 at the
swing-foot impact (rigid: the foot reaches the floor height of that phase; thesis: θ reaches
θ_end), followed by the impact map on (q, q̇) and the relabelling.  The phase curves are the
effective curves of a nominal reduced solution, so the nominal orbit is reproduced exactly
when the full model starts on it.

Torque laws are modules ``law(params, k, curve, t, q, qdot, z) -> u`` where k is the phase
(0..3, traced), `curve` its constraint, t the time within the phase and z = (θ, θ̇) of the nominal
reduced motion integrated alongside from the nominal start of the phase (open-loop laws use it).
Saturation at the torque limit is applied by the simulator when `saturate` is set.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from . import model
from .gait import LIFT_PHASES, PHASE_DIRECTION, PhaseCurve
from .hybrid import HybridSolution, SimConfig, Status, _reduced_field
from .impact import impact_map, lift_off_contact, relabel
from .params import RobotParams

__all__ = [
    "NominalTorque",
    "ConstraintPD",
    "FullSolution",
    "simulate_full",
    "full_dynamics",
    "nominal_start",
    "perturb_state",
    "bump_floor",
    "contact_report",
    "ERROR_NAMES",
]

ERROR_NAMES = ("theta", "q2", "q3", "q4", "q5", "thetadot", "dq2", "dq3", "dq4", "dq5")


def full_dynamics(params: RobotParams, x, u):
    """ẋ = (q̇, M⁻¹(B u − C q̇ − G))."""
    q, qd = x[:5], x[5:]
    return jnp.concatenate([qd, model.forward_dynamics(params, q, qd, u)])


class NominalTorque(eqx.Module):
    """Open loop: the torques of the nominal reduced motion at the same time within the phase."""

    # The law reads z, the nominal reduced motion integrated beside the robot's state (a law
    # without this attribute is taken to read it too).
    uses_nominal_state = True

    def __call__(self, params, k, curve, t, q, qdot, z):
        _, tau, _, _ = _reduced_field(params, curve, z[0], z[1])
        return tau


class ConstraintPD(eqx.Module):
    """Constraint-enforcing computed torque on y = q_{2..5} − Φ(θ): ÿ = −kp y − kd ẏ.

    With L = [−Φ′, I4], ÿ = L q̈ − Φ″θ̇² and q̈ = M⁻¹(B u − h), so
    u = (L M⁻¹ B)⁻¹ (−kp y − kd ẏ + Φ″θ̇² + L M⁻¹ h).

    Arguments:
        kp, kd: gains [1/s²], [1/s], both > 0.
    """

    kp: float = 400.0
    kd: float = 40.0
    uses_nominal_state = False

    def __call__(self, params, k, curve, t, q, qdot, z):
        phi, dphi, ddphi = curve(q[0])
        y = q[1:] - phi
        ydot = qdot[1:] - dphi * qdot[0]
        mass = model.mass_matrix(params, q)
        h = model.bias_forces(params, q, qdot) + model.gravity_vector(params, q)
        ell = jnp.concatenate([-dphi[:, None], jnp.eye(4)], axis=1)
        minv_b = jnp.linalg.solve(mass, model.input_matrix())
        minv_h = jnp.linalg.solve(mass, h)
        v = -self.kp * y - self.kd * ydot
        return jnp.linalg.solve(ell @ minv_b, v + ddphi * qdot[0] ** 2 + ell @ minv_h)


class FullSolution(eqx.Module):
    """Result of a full-order run, stacked over the phases run (leading axis 4 × cycles).

    Attributes:
        status, failed_phase: first failure (phase counted 1.. over all cycles; 0 = none).
        cycles_completed: number of complete cycles.
        duration, x_start, x_end: per phase.
        t_grid, x_grid, u_grid: samples within each phase (for plots), u after saturation.
        max_abs_torque: over the samples.
        x_final: the state after the last switch (start of the next cycle).
        contact_impulses: per phase, the lifting-foot contact impulse at its start [N s]
            (zero unless ``lift_off_contact`` acted).
    """

    status: jax.Array
    failed_phase: jax.Array
    cycles_completed: jax.Array
    duration: jax.Array
    x_start: jax.Array
    x_end: jax.Array
    phase_status: jax.Array
    t_grid: jax.Array
    x_grid: jax.Array
    u_grid: jax.Array
    max_abs_torque: jax.Array
    x_final: jax.Array  # state after the last switch (after the closing impact if all succeeded)
    contact_impulses: jax.Array


def nominal_start(sol: HybridSolution):
    """Full state (q, q̇) at the start of the nominal cycle."""
    curve = sol.phases.curve(0)
    q, dq, _ = curve.full(sol.theta0)
    return jnp.concatenate([q, dq * sol.thetadot0])


def perturb_state(x, errors: dict):
    """Add errors {name: value} to a full state; names are those of ERROR_NAMES."""
    for name, value in errors.items():
        if name not in ERROR_NAMES:
            raise ValueError(f"unknown error coordinate {name!r}; allowed: {', '.join(ERROR_NAMES)}")
        x = x.at[ERROR_NAMES.index(name)].add(value)
    return x


def bump_floor(dh: float, cycles: int):
    """Floor height under the swing foot per phase for a bump of height `dh` [m] at the first
    front-foot landing point: the front foot lands on it, the hind foot lifts from and lands on
    the original level, and the front foot lifts off the bump in the next cycle."""
    floor = jnp.zeros((cycles, 4))
    floor = floor.at[0].set(jnp.array([0.0, dh, -dh, -dh]))
    if cycles > 1:
        floor = floor.at[1, 0].set(dh)
    return floor


def simulate_full(
    sol: HybridSolution,
    x0,
    law=ConstraintPD(),
    params: RobotParams | None = None,
    config: SimConfig | None = None,
    cycles: int = 1,
    saturate: bool = True,
    floor=None,
    lift_off_contact: bool = True,
) -> FullSolution:
    """Simulate the full hybrid model for `cycles` cycles from state `x0`.

    Arguments:
        sol: nominal reduced solution (its effective curves and timing define the phases).
        x0: initial full state (10,), e.g. ``perturb_state(nominal_start(sol), {...})``.
        law: torque law (NominalTorque, ConstraintPD, or a controller with the same call).
        params, config: robot parameters and simulation settings (impact mode, tolerances).
        cycles: number of cycles, ≥ 1.
        saturate: clip torques to ±params.torque_limit.
        floor: floor heights under the swing foot, shape (cycles, 4) [m] (default flat).
        lift_off_contact: at the start of every lift phase (the initial state and after each
            impact), a lifting foot whose velocity points into the floor is stopped by an
            inelastic contact impulse (:func:`~semiquad_jax.impact.lift_off_contact`) instead
            of going through it; `contact_impulses` records the impulses and
            :func:`contact_report` counts them.  On by default: a floor that a foot cannot go
            through is physics.  Off gives the bare single-foot impact model, in which such a
            start fails as FOOT_THROUGH_FLOOR.
    """
    params, config, floor = _run_settings(params, config, cycles, floor)
    return _simulate_full(
        sol,
        jnp.asarray(x0, dtype=float),
        law,
        params,
        config,
        int(cycles),
        bool(saturate),
        floor,
        bool(lift_off_contact),
    )


def _run_settings(params, config, cycles, floor):
    """(params, config, floor) of a run: the defaults filled in, `cycles` ≥ 1 and the floor's
    shape (cycles, 4) checked (ValueError naming the argument)."""
    if int(cycles) < 1:
        raise ValueError(f"`cycles` must be >= 1, got {cycles}")
    params = RobotParams() if params is None else params
    config = SimConfig() if config is None else config
    floor = jnp.zeros((cycles, 4)) if floor is None else jnp.asarray(floor, dtype=float)
    if floor.shape != (cycles, 4):
        raise ValueError(f"`floor` must have shape (cycles, 4) = ({cycles}, 4), got {floor.shape}")
    return params, config, floor


def contact_report(res: FullSolution) -> dict:
    """How often the floor had to hold a lifting foot in a full-order run (host-side, JSON-able).

    Returns:
        ``count`` (contact impulses in the run), ``per_cycle`` (counts per started cycle),
        ``phases`` (the run's phase numbers 1.. where one acted), ``max_impulse`` [N s] (largest
        ‖I‖) and ``max_normal_impulse`` [N s].  All zero on an orbit whose trailing foot lifts off.
    """
    imp = np.asarray(res.contact_impulses)
    acted = np.linalg.norm(imp, axis=1) > 0
    cycles = imp.shape[0] // 4
    return {
        "count": int(acted.sum()),
        "per_cycle": [int(c) for c in acted.reshape(cycles, 4).sum(axis=1)],
        "phases": [int(i) + 1 for i in np.flatnonzero(acted)],
        "max_impulse": float(np.linalg.norm(imp, axis=1).max(initial=0.0)),
        "max_normal_impulse": float(imp[:, 1].max(initial=0.0)),
    }


def _saturated_torque(law, params, saturate):
    """torque(k, curve, t, x, z): the law's torques, clipped to ±params.torque_limit if `saturate`."""
    limit = params.torque_limit

    def torque(k, curve, t, x, z):
        u = law(params, k, curve, t, x[:5], x[5:], z)
        return jnp.clip(u, -limit, limit) if saturate else u

    return torque


def _phase_curve(points, theta_a, theta_b, k):
    return PhaseCurve(points[k], theta_a[k], theta_b[k])


def _hold_lifting_foot(params, x, k, failed, contact):
    """(x, impulse): at the start of a lift phase, a lifting foot moving into the floor stopped
    by the floor's impulse (:func:`~semiquad_jax.impact.lift_off_contact`), when `contact`."""
    impulse = jnp.zeros(2)
    if contact:  # a lifting foot moving into the floor is stopped there (static option)
        qd_c, imp_c, acts = lift_off_contact(params, x[:5], x[5:])
        use = jnp.array(LIFT_PHASES)[k] & acts & ~failed
        x = jnp.where(use, jnp.concatenate([x[:5], qd_c]), x)
        impulse = jnp.where(use, imp_c, 0.0)
    return x, impulse


def _phase_code(params, res, lift_k, floor_k, failed):
    """The Status of one integrated phase (OK after an earlier failure: the run stopped there)."""
    y_end = res.ys[-1]
    at_rest, touched, low, high = res.event_mask
    finished = (res.result == diffrax.RESULTS.successful) | (res.result == diffrax.RESULTS.event_occurred)
    success = finished & jnp.where(lift_k, at_rest, touched) & ~(low | high)
    # A lifting foot that starts into the floor makes the swing-foot event's root find fail
    # right after the phase start: that is the foot going through the floor, not the solver.
    sunk = lift_k & (model.swing_foot_height(params, y_end[:5]) - floor_k < 0)
    code = jnp.select(
        [
            success,
            res.result == diffrax.RESULTS.max_steps_reached,
            ~finished & sunk,
            ~finished,
            low | high,
            lift_k & touched,
            lift_k,
        ],
        [
            Status.OK,
            Status.STEP_LIMIT,
            Status.FOOT_THROUGH_FLOOR,
            Status.SOLVER_FAILURE,
            Status.FELL,
            Status.FOOT_THROUGH_FLOOR,
            Status.NO_STOP,
        ],
        Status.NO_IMPACT,
    )
    return jnp.where(failed, Status.OK, code)


def _run_phase(params, config, torque, track, k, curve, theta_end, z0, x, floor_k, failed):
    """Integrate phase `k` from the full state `x` under `torque` (:func:`_saturated_torque`) to
    its event: θ̇ = 0 in a lift phase, the swing foot at `floor_k` in a swing phase (thesis mode: θ
    at `theta_end`); θ leaving config.theta_bounds ends it as a fall.  `z0` starts the nominal
    reduced motion the law may read (integrated only when `track`).

    Returns:
        (x_end (10,), duration, Status code, t_grid, x_grid, u_grid).
    """
    theta_lo, theta_hi = config.theta_bounds
    rigid = config.impact == "rigid"
    lift_k = jnp.array(LIFT_PHASES)[k]
    d_k = jnp.array(PHASE_DIRECTION)[k]

    def rhs(t, y, args):
        k, curve = args
        x, z = y[:10], y[10:]
        u = torque(k, curve, t, x, z)
        zdot = jnp.stack([z[1], _reduced_field(params, curve, z[0], z[1])[0]]) if track else jnp.zeros(2)
        return jnp.concatenate([full_dynamics(params, x, u), zdot])

    def guard(t, y, args, **kw):
        height = model.swing_foot_height(params, y[:5]) - floor_k
        if rigid:
            return height
        return jnp.where(lift_k, height, d_k * (theta_end - y[0]))

    # θ̇ = 0 ends a lift phase.  A swing starts at θ̇ = 0 (its lift phase's end), and a law whose
    # first instants turn θ̇ back for a moment would end it at t ≈ 0 on the sign of a rounding
    # residual; a swing that really falls back ends at θ's bounds or never lands.
    event = diffrax.Event(
        cond_fn=(
            lambda t, y, args, **kw: jnp.where(lift_k, d_k * y[5], 1.0),
            guard,
            lambda t, y, args, **kw: y[0] - theta_lo,
            lambda t, y, args, **kw: theta_hi - y[0],
        ),
        root_finder=optx.Newton(rtol=1e-12, atol=1e-12),
        direction=False,
    )
    y0 = jnp.concatenate([x, z0])
    t1 = jnp.where(failed, 1e-9, 2.0 * config.max_phase_time)
    res = diffrax.diffeqsolve(
        diffrax.ODETerm(rhs),
        diffrax.Tsit5(),
        t0=0.0,
        t1=t1,
        dt0=None,
        y0=y0,
        args=(k, curve),
        saveat=diffrax.SaveAt(t1=True, dense=True),
        stepsize_controller=diffrax.PIDController(rtol=config.rtol, atol=config.atol, dtmax=0.05),
        event=event,
        max_steps=config.max_steps,
        throw=False,
    )
    y_end = res.ys[-1]
    t_end = res.ts[-1]
    code = _phase_code(params, res, lift_k, floor_k, failed)
    t_grid = jnp.linspace(0.0, t_end, config.grid)
    y_grid = jax.vmap(res.evaluate)(t_grid)
    u_grid = jax.vmap(lambda t, y: torque(k, curve, t, y[:10], y[10:]))(t_grid, y_grid)
    return y_end[:10], t_end, code, t_grid, y_grid[:, :10], u_grid


def _onto_constraint(x, curve):
    """The joint rates put back on `curve` at the state's θ (q̇₂..₅ = Φ′(θ) θ̇): the thesis
    model's restart after an impact, θ̇⁺ = Σ q̇⁻."""
    return x.at[6:].set(curve(x[0])[1] * x[5])


def _impact_relabel(params, config, x_end, k, next_curve):
    """The state after the impact ending swing phase `k` and the relabelling (in thesis mode the
    joint rates put on `next_curve`, :func:`_onto_constraint`)."""
    q, qd = x_end[:5], x_end[5:]
    hit = impact_map(config.impact)(params, q, qd)
    q_new, qd_new = relabel(q, hit.qdot, jnp.array([0.0, 1.0, 0.0, -1.0])[k])
    x_new = jnp.concatenate([q_new, qd_new])
    if config.impact != "rigid":
        # The thesis's reduced model restarts on the next constraint with θ̇⁺ = Σ q̇⁻; its
        # full-order runs match it only if the joint rates are put back on that constraint.
        x_new = _onto_constraint(x_new, next_curve)
    return x_new


def _phase_log(duration, x_start, x_end, code, t_grid, x_grid, u_grid, impulse) -> dict:
    return dict(
        duration=duration,
        x_start=x_start,
        x_end=x_end,
        status=code,
        t_grid=t_grid,
        x_grid=x_grid,
        u_grid=u_grid,
        contact_impulse=impulse,
    )


def _full_solution(log, x_final, cycles) -> FullSolution:
    """The FullSolution of a scan's per-phase log: the first failure and the counts."""
    codes = log["status"]
    failed_any = codes != Status.OK
    first = jnp.argmax(failed_any)
    any_failed = jnp.any(failed_any)
    return FullSolution(
        status=jnp.where(any_failed, codes[first], Status.OK),
        failed_phase=jnp.where(any_failed, first + 1, 0),
        cycles_completed=jnp.where(any_failed, first // 4, cycles),
        duration=log["duration"],
        x_start=log["x_start"],
        x_end=log["x_end"],
        phase_status=codes,
        t_grid=log["t_grid"],
        x_grid=log["x_grid"],
        u_grid=log["u_grid"],
        max_abs_torque=jnp.max(jnp.abs(log["u_grid"])),
        x_final=x_final,
        contact_impulses=log["contact_impulse"],
    )


def uses_nominal_state(law) -> bool:
    """Whether a torque law reads z, the nominal reduced motion (a law without the attribute is
    taken to read it)."""
    return bool(getattr(law, "uses_nominal_state", True))


@eqx.filter_jit
def _simulate_full(sol, x0, law, params, config, cycles, saturate, floor, contact):
    ph = sol.phases
    torque = _saturated_torque(law, params, saturate)
    # z, the nominal reduced motion, is integrated only for a law that reads it: it runs on past
    # the nominal phase end when the robot's phase lasts longer, and the reduced field beyond the
    # constraint's range can blow up (α → 0) and stall the step size of a run that is fine.
    track = uses_nominal_state(law)

    def step(carry, i):
        x, failed = carry
        k = i % 4
        curve = _phase_curve(ph.points, ph.theta_a, ph.theta_b, k)
        x, impulse = _hold_lifting_foot(params, x, k, failed, contact)
        z0 = jnp.stack([ph.theta_start[k], ph.thetadot_start[k]])
        x_end, t_end, code, t_grid, x_grid, u_grid = _run_phase(
            params, config, torque, track, k, curve, ph.theta_b[k], z0, x, floor[i // 4, k], failed
        )
        next_curve = _phase_curve(ph.points, ph.theta_a, ph.theta_b, (k + 1) % 4)
        x_next = jnp.where(
            jnp.array(LIFT_PHASES)[k], x_end, _impact_relabel(params, config, x_end, k, next_curve)
        )
        failed_now = failed | (code != Status.OK) | ~jnp.all(jnp.isfinite(x_next))
        x_next = jnp.where(failed_now, x0, x_next)
        return (x_next, failed_now), _phase_log(t_end, x, x_end, code, t_grid, x_grid, u_grid, impulse)

    (x_final, _), log = jax.lax.scan(step, (x0, jnp.array(False)), jnp.arange(4 * cycles))
    return _full_solution(log, x_final, cycles)
