"""Riccati residuals and SDP LMIs between the samples (DESIGN.md §9), on 2_velocity_small (thesis impact).

The orbit, transverse model and periodic Riccati reference are test_control.py's fixtures.  The SDP is
the one `semiquad control` solves by default (12 cubic B-splines per phase, knots and 21 LMI times
graded towards the phase ends, H ⪰ 0 on the coefficients).  Measured on this gait (2 shared cores):

* reference, re-integrated on the grid 10× denser than the SDP's LMI times (201 points/phase):
  relative residual (riccati.riccati_residual) at most 1.8e-7, median 4.5e-9.  The integration runs at
  rtol 1e-10 and Ḣ is the derivative of Dopri8's dense interpolant, less accurate than the values
  (its largest errors sit next to the steep ends of phases 2 and 4); the bound 1e-6 leaves a factor
  5.  H scaled by 1.1 gives 3e-2 to 7e-2 everywhere, Ḣ alone scaled by 1.1 about 1e-2.
* SDP: LMIs at its sample times λ_min/‖L‖ ≥ 2e-14 (Clarabel's tolerance 1e-8; bound −1e-7); between
  them down to −3.6e-3 (42 % of the grid below −1e-6); SDP residual up to 0.40 (it solves the
  inequality at the samples, not the equation).  Jump LMIs ≥ −4e-9 (H up to ~700).
* raw SDP gain: closed-loop spectral radius 0.00856 against the reference's 0.00916 (the issue's
  acceptance: within 1e-2; the Legendre degree-4 SDP gives 0.134).
"""

from __future__ import annotations

import numpy as np
import pytest
from test_control import GAITS_FILE, reference, setup  # noqa: F401  (shared module fixtures)

from semiquad_jax.control import riccati as ric
from semiquad_jax.control import sdp
from semiquad_jax.control import transverse as tr

pytestmark = pytest.mark.skipif(not GAITS_FILE.exists(), reason=f"reference gaits not found at {GAITS_FILE}")

FACTOR = 10
REFERENCE_RESIDUAL_TOL = 1e-6
SAMPLE_LMI_TOL = 1e-7


@pytest.fixture(scope="module")
def dense_linearisation(setup):  # noqa: F811
    """LMI times as `semiquad control` chooses them, and A, B on the grid FACTOR times denser."""
    params, _, _, tm = setup
    times = np.asarray(tm.duration)[:, None] * sdp.graded_times(21, 3.0)[None]
    return times, ric.sample_linearisation(params, tm, ric.dense_times(times, FACTOR))


@pytest.fixture(scope="module")
def spline_sdp(setup, dense_linearisation):  # noqa: F811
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
def check(setup, reference, spline_sdp, dense_linearisation):  # noqa: F811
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


def test_reference_residual_small_on_dense_grid(setup, check):  # noqa: F811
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


def test_wrong_h_gives_large_residual(check):
    scaled = ric.riccati_residual(check.a, check.b, 1.1 * check.h_reference, 1.1 * check.hdot_reference)
    assert scaled.min() > 1e-2
    # Ḣ off by 10 % of its size (H kept): far above the tolerance wherever Ḣ matters.
    off = ric.riccati_residual(check.a, check.b, check.h_reference, 1.1 * check.hdot_reference)
    assert np.median(off) > 100 * REFERENCE_RESIDUAL_TOL


def test_sdp_lmis_hold_at_samples_and_are_measured_between(setup, spline_sdp, check):  # noqa: F811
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


def test_raw_sdp_spectral_radius_close_to_reference(setup, reference, spline_sdp):  # noqa: F811
    params, _, _, tm = setup
    rho_ref = tr.spectral_radius(tr.closed_loop_monodromy(params, tm, reference.gain))
    rho_sdp = tr.spectral_radius(tr.closed_loop_monodromy(params, tm, spline_sdp.gain))
    print(
        f"raw SDP (B-splines): {spline_sdp.unknowns} unknowns, {spline_sdp.cones} cones, solve "
        f"{spline_sdp.solve_time:.1f} s; spectral radius {rho_sdp:.4g}, reference {rho_ref:.4g}"
    )
    assert abs(rho_sdp - rho_ref) < 1e-2
