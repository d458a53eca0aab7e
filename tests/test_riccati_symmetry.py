"""The backward Riccati integration on the bundled realisable gait (semiquad_jax/data/
realisable_medium_deg3.json, rigid impact): H stays exactly symmetric, and a failed phase is named.

The periodic sweep on this gait used to diverge after four sweeps (periodicity residual 1.6e-7, then
×23 per sweep, the solver's step limit in phase 2 of sweep 10): the symmetrised equation leaves an
antisymmetric part W of H unchanged within a phase, and each jump maps it to JᵀWJ (jump product
eigenvalues 5.7 and 4.1 on this gait), so round-off grew without bound.
"""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from semiquad_jax.control import riccati as ric
from semiquad_jax.gait import load_gait
from semiquad_jax.hybrid import SimConfig, simulate_reduced
from semiquad_jax.params import RobotParams

GAIT = Path(__file__).resolve().parents[1] / "semiquad_jax" / "data" / "realisable_medium_deg3.json"
PHASE = 1  # phase 2, the one that failed (|J₂| ≈ 2e4)


@pytest.fixture(scope="module")
def phase2():
    params = RobotParams()
    sol = simulate_reduced(load_gait(GAIT, None), params, SimConfig.for_impact("rigid", grid=0))
    assert int(sol.status) == 0
    ph = sol.phases
    ts = jnp.linspace(0.0, ph.duration[PHASE], 9)
    return params, ph.curve(PHASE), ph.theta_end[PHASE], ph.thetadot_end[PHASE], ph.duration[PHASE], ts


def _solve(phase2, h_end, **kw):
    params, curve, theta_end, thetadot_end, duration, ts = phase2
    w = ric.Weights()
    return ric.backward_phase(
        params, curve, theta_end, thetadot_end, duration, ts, jnp.asarray(h_end), w.q, w.r, 1e-8, **kw
    )


def test_backward_phase_drops_antisymmetric_part(phase2):
    """H(T) = S + W (W antisymmetric) gives the solution from S: symmetric at every time.  Without
    the symmetrisation W would be carried to H(0) unchanged (‖H − Hᵀ‖ = 2‖W‖)."""
    rng = np.random.default_rng(0)
    s = np.diag(np.linspace(1.0, 1e3, 9))
    w = rng.standard_normal((9, 9))
    w = 10.0 * (w - w.T)
    h_sym, h_skew = _solve(phase2, s), _solve(phase2, s + w)
    assert np.all(np.isfinite(h_sym))
    scale = np.max(np.abs(h_sym))
    assert np.max(np.abs(h_skew - np.swapaxes(h_skew, -1, -2))) <= 1e-14 * scale
    np.testing.assert_allclose(h_skew, h_sym, rtol=0, atol=1e-9 * scale)
    # H(t) ⪰ 0 from H(T) ≻ 0, and the phase changed H (the comparison is not of two copies of H(T)).
    assert np.min(np.linalg.eigvalsh(h_sym)) > 0
    assert np.linalg.norm(h_sym[0] - s) > 1e-3 * np.linalg.norm(s)


def test_backward_phase_failure_names_the_phase(phase2):
    """A non-finite H(T) stops the solve: a ValueError naming the phase, not a runtime error."""
    with pytest.raises(ValueError, match=r"^phase 2: backward Riccati integration stopped"):
        _solve(phase2, np.full((9, 9), np.nan), phase=2)
