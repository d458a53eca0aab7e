"""The numpy forms of the toolkit's torque laws (engine/fastlaw.py) against the JAX laws and the
model they are written from: the same torques at random states of every phase."""

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import semiquad_jax as sq
from semiquad_jax import full, model
from semiquad_jax.control.closed_loop import TransverseFeedback
from semiquad_jax.engine.fastlaw import NumpyCurves, NumpyDynamics, numpy_law
from semiquad_jax.engine.law import CompiledLaw
from semiquad_jax.engine.run import prepare

DATA = Path(sq.__file__).parent / "data"


@pytest.fixture(scope="module")
def realisable():
    return prepare(sq.load_gait(DATA / "realisable_medium_deg3.json"), "pd")[0]


def _random_feedback(sol, rng, samples=17, stance_limits=None):
    """A TransverseFeedback on a made-up grid spanning each phase's θ range (random gains and
    speed table): the numpy form must follow any tables, not only a controller's."""
    ph = sol.phases
    t, theta, thetadot, slope = [], [], [], []
    for k in range(4):
        t.append(np.linspace(0.0, float(ph.duration[k]), samples))
        theta.append(np.linspace(float(ph.theta_start[k]), float(ph.theta_end[k]), samples))
        thetadot.append(1.0 + rng.random(samples))
        slope.append(rng.normal(size=samples))
    gain = rng.normal(scale=50.0, size=(4, samples, 4, 9))
    return TransverseFeedback(
        *(jnp.asarray(np.stack(v)) for v in (t, theta, thetadot, slope)), jnp.asarray(gain), stance_limits
    )


@pytest.mark.parametrize(
    "params",
    [sq.RobotParams(), sq.RobotParams(mass=(0.5, 3.0, 7.0, 3.3, 0.45), rotor_inertia=2e-4, gear_ratio=50.0)],
    ids=["table1", "rotor"],
)
def test_dynamics_terms_match_the_models_autodiff(params):
    dyn = NumpyDynamics(params)
    rng = np.random.default_rng(1)
    for _ in range(20):
        q, qd = rng.normal(size=5), rng.normal(scale=3.0, size=5)
        ref = [np.asarray(v) for v in model.dynamics_terms(params, jnp.asarray(q), jnp.asarray(qd))]
        for got, want in zip(dyn.terms(q, qd), ref, strict=True):
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        mass, h = dyn.mass_and_h(q, qd)
        np.testing.assert_allclose(mass, ref[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(h, ref[1] + ref[2], rtol=1e-12, atol=1e-12)
        qdd = rng.normal(scale=20.0, size=5)
        want = np.asarray(model.stance_foot_force(params, jnp.asarray(q), jnp.asarray(qd), jnp.asarray(qdd)))
        np.testing.assert_allclose(dyn.stance_force(q, qd, qdd), want, rtol=1e-12, atol=1e-10)


def test_curves_match_the_bezier_of_every_phase(realisable):
    curves = NumpyCurves(realisable)
    for k in range(4):
        c = realisable.phases.curve(k)
        for theta in np.linspace(float(c.theta_a) - 0.05, float(c.theta_b) + 0.05, 9):  # and beyond
            for got, want in zip(curves(k, theta), c(jnp.asarray(theta)), strict=True):
                np.testing.assert_allclose(got, np.asarray(want), rtol=1e-11, atol=1e-10)


@pytest.mark.parametrize("kind", ["transverse", "contact_aware", "contact_aware_rotor", "pd", "open"])
def test_numpy_laws_match_the_jax_laws(realisable, kind):
    """Random states around the nominal start of each phase, θ also beyond the tables' nodes and
    phase times beyond the phase (the clamps and the Hermite table's linear ends); the
    contact-aware law (in Python floats) also with other masses and rotor inertia."""
    rng = np.random.default_rng(2)
    params = sq.RobotParams()
    if kind == "contact_aware_rotor":
        params = sq.RobotParams(mass=(0.5, 3.0, 7.0, 3.3, 0.45), rotor_inertia=2e-4, gear_ratio=50.0)
    law = {
        "transverse": lambda: _random_feedback(realisable, rng),
        "contact_aware": lambda: _random_feedback(realisable, rng, stance_limits=(0.6, 5.0)),
        "contact_aware_rotor": lambda: _random_feedback(realisable, rng, stance_limits=(0.6, 5.0)),
        "pd": lambda: full.ConstraintPD(kp=300.0, kd=30.0),
        "open": full.NominalTorque,
    }[kind]()
    fast = numpy_law(law, realisable, params)
    assert fast is not None and fast.uses_z == (kind == "open")
    ph = realisable.phases
    scaled = 0  # contact-aware calls whose feedback the limits scaled (the plain law's torques differ)
    for k in range(4):
        curve = ph.curve(k)
        for _ in range(12):
            theta = float(ph.theta_start[k]) + rng.uniform(-0.3, 0.3)
            q = np.concatenate(
                [[theta], np.asarray(curve(jnp.asarray(theta))[0]) + rng.normal(scale=0.05, size=4)]
            )
            qd = rng.normal(scale=2.0, size=5)
            z = np.array([theta + rng.normal(scale=0.05), float(ph.thetadot_start[k])])
            t = rng.uniform(-0.05, 1.2 * float(ph.duration[k]))
            want = np.asarray(law(params, k, curve, t, jnp.asarray(q), jnp.asarray(qd), jnp.asarray(z)))
            got = fast(k, t, q, qd, z)
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * max(1.0, np.abs(want).max()))
            if kind.startswith("contact_aware"):
                plain = TransverseFeedback(law.t, law.theta, law.thetadot, law.y_slope, law.gain)
                plain_u = np.asarray(
                    plain(params, k, curve, t, jnp.asarray(q), jnp.asarray(qd), jnp.asarray(z))
                )
                scaled += not np.allclose(plain_u, want, rtol=1e-9, atol=1e-9)
    if kind.startswith("contact_aware"):  # the test must exercise the scaling, not only s = 1
        assert 5 <= scaled < 4 * 12, scaled  # and some calls at s = 1


def test_compiled_law_backends_agree_including_the_clock(realisable):
    """CompiledLaw in numpy and in JAX: the same saturated torques and the same z one period on
    (the open loop's RK4 clock), and an unknown law is the JAX path's only."""
    params = sq.RobotParams()
    law = full.NominalTorque()
    fast = CompiledLaw(law, realisable, params, 2.5e-4, "numpy")
    slow = CompiledLaw(law, realisable, params, 2.5e-4, "jax")
    assert (fast.backend, slow.backend) == ("numpy", "jax")
    for k in range(4):
        z = fast.nominal_start(k)
        for _ in range(3):
            (u1, z1), (u2, z2) = (
                fast(k, 0.0, np.zeros(5), np.zeros(5), z),
                slow(k, 0.0, np.zeros(5), np.zeros(5), z),
            )
            np.testing.assert_allclose(u1, u2, rtol=1e-10, atol=1e-10)
            np.testing.assert_allclose(z1, z2, rtol=1e-12, atol=1e-12)
            assert np.all(np.abs(u1) <= params.torque_limit)
            z = z1

    class Other(full.NominalTorque):
        pass

    assert CompiledLaw(Other(), realisable, params, 2.5e-4).backend == "jax"
    with pytest.raises(ValueError, match="backend"):
        CompiledLaw(Other(), realisable, params, 2.5e-4, "numpy")
