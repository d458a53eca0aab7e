"""Transverse linearisation of the hybrid orbit (thesis ch. 8, corrected in docs/model.md §8).

In phase k the full state x = (q, q̇) ∈ R¹⁰ is described relative to the nominal orbit by the
transverse coordinates x⊥ = [I, y, ẏ] ∈ R⁹:

    I = θ̇² − Y*(θ),     y = q_{2..5} − Φ_k(θ),     ẏ = q̇_{2..5} − Φ_k′(θ) θ̇,

with Y*(θ) the nominal θ̇² of the phase as a function of θ (the integral of motion, eq. 38).  They
depend on the state only: the orbit point a state is compared with is the one at the same θ
(projection by θ within the phase, not by clock time).  With the feedback-linearising input
u = N⁻¹(v − ℛ) (so that ÿ = v) and E(θ, θ̇, θ̈, y, ẏ, v) the passive row of M q̈ + C q̇ + G at
q = [θ; Φ + y], ÿ = v, g_• = −∂E/∂• at y = ẏ = v = 0, the linearisation along the nominal
motion θ*(t) is ẋ⊥ = A(t) x⊥ + B(t) v with

    A = [[a11, a12, a13], [0, 0, I4], [0, 0, 0]],  B = [b1; 0; I4],
    a11 = −2θ̇*β/α,  a12 = 2θ̇* g_y/α,  a13 = 2θ̇* g_ẏ/α,  b1 = 2θ̇* g_v/α.

At each switch (θ̇ = 0 in phases 1/3, impact + relabelling after phases 2/4) the jump matrix is

    J = L⁺ · DΔ · Π · [L⁻; f⁻ᵀ]⁻¹ · [I9; 0],    Π = I − f⁻mᵀ/(mᵀf⁻),

with L = ∂x⊥/∂x, f⁻ the orbit velocity before the switch, m the guard gradient and Δ the switch
map of :mod:`semiquad_jax.full` (identity, or impact ∘ relabel, plus the projection of the rates
onto the next constraint in thesis mode).  The monodromy J4Φ4J3Φ3J2Φ2J1Φ1 decides orbital stability.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import model, reduced
from ..gait import LIFT_PHASES, PHASE_DIRECTION, PhaseCurve
from ..hybrid import HybridSolution, SimConfig
from ..impact import impact_map, relabel
from ..params import RobotParams
from .stored import stored_jit

__all__ = [
    "TransverseModel",
    "linearise_orbit",
    "passive_row",
    "linearisation",
    "transverse_coordinates",
    "transverse_coordinates_table",
    "nominal_state",
    "orbit_velocity",
    "guard_function",
    "switch_map",
    "feedback_linearising_torque",
    "jump_matrix",
    "phase_transition",
    "states_at_steps",
    "host",
    "transverse_jacobian",
    "lift_matrix",
    "interpolate_gain",
    "closed_loop_transitions",
    "closed_loop_monodromy",
    "closed_loop_monodromies",
    "spectral_radius",
    "monodromy",
    "multipliers",
    "hermite_speed",
    "RELABEL_SIGN",
]

RELABEL_SIGN = (0.0, 1.0, 0.0, -1.0)
N_PERP = 9


# ----------------------------------------------------------------------------- coordinates
def nominal_state(curve: PhaseCurve, theta, thetadot):
    """Full state (q, q̇) on the constraint for the reduced state (θ, θ̇)."""
    q, dq, _ = curve.full(theta)
    return jnp.concatenate([q, dq * thetadot])


def orbit_velocity(params: RobotParams, curve: PhaseCurve, theta, thetadot):
    """f = (q̇, q̈) of the nominal motion at (θ, θ̇): q̈ = q̄′θ̈ + q̄″θ̇²."""
    thetaddot = reduced.theta_acceleration(params, curve, theta, thetadot)
    q, qd, qdd = reduced.joint_state(curve, theta, thetadot, thetaddot)
    return jnp.concatenate([qd, qdd])


def transverse_coordinates(params: RobotParams, curve: PhaseCurve, theta_start, thetadot_start, x):
    """x⊥ = [I, y, ẏ] of the full state `x` in a phase whose nominal starts at (θ_start, θ̇_start).

    Y*(θ) comes from the quadrature of the integral of motion (reduced.speed_profile): exact and
    smooth in x, for linearisation and reference checks (slower than the table version)."""
    q, qd = x[:5], x[5:]
    phi, dphi, _ = curve(q[0])
    y_star = reduced.speed_profile(params, curve, theta_start, thetadot_start, q[0])[0]
    return jnp.concatenate([jnp.reshape(qd[0] ** 2 - y_star, (1,)), q[1:] - phi, qd[1:] - dphi * qd[0]])


def hermite_speed(theta_nodes, y_nodes, slope_nodes, theta):
    """Y*(θ) by piecewise-cubic Hermite interpolation on nodes sorted either way; outside the
    nodes it continues linearly with the end slope (beyond a stop Y* < 0, as it should)."""
    flip = theta_nodes[-1] < theta_nodes[0]
    xs = jnp.where(flip, theta_nodes[::-1], theta_nodes)
    ys = jnp.where(flip, y_nodes[::-1], y_nodes)
    ds = jnp.where(flip, slope_nodes[::-1], slope_nodes)
    i = jnp.clip(jnp.searchsorted(xs, theta) - 1, 0, xs.shape[0] - 2)
    x0, x1 = xs[i], xs[i + 1]
    h = x1 - x0
    s = (theta - x0) / h
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    inside = h00 * ys[i] + h10 * h * ds[i] + h01 * ys[i + 1] + h11 * h * ds[i + 1]
    below = ys[0] + ds[0] * (theta - xs[0])
    above = ys[-1] + ds[-1] * (theta - xs[-1])
    return jnp.where(theta < xs[0], below, jnp.where(theta > xs[-1], above, inside))


def transverse_coordinates_table(curve: PhaseCurve, theta_nodes, y_nodes, slope_nodes, x):
    """x⊥ as :func:`transverse_coordinates`, with Y* from a Hermite table (fast, for feedback)."""
    q, qd = x[:5], x[5:]
    phi, dphi, _ = curve(q[0])
    y_star = hermite_speed(theta_nodes, y_nodes, slope_nodes, q[0])
    return jnp.concatenate([jnp.reshape(qd[0] ** 2 - y_star, (1,)), q[1:] - phi, qd[1:] - dphi * qd[0]])


# ----------------------------------------------------------------------------- linearisation
def passive_row(params: RobotParams, curve: PhaseCurve, theta, thetadot, thetaddot, y, ydot, v):
    """E = row 1 of M q̈ + C q̇ + G at q = [θ; Φ + y], q̇ = [θ̇; Φ′θ̇ + ẏ], ÿ = v."""
    phi, dphi, ddphi = curve(theta)
    q = jnp.concatenate([jnp.reshape(theta, (1,)), phi + y])
    qd = jnp.concatenate([jnp.reshape(thetadot, (1,)), dphi * thetadot + ydot])
    qdd = jnp.concatenate([jnp.reshape(thetaddot, (1,)), ddphi * thetadot**2 + dphi * thetaddot + v])
    row = model.mass_matrix(params, q)[0] @ qdd
    return row + model.bias_forces(params, q, qd)[0] + model.gravity_vector(params, q)[0]


def linearisation(params: RobotParams, curve: PhaseCurve, theta, thetadot):
    """A (9×9), B (9×4) of the transverse linearisation at the nominal (θ*, θ̇*) (docs/model.md §8)."""
    alpha, beta, _ = reduced.alpha_beta_gamma(params, curve, theta)
    thetaddot = reduced.theta_acceleration(params, curve, theta, thetadot)
    zero = jnp.zeros(4)
    g_y, g_yd, g_v = jax.grad(
        lambda y, yd, v: -passive_row(params, curve, theta, thetadot, thetaddot, y, yd, v), argnums=(0, 1, 2)
    )(zero, zero, zero)
    scale = 2.0 * thetadot / alpha
    first = jnp.concatenate([jnp.reshape(-beta * scale, (1,)), scale * g_y, scale * g_yd])
    chain = jnp.concatenate([jnp.zeros((4, 5)), jnp.eye(4)], axis=1)
    a = jnp.concatenate([first[None], chain, jnp.zeros((4, 9))], axis=0)
    b = jnp.concatenate([(scale * g_v)[None], jnp.zeros((4, 4)), jnp.eye(4)], axis=0)
    return a, b


def feedback_linearising_torque(params: RobotParams, curve: PhaseCurve, q, qdot, v):
    """u = N⁻¹(v − ℛ): the torques that give ÿ = v for y = q_{2..5} − Φ(θ).

    With L = [−Φ′, I4]: ÿ = L q̈ − Φ″θ̇², q̈ = M⁻¹(B u − h), so N = L M⁻¹ B and
    ℛ = −L M⁻¹ h − Φ″θ̇²."""
    _, dphi, ddphi = curve(q[0])
    mass = model.mass_matrix(params, q)
    h = model.bias_forces(params, q, qdot) + model.gravity_vector(params, q)
    ell = jnp.concatenate([-dphi[:, None], jnp.eye(4)], axis=1)
    n_mat = ell @ jnp.linalg.solve(mass, model.input_matrix())
    r_vec = -ell @ jnp.linalg.solve(mass, h) - ddphi * qdot[0] ** 2
    return jnp.linalg.solve(n_mat, v - r_vec)


# ----------------------------------------------------------------------------- switches
def guard_function(params: RobotParams, config: SimConfig, k: int, theta_b, x, floor=0.0):
    """The scalar whose zero ends phase k in :mod:`semiquad_jax.full` (k static, 0..3)."""
    if LIFT_PHASES[k]:
        return x[5]  # θ̇ = 0
    if config.impact == "rigid":
        return model.swing_foot_height(params, x[:5]) - floor
    return PHASE_DIRECTION[k] * (theta_b - x[0])


def switch_map(params: RobotParams, config: SimConfig, k: int, next_curve: PhaseCurve, x):
    """Δ at the end of phase k (k static): identity after a stop; impact, relabelling and (thesis
    mode) the projection of the rates onto the next constraint after an impact — as in full.py."""
    if LIFT_PHASES[k]:
        return x
    q, qd = x[:5], x[5:]
    hit = impact_map(config.impact)(params, q, qd)
    q_new, qd_new = relabel(q, hit.qdot, RELABEL_SIGN[k])
    if config.impact != "rigid":
        qd_new = qd_new.at[1:].set(next_curve(q_new[0])[1] * qd_new[0])
    return jnp.concatenate([q_new, qd_new])


def _lift_matrix(ell, f):
    """W = [L; fᵀ]⁻¹ [I9; 0]: state deviations with given x⊥ and no component along f."""
    return jnp.linalg.solve(jnp.concatenate([ell, f[None]], axis=0), jnp.eye(10)[:, :N_PERP])


class TransverseModel(eqx.Module):
    """The transverse linearisation of one nominal cycle, sampled per phase (stacked, axis 0 = phase).

    Attributes:
        t: sample times within each phase (4, N) [s], from 0 to the phase duration.
        theta, thetadot: nominal θ*, θ̇* at the samples (4, N).
        y_slope: dY*/dθ at the samples (4, N) (Hermite table of Y* = θ̇*² for the feedback).
        a, b: A(t), B(t) at the samples (4, N, 9, 9), (4, N, 9, 4).
        duration, theta_start, thetadot_start: nominal phase data (4,).
        points, theta_a, theta_b: the effective phase curves.
        jumps: jump matrices J_k at the end of phase k (4, 9, 9).
        transitions: Φ_k, the open-loop (v = 0) transition over phase k (4, 9, 9).
    """

    t: jax.Array
    theta: jax.Array
    thetadot: jax.Array
    y_slope: jax.Array
    a: jax.Array
    b: jax.Array
    duration: jax.Array
    theta_start: jax.Array
    thetadot_start: jax.Array
    points: jax.Array
    theta_a: jax.Array
    theta_b: jax.Array
    jumps: jax.Array
    transitions: jax.Array

    def curve(self, k) -> PhaseCurve:
        return PhaseCurve(self.points[k], self.theta_a[k], self.theta_b[k])

    @property
    def samples(self) -> int:
        return self.t.shape[1]


def _local_coordinates(curve: PhaseCurve, theta0, y0, slope0, x):
    """x⊥ with Y* replaced by its tangent at θ0: the same value and Jacobian at the orbit point
    (θ0, Y0 = θ̇*², dY*/dθ), without quadrature."""
    q, qd = x[:5], x[5:]
    phi, dphi, _ = curve(q[0])
    y_star = y0 + slope0 * (q[0] - theta0)
    return jnp.concatenate([jnp.reshape(qd[0] ** 2 - y_star, (1,)), q[1:] - phi, qd[1:] - dphi * qd[0]])


def _speed_slope(params, curve, theta, y_star):
    alpha, beta, gamma = reduced.alpha_beta_gamma(params, curve, theta)
    return -2.0 * (beta * y_star + gamma) / alpha


def transverse_jacobian(params: RobotParams, curve: PhaseCurve, theta, thetadot):
    """L = ∂x⊥/∂x (9×10) at the orbit point (θ, θ̇) of a phase: ∂I/∂θ = −dY*/dθ = 2(βY* + γ)/α."""
    x = nominal_state(curve, theta, thetadot)
    slope = _speed_slope(params, curve, theta, thetadot**2)
    return jax.jacfwd(lambda x_: _local_coordinates(curve, theta, thetadot**2, slope, x_))(x)


def jump_matrix(params: RobotParams, config: SimConfig, sol: HybridSolution, k: int):
    """J_k, the jump of x⊥ at the end of phase k (static 0..3) into phase k+1 (mod 4)."""
    ph = sol.phases
    kn = (k + 1) % 4
    curve, next_curve = ph.curve(k), ph.curve(kn)
    x_minus = nominal_state(curve, ph.theta_end[k], ph.thetadot_end[k])
    f_minus = orbit_velocity(params, curve, ph.theta_end[k], ph.thetadot_end[k])
    ell_minus = transverse_jacobian(params, curve, ph.theta_end[k], ph.thetadot_end[k])
    m = jax.grad(lambda x: guard_function(params, config, k, ph.theta_b[k], x))(x_minus)
    proj = jnp.eye(10) - jnp.outer(f_minus, m) / (m @ f_minus)
    delta = lambda x: switch_map(params, config, k, next_curve, x)  # noqa: E731
    d_delta = jax.jacfwd(delta)(x_minus)
    x_plus = delta(x_minus)
    # The orbit point after the switch is the nominal start of the next phase (x_plus up to the
    # periodicity residual of the nominal cycle when kn = 0).
    ell_plus = transverse_jacobian(params, next_curve, x_plus[0], x_plus[5])
    return ell_plus @ d_delta @ proj @ _lift_matrix(ell_minus, f_minus)


def lift_matrix(params: RobotParams, curve: PhaseCurve, theta, thetadot):
    """W = [L; fᵀ]⁻¹[I9; 0] at an orbit point: x = x* + W x⊥ has transverse coordinates x⊥
    (to first order) and lies in the plane through x* normal to the orbit velocity."""
    return _lift_matrix(
        transverse_jacobian(params, curve, theta, thetadot), orbit_velocity(params, curve, theta, thetadot)
    )


# Solver steps a phase's transition integration may take.
TRANSITION_MAX_STEPS = 8192


def _phase_solve(field, y0, duration, ts, rtol, throw: bool = True, saved: str = "dense"):
    """Dopri8 over [0, duration]; returns the states at the times `ts` (increasing, from 0 to
    `duration`), taken as `saved` says:

    * "dense": the solver's dense interpolant at `ts` (the values SaveAt(ts=...) would save; the
      steps do not depend on `ts`);
    * "steps": the steps clipped to end at `ts` (ClipStepSizeController's step times), the states
      read off the steps (no interpolant stored: cheaper than "dense" for a few saved times);
    * "kinks": the field only continuous at `ts`: the steps clipped to end just before each (its
      jump times, where diffrax restarts the step instead of rejecting steps across the kink).

    Saved times (SaveAt(ts=...)) are not used: diffrax checks them at run time by host callbacks,
    which keep a compiled function out of JAX's persistent compilation cache and out of an export.
    Times not reached (the step limit, with `throw` False) come back non-finite."""
    controller = diffrax.PIDController(rtol=rtol, atol=rtol, dtmax=duration / 16)
    saveat = diffrax.SaveAt(t1=True, dense=True)
    if saved != "dense":
        clip = dict(jump_ts=ts) if saved == "kinks" else dict(step_ts=ts)
        controller = diffrax.ClipStepSizeController(controller, **clip)
        saveat = diffrax.SaveAt(t0=True, steps=True)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(field),
        diffrax.Dopri8(),
        t0=0.0,
        t1=duration,
        dt0=None,
        y0=y0,
        saveat=saveat,
        stepsize_controller=controller,
        max_steps=TRANSITION_MAX_STEPS,
        throw=throw,
    )
    if saved == "dense":
        return jax.vmap(sol.evaluate)(ts)  # NaN beyond the last step
    return states_at_steps(sol.ts, sol.ys, ts, duration)


def states_at_steps(saved_ts, saved_ys, ts, scale):
    """The rows of `saved_ys` (a solve's SaveAt(t0=True, steps=True) output: unused rows after
    its last step have time +inf) at the step times equal to `ts`, or at most 4 ulp of `scale`
    before them (a step clipped to end just before a jump time); NaN where no step ended there."""
    idx = jnp.clip(jnp.searchsorted(saved_ts, ts, side="right") - 1, 0, saved_ts.shape[0] - 1)
    hit = (ts - saved_ts[idx] <= 4 * jnp.finfo(saved_ts.dtype).eps * scale) & jnp.isfinite(saved_ts[idx])
    return jnp.where(hit.reshape((-1,) + (1,) * (saved_ys.ndim - 1)), saved_ys[idx], jnp.nan)


def interpolate_gain(t, t_grid, gain):
    """K(t) (4×9) linearly interpolated from samples `gain` (N, 4, 9) at `t_grid` (N,), clamped."""
    flat = gain.reshape(gain.shape[0], -1)
    return jax.vmap(lambda g: jnp.interp(t, t_grid, g), in_axes=1)(flat).reshape(gain.shape[1:])


def phase_transition(
    params,
    curve: PhaseCurve,
    theta_start,
    thetadot_start,
    duration,
    ts,
    gain=None,
    rtol: float = 1e-12,
    throw: bool = True,
    saved: str = "dense",
):
    """Transition matrices Φ(t_j, 0) of ẋ⊥ = (A + B K(t)) x⊥ at the times `ts`, integrated with the
    nominal reduced motion; K = 0 (the open loop v = 0) or linear interpolation of `gain` (N, 4, 9)
    sampled at `ts`.  Returns (θ*, θ̇*, Φ) at `ts`, taken as `saved` ("dense" or "steps", see
    :func:`_phase_solve`) says; with `throw` False, an integration that stops at its step limit
    leaves the times it did not reach non-finite instead of raising.

    The interpolated gain has a kink at every sample, so with a gain the steps are clipped to end
    just before each (`saved` "kinks"): Dopri8 at rtol 1e-12 otherwise rejects more than half its
    steps around the kinks (about 1300 steps a phase on the bundled realisable gait, 60 to 220
    with the clipping, the same transition matrix to 1e-11)."""

    def field(t, y, args):
        theta, thetadot, phi = y[0], y[1], y[2:].reshape(9, 9)
        a, b = linearisation(params, curve, theta, thetadot)
        if gain is not None:
            a = a + b @ interpolate_gain(t, ts, gain)
        acc = reduced.theta_acceleration(params, curve, theta, thetadot)
        return jnp.concatenate([jnp.stack([thetadot, acc]), (a @ phi).ravel()])

    y0 = jnp.concatenate([jnp.stack([theta_start, thetadot_start]), jnp.eye(9).ravel()])
    ys = _phase_solve(field, y0, duration, ts, rtol, throw, "kinks" if gain is not None else saved)
    return ys[:, 0], ys[:, 1], ys[:, 2:].reshape(-1, 9, 9)


def _max_steps():
    return TRANSITION_MAX_STEPS  # read when a kernel is traced: part of its stored key


# The kernels below are stored executables (aot.stored_jit): a warm `semiquad control` loads them
# compiled instead of tracing diffrax (seconds each) and compiling.
@stored_jit("control_phase_linearisation", static_key=_max_steps)
def _phase_linearisation(params, curve, theta_start, thetadot_start, duration, samples: int):
    ts = jnp.linspace(0.0, duration, samples)
    theta, thetadot, phi = phase_transition(
        params, curve, theta_start, thetadot_start, duration, ts, throw=False, saved="steps"
    )
    a, b = jax.vmap(lambda th, thd: linearisation(params, curve, th, thd))(theta, thetadot)
    slope = jax.vmap(lambda th, thd: _speed_slope(params, curve, th, thd**2))(theta, thetadot)
    return ts, theta, thetadot, slope, a, b, phi[-1]


@stored_jit("control_jumps")
def _all_jumps(params, config, sol):
    return jnp.stack([jump_matrix(params, config, sol, k) for k in range(4)])


@stored_jit("control_closed_loop_phase", static_key=_max_steps)
def _closed_loop_phase(params, curve, theta_start, thetadot_start, duration, ts, gains, rtol: float = 1e-12):
    """Φ(T, 0) of ẋ⊥ = (A + B K_g(t)) x⊥ for each gain K_g of `gains` (G, N, 4, 9) sampled at
    `ts`: one integration of the nominal motion with the G transition matrices, A and B evaluated
    once a stage for all of them.  A step is accepted where every gain's error, measured as a
    single gain's integration measures it (the RMS over θ, θ̇ and its Φ), is within tolerance; the
    steps end just before each sample time (the kinks of the interpolated gains, as in
    :func:`phase_transition`).  Returns (G, 9, 9), non-finite where the step limit stopped it."""
    n = gains.shape[0]

    def field(t, y, args):
        (theta, thetadot), phi = y
        a, b = linearisation(params, curve, theta, thetadot)
        k = jax.vmap(lambda g: interpolate_gain(t, ts, g))(gains)
        acc = reduced.theta_acceleration(params, curve, theta, thetadot)
        return jnp.stack([thetadot, acc]), (a[None] + b[None] @ k) @ phi

    def norm(error):
        (reduced_error, phi_error) = error
        per_gain = jnp.sum(reduced_error**2) + jnp.sum(phi_error**2, axis=(1, 2))
        return jnp.max(jnp.sqrt(per_gain / (2 + N_PERP * N_PERP)))

    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(field),
        diffrax.Dopri8(),
        t0=0.0,
        t1=duration,
        dt0=None,
        y0=(jnp.stack([theta_start, thetadot_start]), jnp.broadcast_to(jnp.eye(N_PERP), (n, N_PERP, N_PERP))),
        saveat=diffrax.SaveAt(t1=True),
        stepsize_controller=diffrax.ClipStepSizeController(
            diffrax.PIDController(rtol=rtol, atol=rtol, dtmax=duration / 16, norm=norm), jump_ts=ts
        ),
        max_steps=TRANSITION_MAX_STEPS,
        throw=False,
    )
    ok = sol.result == diffrax.RESULTS.successful
    return jnp.where(ok, sol.ys[1][0], jnp.nan)


def host(tree):
    """`tree` (e.g. a TransverseModel, a PhaseLog) with NumPy arrays for leaves: indexed and
    checked on the host, where each eager JAX operation would compile a program of its own (a
    warm `semiquad control` compiled some 40 of them, about 3 s on a busy machine)."""
    return jax.tree_util.tree_map(np.asarray, tree)


def _check_reached_end(k: int, arrays, what: str, why: str) -> None:
    """Raise a ValueError naming phase k+1 where a transition integration run with ``throw=False``
    stopped at its step limit (`arrays`, computed from it, are then not all finite)."""
    if not all(np.all(np.isfinite(np.asarray(a))) for a in arrays):
        raise ValueError(
            f"phase {k + 1}: {what} did not reach the phase's end within {TRANSITION_MAX_STEPS} "
            f"solver steps ({why})"
        )


def closed_loop_transitions(params, tm: TransverseModel, gains):
    """Φ_k of ẋ⊥ = (A + B K) x⊥ per phase for gain samples `gains` (4, N, 4, 9) on tm.t.

    Raises:
        ValueError: a phase's integration stopped at its step limit (names the phase).
    """
    return _closed_loop_batch(params, tm, np.asarray(gains)[None])[0]


def _closed_loop_batch(params, tm: TransverseModel, gains):
    """Φ_k (G, 4, 9, 9) for G gains (G, 4, N, 4, 9) at once (:func:`_closed_loop_phase`)."""
    gains, tm = np.asarray(gains), host(tm)
    phis = []
    for k in range(4):
        phi = _closed_loop_phase(
            params, tm.curve(k), tm.theta_start[k], tm.thetadot_start[k], tm.duration[k], tm.t[k], gains[:, k]
        )
        _check_reached_end(
            k,
            [phi],
            "the closed-loop transition matrix",
            "the gain makes the linear closed loop too stiff to integrate",
        )
        phis.append(np.asarray(phi))
    return jnp.asarray(np.stack(phis, axis=1))


def linearise_orbit(
    sol: HybridSolution,
    params: RobotParams | None = None,
    config: SimConfig | None = None,
    samples: int = 101,
) -> TransverseModel:
    """Transverse linearisation of the nominal cycle `sol` (must have status OK).

    Arguments:
        sol: nominal reduced solution (its effective curves and timing).
        params, config: robot parameters and the impact mode the switches use.
        samples: sample times per phase (≥ 4) for A, B and the gain schedules.

    Raises:
        ValueError: `sol` is not a completed cycle, `samples` < 4, or a phase's open-loop
            transition could not be integrated to its end within the step limit (names the phase).
    """
    params = RobotParams() if params is None else params
    config = SimConfig() if config is None else config
    if int(sol.status) != 0:
        raise ValueError(f"`sol` must be a completed nominal cycle (status 0), got status {int(sol.status)}")
    if samples < 4:
        raise ValueError(f"`samples` must be >= 4, got {samples}")
    ph = host(sol.phases)
    per_phase = [
        _phase_linearisation(
            params, ph.curve(k), ph.theta_start[k], ph.thetadot_start[k], ph.duration[k], samples
        )
        for k in range(4)
    ]
    for k, (_, *values) in enumerate(per_phase):
        _check_reached_end(
            k,
            values,
            "the open-loop transverse linearisation",
            "its linear dynamics too stiff to integrate along this cycle",
        )
    stack = [jnp.asarray(np.stack(v)) for v in zip(*per_phase, strict=True)]
    ph = sol.phases
    return TransverseModel(
        t=stack[0],
        theta=stack[1],
        thetadot=stack[2],
        y_slope=stack[3],
        a=stack[4],
        b=stack[5],
        duration=ph.duration,
        theta_start=ph.theta_start,
        thetadot_start=ph.thetadot_start,
        points=ph.points,
        theta_a=ph.theta_a,
        theta_b=ph.theta_b,
        jumps=_all_jumps(params, config, sol),
        transitions=stack[6],
    )


def closed_loop_monodromy(params, tm: TransverseModel, gains):
    """Monodromy of the linear hybrid closed loop with gain samples `gains` (4, N, 4, 9)."""
    return monodromy(tm.jumps, closed_loop_transitions(params, tm, gains))


def closed_loop_monodromies(params, tm: TransverseModel, gains: dict) -> dict:
    """{name: monodromy} of several gains {name: (4, N, 4, 9)}, integrated together (one solve a
    phase for all of them, :func:`_closed_loop_phase`).

    Raises:
        ValueError: a phase's integration stopped at its step limit: the error of the first gain
            (in `gains`' order) whose own integration stops, naming the phase.
    """
    names = list(gains)
    try:
        phis = _closed_loop_batch(params, tm, np.stack([np.asarray(gains[n]) for n in names]))
    except ValueError:
        for name in names:  # the gain that stops: its own error
            closed_loop_transitions(params, tm, gains[name])
        raise
    return {name: monodromy(tm.jumps, phis[i]) for i, name in enumerate(names)}


def spectral_radius(matrix) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(np.asarray(matrix)))))


def monodromy(jumps, transitions):
    """J4Φ4 J3Φ3 J2Φ2 J1Φ1 from per-phase jump and transition matrices (4, 9, 9)."""
    jumps, transitions = np.asarray(jumps), np.asarray(transitions)
    out = np.eye(N_PERP)
    for k in range(4):
        out = jumps[k] @ transitions[k] @ out
    return out


def multipliers(matrix) -> np.ndarray:
    """Eigenvalues of a monodromy, sorted by decreasing modulus."""
    ev = np.linalg.eigvals(np.asarray(matrix))
    return ev[np.argsort(-np.abs(ev))]
