"""The transverse feedback as a torque law of the full model, and closed-loop robustness runs (thesis ch. 10).

:class:`TransverseFeedback` implements u = N⁻¹(v − ℛ) (ÿ = v, transverse.feedback_linearising_torque)
with v = K(τ) x⊥, where τ is the nominal time at which the orbit of the current phase passes the
state's θ (projection by θ, docs/model.md §9: the real switches come earlier or later than the nominal
ones, so clock time would be the wrong schedule) and x⊥ uses a Hermite table of Y*(θ).
Saturation is applied by :func:`semiquad_jax.full.simulate_full`.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import full, model
from ..gait import LIFT_PHASES, PHASE_DIRECTION
from ..hybrid import HybridSolution, SimConfig, Status
from ..impact import extended_mass_matrix
from ..params import RobotParams
from .transverse import (
    TransverseModel,
    feedback_linearising_torque,
    interpolate_gain,
    switch_map,
    transverse_coordinates_table,
)

__all__ = [
    "TransverseFeedback",
    "feedback_law",
    "transverse_error",
    "run_cycles",
    "run_summary",
    "tolerance_sweep",
    "verdict",
    "VERDICTS",
    "MAX_SLIDE",
    "estimated_slide",
    "verdict_and_slide",
]


class TransverseFeedback(eqx.Module):
    """v = K(τ(θ)) x⊥, u = N⁻¹(v − ℛ); arrays per phase on the transverse model's time grid.

    With `stance_limits` (μ', N_min) the feedback is *contact-aware*: v is scaled by the largest
    s ∈ [0, 1] for which the stance foot's reaction stays inside the friction cone |F_t| ≤ μ' F_n,
    above F_n ≥ N_min, and the torques inside ±torque_limit.  The reaction and the torques are
    affine in s (u = N⁻¹(s v − ℛ), q̈ = M⁻¹(Bu − h), F = m p̈_c + m g), so s is the smallest ratio
    over the constraints that s = 1 would violate: one closed-form line search a call.  A constraint
    already violated at s = 0 (by the nominal torques alone) cannot be mended by scaling and is
    left out.  Without it (None), v is the plain linear feedback.

    Attributes:
        t, theta, thetadot, y_slope: the nominal samples (4, N) (TransverseModel).
        gain: K at the samples (4, N, 4, 9).
        stance_limits: (μ', N_min [N]) or None.
    """

    t: jax.Array
    theta: jax.Array
    thetadot: jax.Array
    y_slope: jax.Array
    gain: jax.Array
    stance_limits: tuple | None = eqx.field(static=True, default=None)
    uses_nominal_state = False  # scheduled by the projection of θ, not by the nominal motion

    def projection(self, k, theta):
        """τ(θ): nominal time within phase k at which the orbit has this θ (clamped to the phase)."""
        d = jnp.asarray(PHASE_DIRECTION)[k]
        return jnp.interp(d * theta, d * self.theta[k], self.t[k])

    def coordinates(self, k, curve, x):
        return transverse_coordinates_table(curve, self.theta[k], self.thetadot[k] ** 2, self.y_slope[k], x)

    def __call__(self, params, k, curve, t, q, qdot, z):
        x = jnp.concatenate([q, qdot])
        tau = self.projection(k, q[0])
        v = interpolate_gain(tau, self.t[k], self.gain[k]) @ self.coordinates(k, curve, x)
        if self.stance_limits is None:
            return feedback_linearising_torque(params, curve, q, qdot, v)
        return self._contact_aware(params, curve, q, qdot, v)

    def _contact_aware(self, params, curve, q, qdot, v):
        mu, n_min = self.stance_limits
        # The torques, the accelerations and the stance-foot reaction are affine in the scale s of
        # v, so M, h, N and ℛ are evaluated once: u(s) = u0 + s du with u0 = −N⁻¹ℛ, du = N⁻¹v, and
        # q̈(s) = q̈0 + s M⁻¹B du (the same numbers as two calls of feedback_linearising_torque and
        # forward_dynamics, to rounding, at about half the cost of an integration step).
        _, dphi, ddphi = curve(q[0])
        mass, bias, grav = model.dynamics_terms(params, q, qdot)
        ell = jnp.concatenate([-dphi[:, None], jnp.eye(4)], axis=1)
        minv_b, minv_h = jnp.split(
            jnp.linalg.solve(mass, jnp.concatenate([model.input_matrix(), (bias + grav)[:, None]], axis=1)),
            [4],
            axis=1,
        )
        n_mat = ell @ minv_b
        r_vec = -ell @ minv_h[:, 0] - ddphi * qdot[0] ** 2
        u0, du = jnp.split(jnp.linalg.solve(n_mat, jnp.stack([-r_vec, v], axis=1)), 2, axis=1)
        u0, du = u0[:, 0], du[:, 0]
        u1 = u0 + du
        qdd0 = minv_b @ u0 - minv_h[:, 0]
        qdd1 = qdd0 + minv_b @ du

        def margins(u, qdd):
            f_t, f_n = model.stance_foot_force(params, q, qdot, qdd)
            limit = params.torque_limit
            return jnp.concatenate(
                [jnp.stack([f_n - n_min, mu * f_n - f_t, mu * f_n + f_t]), limit - u, limit + u]
            )

        c0, c1 = margins(u0, qdd0), margins(u1, qdd1)
        slope = c1 - c0
        # s ≤ c0 / (c0 − c1) for each constraint that holds at 0 and fails at 1.
        binding = (c0 >= 0) & (c1 < 0)
        ratio = jnp.where(binding, c0 / jnp.where(binding, -slope, 1.0), 1.0)
        s = jnp.clip(jnp.min(ratio), 0.0, 1.0)
        return u0 + s * du


def feedback_law(tm: TransverseModel, gain, stance_limits: tuple | None = None) -> TransverseFeedback:
    """The torque law for gain samples `gain` (4, N, 4, 9) on `tm`'s grid; `stance_limits`
    (μ', N_min [N]) makes it contact-aware (:class:`TransverseFeedback`)."""
    gain = jnp.asarray(gain, dtype=float)
    if gain.shape != (4, tm.samples, 4, 9):
        raise ValueError(f"`gain` must have shape (4, {tm.samples}, 4, 9), got {gain.shape}")
    if stance_limits is not None:
        mu, n_min = (float(v) for v in stance_limits)
        if not (0 < mu and n_min >= 0):
            raise ValueError(
                f"`stance_limits` (mu, n_min) must have mu > 0 and n_min >= 0, got {stance_limits}"
            )
        stance_limits = (mu, n_min)
    return TransverseFeedback(tm.t, tm.theta, tm.thetadot, tm.y_slope, gain, stance_limits)


def transverse_error(tm: TransverseModel, x, k=0):
    """x⊥ (9,) of a full state in phase k (Hermite table of Y*)."""
    law = feedback_law(tm, jnp.zeros((4, tm.samples, 4, 9)))
    return law.coordinates(k, tm.curve(k), x)


# Verdicts of a closed-loop run, index = code.  A run is fallen only for a fall: θ out of range,
# a knee or the hip on the floor, the stance foot lost (normal force below zero) or sliding away
# (the tangential force beyond the friction cone long enough for the foot to slide MAX_SLIDE,
# :func:`estimated_slide`), a phase that never ends (no impact, no stop, the step limit).  The
# remaining codes are the simulator's own failures, named as such.
VERDICTS = (
    "survived",
    "fell",
    "knee_or_hip_on_floor",
    "stance_lost",
    "slipped",
    "no_impact",
    "no_stop",
    "step_limit",
    "foot_through_floor",
    "solver_failure",
    "singular",
    "invalid_input",
)
_FROM_STATUS = {
    Status.OK: "survived",
    Status.FELL: "fell",
    Status.NO_IMPACT: "no_impact",
    Status.NO_STOP: "no_stop",
    Status.STEP_LIMIT: "step_limit",
    Status.FOOT_THROUGH_FLOOR: "foot_through_floor",
    Status.SOLVER_FAILURE: "solver_failure",
    Status.SINGULAR: "singular",
    Status.INVALID_INPUT: "invalid_input",
}
_STATUS_VERDICT = jnp.array([VERDICTS.index(_FROM_STATUS[s]) for s in Status])


# The slide [m] of the stance foot that fails a run as slipped: the MuJoCo walk's limit
# (engine.walk.WalkSettings.max_slip), so that the two models' verdicts mean the same.
MAX_SLIDE = 0.01


def _stance_checks(params: RobotParams, q, qdot, u):
    """(stance normal force [N], tangential force demand beyond the friction cone
    |F_t| − μ F_n [N], the robot's tangential inertia at the stance foot [kg], lowest knee or hip
    height [m]) at one sample of a run: the stance-foot reaction of q̈ = M⁻¹(Bu − h)."""
    qdd = model.forward_dynamics(params, q, qdot, u)
    force = model.stance_foot_force(params, q, qdot, qdd)
    excess = jnp.abs(force[0]) - params.friction * force[1]
    # The foot's tangential acceleration per unit tangential force with the torques held: the
    # base entry of the inverse of the mass matrix with the stance foot free (impact model).
    m_eff = 1.0 / jnp.linalg.inv(extended_mass_matrix(params, q))[5, 5]
    return force[1], excess, m_eff, jnp.min(model.joint_positions(params, q)[1:5, 1])


def estimated_slide(t_grid, excess, m_eff, single):
    """How far [m] the stance foot slides in each phase (phases,), from the sampled reaction.

    Where the law demands a tangential force beyond the cone, friction supplies μ F_n and the rest,
    |F_t| − μ F_n, accelerates the foot through the robot's tangential inertia m_eff at it; where
    the demand is inside the cone, the spare friction decelerates a sliding foot.  The slide speed
    v_{i+1} = max(0, v_i + (|F_t| − μ F_n)_i Δt_i / m_eff,i) and the distance Σ v Δt are
    integrated over the phase's samples (forward Euler on the grid, single-support samples only;
    the direction of sliding is taken as constant).  A demand beyond μ for a few milliseconds,
    such as the reaction to the floor's impulse on a lifting foot, moves the foot a fraction of a
    millimetre; a sustained one slides it away.

    Arguments:
        t_grid: sample times (phases, S) [s]; excess, m_eff: (phases, S) from the samples;
        single: (phases, S) bool, the samples in single support.
    """
    dt = jnp.diff(t_grid, axis=1)
    accel = jnp.where(single[:, :-1], excess[:, :-1] / m_eff[:, :-1], 0.0)

    def phase(acc, dts):
        def step(v, ad):
            a, h = ad
            v_next = jnp.maximum(0.0, v + a * h)
            return v_next, 0.5 * (v + v_next) * h

        _, dist = jax.lax.scan(step, 0.0, (acc, dts))
        return jnp.sum(dist)

    return jax.vmap(phase)(accel, dt)


def verdict(params: RobotParams, config: SimConfig, res: full.FullSolution):
    """(code, phase) of :func:`verdict_and_slide`."""
    return verdict_and_slide(params, config, res)[:2]


def verdict_and_slide(params: RobotParams, config: SimConfig, res: full.FullSolution):
    """The physical verdict of a run (vmap-able): (code into VERDICTS, phase 1.. where it happened,
    0 if the run survived).

    The simulator's status gives the failing phase; in rigid mode the samples of every phase up to
    it are also checked for the stance foot lost or sliding away (more than MAX_SLIDE in a phase,
    :func:`estimated_slide`) and a knee or the hip on the floor,
    and the earliest phase where one happens is the verdict's (at the same phase the sampled
    violation, which precedes the phase's end, is named).  The two instants of double support
    are left out of the stance-foot checks: a lift phase's first sample (the foot about to lift is
    still on the floor) and a swing phase's last one (the touchdown).  There the stance foot's
    reaction alone is not the contact's, and a torque step of the law unloads one foot onto the
    other rather than lifting the robot.  Thesis mode keeps the simulator's verdict: its impact
    is not physical, and its gaits are not realisable by construction.
    """
    phases = res.phase_status.shape[0]
    sim_code = _STATUS_VERDICT[res.status]
    sim_phase = res.failed_phase
    if config.impact != "rigid":
        return sim_code, sim_phase, jnp.zeros(())
    n, excess, m_eff, low = jax.vmap(jax.vmap(lambda x, u: _stance_checks(params, x[:5], x[5:], u)))(
        res.x_grid, res.u_grid
    )
    valid = jnp.arange(phases) < jnp.where(sim_phase > 0, sim_phase, phases)  # samples of the run
    samples = n.shape[1]
    lift = jnp.resize(jnp.asarray(LIFT_PHASES), phases)
    index = jnp.arange(samples)[None, :]
    double = (lift[:, None] & (index == 0)) | (~lift[:, None] & (index == samples - 1))
    single = ~double  # the samples in single support
    slide = estimated_slide(res.t_grid, excess, m_eff, single & (n > 0))
    checks = jnp.stack(
        [
            jnp.any(low < 0, axis=1),
            jnp.any((n < 0) & single, axis=1),
            slide > MAX_SLIDE,
        ]
    )
    checks = checks & valid[None, :]
    codes = jnp.array([VERDICTS.index(v) for v in ("knee_or_hip_on_floor", "stance_lost", "slipped")])
    hit = jnp.any(checks, axis=0)  # per phase
    first = jnp.argmax(hit)
    physical = jnp.any(hit)
    phys_code = codes[jnp.argmax(checks[:, first])]
    use_phys = physical & ((sim_phase == 0) | (first + 1 <= sim_phase))
    phase = jnp.where(use_phys, first + 1, sim_phase)
    upto = jnp.arange(phases) < jnp.where(phase > 0, phase, phases)
    max_slide = jnp.max(jnp.where(valid & upto, slide, 0.0))
    return jnp.where(use_phys, phys_code, sim_code), phase, max_slide


def run_summary(tm, params, config, res, x0):
    """Per-run numbers (vmap-able): survived (by :func:`verdict`), the verdict and its phase, cycles,
    ‖x⊥‖ at the start and after the last cycle, and the lifting foot's vertical velocity at the
    start (negative: the foot starts moving into the floor, and the torque law has to reverse it
    within the first instants — the model has no double-support phase to absorb it)."""
    x_last = switch_map(params, config, 3, tm.curve(0), res.x_end[-1])
    code, phase, slide = verdict_and_slide(params, config, res)
    ok = code == 0
    final = jnp.where(ok, jnp.linalg.norm(transverse_error(tm, x_last)), jnp.nan)
    return dict(
        survived=ok,
        verdict=code,
        verdict_phase=phase,
        cycles_completed=jnp.where(ok, res.cycles_completed, (phase - 1) // 4),
        initial_error=jnp.linalg.norm(transverse_error(tm, x0)),
        final_error=final,
        max_abs_torque=res.max_abs_torque,
        status=res.status,
        failed_phase=res.failed_phase,
        initial_swing_foot_vy=model.swing_foot_velocity(params, x0[:5], x0[5:])[1],
        max_contact_impulse=jnp.max(jnp.linalg.norm(res.contact_impulses, axis=-1)),
        contact_count=jnp.sum(jnp.linalg.norm(res.contact_impulses, axis=-1) > 0),
        max_slide=slide,
    )


def run_cycles(
    sol: HybridSolution,
    tm: TransverseModel,
    law,
    params: RobotParams | None = None,
    config: SimConfig | None = None,
    errors: dict | None = None,
    cycles: int = 3,
    floor=None,
    saturate: bool = True,
    lift_off_contact: bool = True,
) -> dict:
    """Run `cycles` full-order cycles from the nominal start plus `errors` ({name: value}, names of
    full.ERROR_NAMES); returns survived and its verdict (a name of VERDICTS, with
    ``verdict_phase``, see :func:`verdict`), cycles_completed, initial/final ‖x⊥‖, max |τ|, the status,
    and how often the floor held a lifting foot (`lift_off_contact`, on by default, see
    :func:`full.simulate_full`): ``contacts`` (:func:`full.contact_report`: count, per cycle, phases,
    largest impulse) and ``max_contact_impulse`` [N s]."""
    params = RobotParams() if params is None else params
    config = SimConfig() if config is None else config
    x0 = full.perturb_state(full.nominal_start(sol), errors or {})
    res = full.simulate_full(sol, x0, law, params, config, cycles, saturate, floor, lift_off_contact)
    out = run_summary(tm, params, config, res, x0)
    out = {
        key: (
            bool(v)
            if key == "survived"
            else float(v)
            if "error" in key or "torque" in key or "vy" in key or "impulse" in key or "slide" in key
            else int(v)
        )
        for key, v in out.items()
    }
    out["verdict"] = VERDICTS[out["verdict"]]
    out["contacts"] = full.contact_report(res)
    return out


def tolerance_sweep(
    sol: HybridSolution,
    tm: TransverseModel,
    laws: dict,
    sizes,
    directions=("thetadot",),
    params: RobotParams | None = None,
    config: SimConfig | None = None,
    cycles: int = 3,
    saturate: bool = True,
    lift_off_contact: bool = True,
) -> dict:
    """Survival fraction and final transverse error over error size × direction, batched by vmap.

    Arguments:
        laws: {name: torque law}, e.g. open loop full.NominalTorque(), full.ConstraintPD(), LQR, SDP.
        sizes: error magnitudes; each is applied with both signs along each direction.
        directions: error coordinates (full.ERROR_NAMES).

    Returns:
        A JSON-able dict: per law, per size, the survival fraction and the median final ‖x⊥‖ of the
        survivors (None when none survived), plus the raw per-run arrays.
    """
    params = RobotParams() if params is None else params
    config = SimConfig() if config is None else config
    for d in directions:
        if d not in full.ERROR_NAMES:
            raise ValueError(f"unknown error direction {d!r}; allowed: {', '.join(full.ERROR_NAMES)}")
    sizes = np.asarray(sizes, dtype=float)
    x_nom = full.nominal_start(sol)
    starts, labels = [], []
    for size in sizes:
        for d in directions:
            for sign in (1.0, -1.0):
                starts.append(full.perturb_state(x_nom, {d: sign * size}))
                labels.append((float(size), d, sign))
    x0s = jnp.stack(starts)
    out = {
        "sizes": sizes.tolist(),
        "directions": list(directions),
        "cycles": cycles,
        "lift_off_contact": bool(lift_off_contact),
        "laws": {},
    }
    for name, law in laws.items():

        def one(x0, law=law):
            res = full.simulate_full(sol, x0, law, params, config, cycles, saturate, None, lift_off_contact)
            return run_summary(tm, params, config, res, x0)

        runs = {k: np.asarray(v) for k, v in jax.vmap(one)(x0s).items()}
        per_size = []
        for size in sizes:
            sel = np.array([lab[0] == size for lab in labels])
            alive = runs["survived"][sel]
            finals = runs["final_error"][sel][alive]
            per_size.append(
                {
                    "size": float(size),
                    "survival": float(np.mean(alive)),
                    "final_error_median": float(np.median(finals)) if finals.size else None,
                }
            )
        out["laws"][name] = {
            "per_size": per_size,
            "runs": [
                {
                    "size": lab[0],
                    "direction": lab[1],
                    "sign": lab[2],
                    "survived": bool(runs["survived"][i]),
                    "final_error": None if not runs["survived"][i] else float(runs["final_error"][i]),
                    "max_abs_torque": float(runs["max_abs_torque"][i]),
                    "contact_count": int(runs["contact_count"][i]),
                    "max_contact_impulse": float(runs["max_contact_impulse"][i]),
                }
                for i, lab in enumerate(labels)
            ],
        }
    return out
