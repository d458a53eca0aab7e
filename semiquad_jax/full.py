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
    if int(cycles) < 1:
        raise ValueError(f"`cycles` must be >= 1, got {cycles}")
    params = RobotParams() if params is None else params
    config = SimConfig() if config is None else config
    floor = jnp.zeros((cycles, 4)) if floor is None else jnp.asarray(floor, dtype=float)
    if floor.shape != (cycles, 4):
        raise ValueError(f"`floor` must have shape (cycles, 4) = ({cycles}, 4), got {floor.shape}")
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


@eqx.filter_jit
def _simulate_full(sol, x0, law, params, config, cycles, saturate, floor, contact):
    theta_lo, theta_hi = config.theta_bounds
    impact_fn = impact_map(config.impact)
    rigid = config.impact == "rigid"
    limit = params.torque_limit
    ph = sol.phases
    lift_all = jnp.array(LIFT_PHASES)
    dir_all = jnp.array(PHASE_DIRECTION)
    sign_all = jnp.array([0.0, 1.0, 0.0, -1.0])

    def torque(k, curve, t, x, z):
        u = law(params, k, curve, t, x[:5], x[5:], z)
        return jnp.clip(u, -limit, limit) if saturate else u

    # z, the nominal reduced motion, is integrated only for a law that reads it: it runs on past
    # the nominal phase end when the robot's phase lasts longer, and the reduced field beyond the
    # constraint's range can blow up (α → 0) and stall the step size of a run that is fine.
    track = bool(getattr(law, "uses_nominal_state", True))

    def rhs(t, y, args):
        k, curve = args
        x, z = y[:10], y[10:]
        u = torque(k, curve, t, x, z)
        zdot = jnp.stack([z[1], _reduced_field(params, curve, z[0], z[1])[0]]) if track else jnp.zeros(2)
        return jnp.concatenate([full_dynamics(params, x, u), zdot])

    def step(carry, i):
        x, failed = carry
        k = i % 4
        cycle = i // 4
        curve = PhaseCurve(ph.points[k], ph.theta_a[k], ph.theta_b[k])
        lift_k, d_k, floor_k = lift_all[k], dir_all[k], floor[cycle, k]
        impulse = jnp.zeros(2)
        if contact:  # a lifting foot moving into the floor is stopped there (static option)
            qd_c, imp_c, acts = lift_off_contact(params, x[:5], x[5:])
            use = lift_k & acts & ~failed
            x = jnp.where(use, jnp.concatenate([x[:5], qd_c]), x)
            impulse = jnp.where(use, imp_c, 0.0)

        def guard(t, y, args, **kw):
            height = model.swing_foot_height(params, y[:5]) - floor_k
            if rigid:
                return height
            return jnp.where(lift_k, height, d_k * (ph.theta_b[k] - y[0]))

        # θ̇ = 0 ends a lift phase.  A swing starts at θ̇ = 0 (its lift phase's end), and a law
        # whose first instants turn θ̇ back for a moment would end it at t ≈ 0 on the sign of a
        # rounding residual; a swing that really falls back ends at θ's bounds or never lands.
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
        z0 = jnp.stack([ph.theta_start[k], ph.thetadot_start[k]])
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
        code = jnp.where(failed, Status.OK, code)
        t_grid = jnp.linspace(0.0, t_end, config.grid)
        y_grid = jax.vmap(res.evaluate)(t_grid)
        u_grid = jax.vmap(lambda t, y: torque(k, curve, t, y[:10], y[10:]))(t_grid, y_grid)

        x_end = y_end[:10]
        q, qd = x_end[:5], x_end[5:]
        hit = impact_fn(params, q, qd)
        q_new, qd_new = relabel(q, hit.qdot, sign_all[k])
        if not rigid:
            # The thesis's reduced model restarts on the next constraint with θ̇⁺ = Σ q̇⁻; its
            # full-order runs match it only if the joint rates are put back on that constraint.
            kn = (k + 1) % 4
            next_curve = PhaseCurve(ph.points[kn], ph.theta_a[kn], ph.theta_b[kn])
            qd_new = qd_new.at[1:].set(next_curve(q_new[0])[1] * qd_new[0])
        x_next = jnp.where(lift_k, x_end, jnp.concatenate([q_new, qd_new]))
        failed_now = failed | (code != Status.OK) | ~jnp.all(jnp.isfinite(x_next))
        x_next = jnp.where(failed_now, x0, x_next)
        log = dict(
            duration=t_end,
            x_start=x,
            x_end=x_end,
            status=code,
            t_grid=t_grid,
            x_grid=y_grid[:, :10],
            u_grid=u_grid,
            contact_impulse=impulse,
        )
        return (x_next, failed_now), log

    (x_final, _), log = jax.lax.scan(step, (x0, jnp.array(False)), jnp.arange(4 * cycles))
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
