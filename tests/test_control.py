"""Transverse linearisation, Riccati/SDP gains and the closed loop (docs/model.md §8–9).

Test gait: the thesis's 2_velocity_small under the thesis-compatibility impact (the rigid-impact
gait file semiquad_jax/data/rigid_medium_deg3.json was not there when these were written), with θ̇0
moved to the fixed point of the reduced return map so that the orbit is periodic to ~1e-10.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from semiquad_jax import full
from semiquad_jax.control import closed_loop as cl
from semiquad_jax.control import riccati as ric
from semiquad_jax.control import sdp
from semiquad_jax.control import transverse as tr
from semiquad_jax.gait import thesis_gait
from semiquad_jax.hybrid import SimConfig, simulate_reduced
from semiquad_jax.params import RobotParams

FD_STEP = 1e-5
FD_RTOL = 1e-5


def _periodic(gait, params, config):
    """θ̇0 at the fixed point of the reduced return map (secant iteration)."""

    def residual(v):
        return (
            float(
                simulate_reduced(
                    dataclasses.replace(gait, thetadot0=jnp.asarray(v)), params, config
                ).thetadot_final
            )
            - v
        )

    a, b = float(gait.thetadot0), float(gait.thetadot0) + 1e-3
    fa, fb = residual(a), residual(b)
    for _ in range(10):
        if abs(fb) < 1e-12 or fb == fa:
            break
        a, b, fa = b, b - fb * (b - a) / (fb - fa), fb
        fb = residual(b)
    return dataclasses.replace(gait, thetadot0=jnp.asarray(b))


@pytest.fixture(scope="module")
def setup():
    params = RobotParams()
    config = SimConfig.thesis(grid=0)
    gait = _periodic(thesis_gait("2_velocity_small"), params, config)
    sol = simulate_reduced(gait, params, config)
    assert int(sol.status) == 0 and abs(float(sol.periodicity_residual[1])) < 1e-9
    tm = tr.linearise_orbit(sol, params, config, samples=41)
    return params, config, sol, tm


@pytest.fixture(scope="module")
def reference(setup):
    params, _, sol, tm = setup
    return ric.periodic_riccati(params, tm, sol.phases.theta_end, sol.phases.thetadot_end)


def _phase_data(sol, k):
    ph = sol.phases
    return ph.curve(k), ph.theta_start[k], ph.thetadot_start[k], ph.theta_end[k], ph.thetadot_end[k]


def _switch_fd_map(params, config, sol, k):
    """The nonlinear map x⊥ (before the switch at the end of phase k) ↦ x⊥ (after it): lift onto the
    plane through the orbit point normal to f⁻, flow the full model (u with ÿ = 0) to the guard —
    forwards or backwards, RK4 over the tiny flow time with Newton on it — switch, evaluate x⊥ exactly."""
    curve, _, _, th_e, thd_e = _phase_data(sol, k)
    kn = (k + 1) % 4
    next_curve, th_s1, thd_s1, _, _ = _phase_data(sol, kn)
    x_star = tr.nominal_state(curve, th_e, thd_e)
    w = tr.lift_matrix(params, curve, th_e, thd_e)

    def field(x):
        u = tr.feedback_linearising_torque(params, curve, x[:5], x[5:], jnp.zeros(4))
        return full.full_dynamics(params, x, u)

    def flow(x, s, steps=4):
        h = s / steps

        def rk4(_, x):
            k1 = field(x)
            k2 = field(x + 0.5 * h * k1)
            k3 = field(x + 0.5 * h * k2)
            k4 = field(x + h * k3)
            return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

        return jax.lax.fori_loop(0, steps, rk4, x)

    def guard(x):
        return tr.guard_function(params, config, k, sol.phases.theta_b[k], x)

    def one(xp):
        x = x_star + w @ xp

        def newton(_, s):
            xs = flow(x, s)
            return s - guard(xs) / (jax.grad(guard)(xs) @ field(xs))

        s = jax.lax.fori_loop(0, 8, newton, 0.0)
        x_plus = tr.switch_map(params, config, k, next_curve, flow(x, s))
        return tr.transverse_coordinates(params, next_curve, th_s1, thd_s1, x_plus)

    return jax.jit(jax.vmap(one))


def _central_fd(batched, n=9, h=FD_STEP):
    steps = h * np.eye(n)
    out = np.asarray(batched(jnp.asarray(np.concatenate([steps, -steps]))))
    return (out[:n] - out[n:]).T / (2 * h)


def _rel(a, b):
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.mark.parametrize("k", [0, 1, 2, 3])
def test_jump_matrix_matches_finite_differences(setup, k):
    params, config, sol, tm = setup
    fd = _central_fd(_switch_fd_map(params, config, sol, k))
    assert _rel(np.asarray(tm.jumps[k]), fd) < FD_RTOL


def test_linearisation_formula_matches_autodiff_of_full_model(setup):
    """A, B (docs/model.md §8) against d/dx of the x⊥ rate of the full model, u = N⁻¹(v − ℛ)."""
    params, _, sol, tm = setup
    k, i = 1, 17
    curve, th_s, thd_s, _, _ = _phase_data(sol, k)
    th, thd = tm.theta[k, i], tm.thetadot[k, i]
    x_star = tr.nominal_state(curve, th, thd)
    w = tr.lift_matrix(params, curve, th, thd)

    def rate(x, v):
        u = tr.feedback_linearising_torque(params, curve, x[:5], x[5:], v)
        xd = full.full_dynamics(params, x, u)
        return jax.jvp(lambda x_: tr.transverse_coordinates(params, curve, th_s, thd_s, x_), (x,), (xd,))[1]

    # One jitted program for both Jacobians (op by op, the nested jvp dispatches thousands of ops).
    a_auto, b_auto = jax.jit(jax.jacfwd(rate, argnums=(0, 1)))(x_star, jnp.zeros(4))
    a_auto = a_auto @ w
    assert _rel(np.asarray(tm.a[k, i]), np.asarray(a_auto)) < 1e-8
    assert _rel(np.asarray(tm.b[k, i]), np.asarray(b_auto)) < 1e-8


@pytest.fixture(scope="module")
def full_runs(setup):
    """Batched full-model runs under u with ÿ = 0 (ConstraintPD with zero gains): the 18 central FD
    perturbations of the cycle start, then a θ̇0 error of 0.01 rad/s."""
    params, _, sol, tm = setup
    config = SimConfig.thesis(grid=8, rtol=1e-12, atol=1e-12)
    x_star = full.nominal_start(sol)
    w = tr.lift_matrix(params, sol.phases.curve(0), sol.theta0, sol.thetadot0)
    steps = FD_STEP * np.eye(9)
    xs = [x_star + w @ jnp.asarray(d) for d in np.concatenate([steps, -steps])]
    xs.append(full.perturb_state(x_star, {"thetadot": 0.01}))
    law = full.ConstraintPD(kp=0.0, kd=0.0)
    res = jax.vmap(lambda x: full.simulate_full(sol, x, law, params, config, 1, False))(jnp.stack(xs))
    assert np.all(np.asarray(res.status) == 0)
    return res, jnp.stack(xs)


def test_monodromy_matches_finite_differences(setup, full_runs):
    params, config, sol, tm = setup
    res, _ = full_runs
    curve0 = sol.phases.curve(0)

    def after_cycle(x_end):
        x = tr.switch_map(params, config, 3, curve0, x_end)
        return tr.transverse_coordinates(params, curve0, sol.theta0, sol.thetadot0, x)

    out = np.asarray(jax.vmap(after_cycle)(res.x_end[:18, 3]))
    fd = (out[:9] - out[9:18]).T / (2 * FD_STEP)
    mono = tr.monodromy(tm.jumps, tm.transitions)
    print(f"monodromy vs FD: {_rel(mono, fd):.2e}; |multipliers| {np.round(np.abs(tr.multipliers(mono)), 5)}")
    assert _rel(mono, fd) < FD_RTOL


def test_linearised_transverse_coordinates_track_nonlinear(setup, full_runs):
    """θ̇0 error 0.01 rad/s, ÿ = 0: x⊥ at the end of phase 2 (nonlinear, at the real impact) against
    Φ2 J1 Φ1 x⊥(0); second-order terms make the relative error O(error) (seen 1e-3–1e-2)."""
    params, _, sol, tm = setup
    res, xs = full_runs
    c0, th0, thd0, _, _ = _phase_data(sol, 0)
    c1, th1, thd1, _, _ = _phase_data(sol, 1)
    x0 = xs[18]
    xp0 = np.asarray(tr.transverse_coordinates(params, c0, th0, thd0, x0))
    nonlinear = np.asarray(tr.transverse_coordinates(params, c1, th1, thd1, res.x_end[18, 1]))
    linear = np.asarray(tm.transitions[1] @ tm.jumps[0] @ tm.transitions[0]) @ xp0
    print(
        f"linear vs nonlinear x⊥ after two phases: {np.linalg.norm(nonlinear - linear) / np.linalg.norm(linear):.2e}"
    )
    assert np.linalg.norm(nonlinear - linear) / np.linalg.norm(linear) < 2e-2


def test_periodic_riccati_reference(setup, reference):
    params, _, _, tm = setup
    assert reference.residual < 1e-8
    rho = tr.spectral_radius(tr.closed_loop_monodromy(params, tm, reference.gain))
    assert rho < 1.0
    # The open loop is not orbitally stable (a multiplier above 1), so the feedback matters.
    assert tr.spectral_radius(tr.monodromy(tm.jumps, tm.transitions)) > 1.0


def test_closed_loops_integrated_together_match_one_at_a_time(setup, reference):
    """Several gains' closed loops in one integration (closed_loop_monodromies, the controller's
    path) give each gain's monodromy as its own integration does, and the zero gain's is the
    open-loop monodromy of the linearisation (an independent integration: no gain, no clipping)."""
    params, _, _, tm = setup
    zero = np.zeros_like(reference.gain)
    gains = {"reference": reference.gain, "constant": ric.constant_gain(tm), "zero": zero}
    together = tr.closed_loop_monodromies(params, tm, gains)
    assert list(together) == list(gains)
    for name, gain in gains.items():
        alone = tr.closed_loop_monodromy(params, tm, gain)
        assert np.linalg.norm(together[name] - alone) <= 1e-9 * np.linalg.norm(alone), name
    open_loop = tr.monodromy(tm.jumps, tm.transitions)
    assert np.linalg.norm(together["zero"] - open_loop) <= 1e-8 * np.linalg.norm(open_loop)


def test_sdp_gain_stabilises_and_polishes_to_reference(setup, reference):
    params, _, sol, tm = setup
    res = sdp.solve_sdp(tm, degree=4, samples=21)
    assert res.solve_time < 60.0
    rho_ref = tr.spectral_radius(tr.closed_loop_monodromy(params, tm, reference.gain))
    rho_sdp = tr.spectral_radius(tr.closed_loop_monodromy(params, tm, res.gain))
    print(
        f"SDP: {res.unknowns} unknowns, {res.cones} PSD cones, status {res.status}, build {res.build_time:.1f} s, "
        f"solve {res.solve_time:.1f} s; spectral radius SDP {rho_sdp:.4g}, reference {rho_ref:.4g}"
    )
    assert rho_sdp < 1.0
    polished = ric.periodic_riccati(
        params, tm, sol.phases.theta_end, sol.phases.thetadot_end, h_start=res.h[0, 0], max_sweeps=1
    )
    rho_pol = tr.spectral_radius(tr.closed_loop_monodromy(params, tm, polished.gain))
    print(f"after one polishing sweep: {rho_pol:.4g}")
    assert abs(rho_pol - rho_ref) < 1e-2


@pytest.mark.slow  # the full model's closed and open loop, 3 cycles each: ~30 s cold
def test_closed_loop_survives_where_open_loop_falls(setup, reference):
    params, _, sol, tm = setup
    config = SimConfig.thesis(grid=8)
    errors = {"thetadot": 0.1}
    assert params.torque_limit == 40.0
    open_loop = cl.run_cycles(sol, tm, full.NominalTorque(), params, config, errors, cycles=3)
    closed = cl.run_cycles(sol, tm, cl.feedback_law(tm, reference.gain), params, config, errors, cycles=3)
    print("open loop", open_loop, "\nclosed loop", closed)
    assert not open_loop["survived"]
    assert closed["survived"] and closed["cycles_completed"] == 3
    assert closed["final_error"] < closed["initial_error"]
    assert closed["max_abs_torque"] <= 40.0 + 1e-9


def test_a_transition_stopped_at_its_step_limit_names_the_phase(setup, reference, monkeypatch):
    """With a step limit far too small to reach a phase's end, the open-loop linearisation and
    the closed-loop transitions raise a ValueError naming phase 1 (the controller's one-line
    error), not an EquinoxRuntimeError from inside the jitted integration."""
    params, config, sol, tm = setup
    monkeypatch.setattr(tr, "TRANSITION_MAX_STEPS", 3)  # dtmax alone needs 16 steps a phase
    # Sample counts of their own: new traces, which read the patched limit.
    with pytest.raises(ValueError, match="phase 1: the open-loop transverse linearisation did not reach"):
        tr.linearise_orbit(sol, params, config, samples=5)
    coarse = dataclasses.replace(tm, t=tm.t[:, ::8])
    with pytest.raises(ValueError, match="phase 1: the closed-loop transition matrix did not reach"):
        tr.closed_loop_transitions(params, coarse, np.asarray(reference.gain)[:, ::8])


def test_constant_gain_catches_the_place_poles_warning():
    """scipy's place_poles warns when its robustness iteration stops early (it does on this random
    9-state, 4-input system); the warning is caught and reported, the poles checked independently."""
    import types
    import warnings

    rng = np.random.default_rng(0)
    fake = types.SimpleNamespace(a=rng.normal(size=(4, 3, 9, 9)), b=rng.normal(size=(4, 3, 9, 4)), samples=3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing may escape
        gain, info = ric.place_constant_gain(fake)
    assert gain.shape == (4, 3, 4, 9) and np.all(gain == gain[0, 0])
    assert not info["converged"] and "Convergence" in info["messages"][0]
    eig = np.sort(np.linalg.eigvals(fake.a[0, 0] + fake.b[0, 0] @ gain[0, 0]).real)
    np.testing.assert_allclose(eig, np.linspace(-10.0, -6.0, 9), atol=1e-8)
    assert info["max_pole_error"] < 1e-8


# ---------------------------------------------------------------------------- residuals between the samples
# Riccati residuals and SDP LMIs between the samples (docs/model.md §9), on 2_velocity_small (thesis impact).
#
# The orbit, transverse model and periodic Riccati reference are the fixtures above.  The SDP is
# the one `semiquad control` solves by default (12 cubic B-splines per phase, knots and 21 LMI times
# graded towards the phase ends, H ⪰ 0 on the coefficients).  Measured on this gait (2 shared cores):
#
# * reference, re-integrated on the grid 10× denser than the SDP's LMI times (201 points/phase):
#   relative residual (riccati.riccati_residual) at most 1.8e-7, median 4.5e-9.  The integration runs at
#   rtol 1e-10 and Ḣ is the derivative of Dopri8's dense interpolant, less accurate than the values
#   (its largest errors sit next to the steep ends of phases 2 and 4); the bound 1e-6 leaves a factor
#   5.  H scaled by 1.1 gives 3e-2 to 7e-2 everywhere, Ḣ alone scaled by 1.1 about 1e-2.
# * SDP: LMIs at its sample times λ_min/‖L‖ ≥ 2e-14 (Clarabel's tolerance 1e-8; bound −1e-7); between
#   them down to −3.6e-3 (42 % of the grid below −1e-6); SDP residual up to 0.40 (it solves the
#   inequality at the samples, not the equation).  Jump LMIs ≥ −4e-9 (H up to ~700).
# * raw SDP gain: closed-loop spectral radius 0.00856 against the reference's 0.00916 (the issue's
#   acceptance: within 1e-2; the Legendre degree-4 SDP gives 0.134).
# (Here, not in a module of their own, so that the orbit, transverse model and reference above
# are built once.)

# The B-spline SDP and its dense check (about 50 s cold) serve only slow tests: `make test` checks
# the SDP through the polynomial basis (test_sdp_gain_stabilises_and_polishes_to_reference).
FACTOR = 10
REFERENCE_RESIDUAL_TOL = 1e-6
SAMPLE_LMI_TOL = 1e-7


@pytest.fixture(scope="module")
def dense_linearisation(setup):
    """LMI times as `semiquad control` chooses them, and A, B on the grid FACTOR times denser."""
    params, _, _, tm = setup
    times = np.asarray(tm.duration)[:, None] * sdp.graded_times(21, 3.0)[None]
    return times, ric.sample_linearisation(params, tm, ric.dense_times(times, FACTOR))


@pytest.fixture(scope="module")
def spline_sdp(setup, dense_linearisation):
    _, _, _, tm = setup
    times, ab = dense_linearisation
    return sdp.solve_sdp(
        tm,
        basis=sdp.spline_basis(12, 3, 3.0),
        positive="coefficients",
        lmi_samples=(times, *(v[:, ::FACTOR] for v in ab)),
        backend="clarabel",
    )


@pytest.fixture(scope="module")
def check(setup, reference, spline_sdp, dense_linearisation):
    params, _, sol, tm = setup
    return sdp.dense_check(
        params,
        tm,
        sol.phases.theta_end,
        sol.phases.thetadot_end,
        reference,
        spline_sdp,
        FACTOR,
        linearisation=dense_linearisation[1],
    )


def test_dense_times_subdivide_the_samples():
    t = np.array([[0.0, 0.1, 0.4], [0.0, 1.0, 2.0], [0.0, 0.5, 0.6], [0.0, 0.2, 0.3]])
    dense = ric.dense_times(t, 4)
    assert dense.shape == (4, 9)
    np.testing.assert_array_equal(dense[:, ::4], t)
    np.testing.assert_allclose(np.diff(dense[1]), 0.25)
    with pytest.raises(ValueError, match="factor"):
        ric.dense_times(t, 0)


def test_graded_times_cluster_at_both_ends():
    tau = sdp.graded_times(21, 3.0)
    assert tau[0] == 0.0 and tau[-1] == 1.0 and np.all(np.diff(tau) > 0)
    np.testing.assert_allclose(tau, 1.0 - tau[::-1], atol=1e-15)
    steps = np.diff(tau)
    assert steps[0] < 0.1 * steps[15]
    np.testing.assert_allclose(sdp.graded_times(5, 0.0), np.linspace(0, 1, 5))


@pytest.mark.slow  # the dense check below: ~50 s cold with the B-spline SDP it checks
def test_reference_residual_small_on_dense_grid(setup, check):
    _, _, _, tm = setup
    n = FACTOR * 20 + 1
    assert check.times.shape == (4, n) and check.residual_reference.shape == (4, n)
    assert check.residual_sdp.shape == (4, n) and check.lmi_min_eigenvalue.shape == (4, n)
    assert np.all(np.isfinite(check.residual_reference)) and np.all(np.isfinite(check.residual_sdp))
    np.testing.assert_allclose(check.times[:, -1], np.asarray(tm.duration), rtol=1e-12)
    print(
        f"reference residual: max {check.residual_reference.max():.2e}, median "
        f"{np.median(check.residual_reference):.2e}; SDP max {check.residual_sdp.max():.2e}"
    )
    assert check.residual_reference.max() < REFERENCE_RESIDUAL_TOL


@pytest.mark.slow  # needs the dense check
def test_wrong_h_gives_large_residual(check):
    scaled = ric.riccati_residual(check.a, check.b, 1.1 * check.h_reference, 1.1 * check.hdot_reference)
    assert scaled.min() > 1e-2
    # Ḣ off by 10 % of its size (H kept): far above the tolerance wherever Ḣ matters.
    off = ric.riccati_residual(check.a, check.b, check.h_reference, 1.1 * check.hdot_reference)
    assert np.median(off) > 100 * REFERENCE_RESIDUAL_TOL


@pytest.mark.slow  # needs the dense check
def test_sdp_lmis_hold_at_samples_and_are_measured_between(setup, spline_sdp, check):
    tm = setup[3]
    rel = check.lmi_min_eigenvalue_samples_relative
    assert rel.shape == (4, 21) and np.all(np.isfinite(check.lmi_min_eigenvalue))
    np.testing.assert_array_equal(check.lmi_min_eigenvalue[:, ::FACTOR], check.lmi_min_eigenvalue_samples)
    print(
        f"LMI λ_min/‖L‖: samples ≥ {rel.min():.2e}, dense ≥ {check.lmi_min_eigenvalue_relative.min():.2e} "
        f"({np.mean(check.lmi_min_eigenvalue_relative < -1e-6):.0%} of points below −1e-6); jump LMIs "
        f"{np.array2string(check.jump_lmi_min_eigenvalue, precision=2)}"
    )
    assert rel.min() > -SAMPLE_LMI_TOL
    assert check.lmi_min_eigenvalue.min() <= check.lmi_min_eigenvalue_samples.min()
    assert check.jump_lmi_min_eigenvalue.shape == (4,)
    scale = np.max(np.abs(spline_sdp.h))
    assert check.jump_lmi_min_eigenvalue.min() > -SAMPLE_LMI_TOL * scale
    # A deliberately wrong H (the SDP's scaled by 1.5) violates the LMIs at the samples: the check sees it.
    wrong = spline_sdp._replace(coefficients=1.5 * spline_sdp.coefficients)
    lmin, _ = sdp.lmi_min_eigenvalues(
        wrong, np.asarray(tm.duration), check.times[:, ::FACTOR], check.a[:, ::FACTOR], check.b[:, ::FACTOR]
    )
    print(f"H scaled by 1.5: LMI λ_min < 0 at {np.mean(lmin < 0):.0%} of the samples, min {lmin.min():.3g}")
    assert np.mean(lmin < 0) > 0.9


@pytest.mark.slow  # needs the B-spline SDP of the dense check
def test_raw_sdp_spectral_radius_close_to_reference(setup, reference, spline_sdp):
    params, _, _, tm = setup
    rho_ref = tr.spectral_radius(tr.closed_loop_monodromy(params, tm, reference.gain))
    rho_sdp = tr.spectral_radius(tr.closed_loop_monodromy(params, tm, spline_sdp.gain))
    print(
        f"raw SDP (B-splines): {spline_sdp.unknowns} unknowns, {spline_sdp.cones} cones, solve "
        f"{spline_sdp.solve_time:.1f} s; spectral radius {rho_sdp:.4g}, reference {rho_ref:.4g}"
    )
    assert abs(rho_sdp - rho_ref) < 1e-2
