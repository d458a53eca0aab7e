"""The controller's kernels as stored executables (control/stored.py): the same results as
`eqx.filter_jit`, a key that holds every static value (module fields hidden from their repr
included), one trace per key in a process, and kernels an export can hold (no host callbacks,
which would make the stored path fall back to tracing every run)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from semiquad_jax.control import stored

TRACES = []


class Scaled(eqx.Module):
    weights: jax.Array
    scale: float = 2.0  # a default: equinox's repr leaves it out


def _kernel(module, x, power: int):
    TRACES.append(1)
    return {"y": jnp.sum(module.weights * x**power) * module.scale, "n": (x.shape[0] * jnp.ones(()),)}


@pytest.fixture
def cache_dir(tmp_path):
    previous = jax.config.jax_compilation_cache_dir
    jax.config.update("jax_compilation_cache_dir", str(tmp_path))
    yield tmp_path
    jax.config.update("jax_compilation_cache_dir", previous)


def test_stored_kernel_matches_filter_jit_and_keys_static_values(cache_dir):
    call = stored.stored_jit("test_stored_kernel")(_kernel)
    x = np.array([1.0, -2.0, 0.5])
    TRACES.clear()
    for scale in (2.0, 3.0):
        for power in (1, 2):
            module = Scaled(jnp.array([0.5, 1.0, 4.0]), scale)
            got = call(module, x, power)
            want = eqx.filter_jit(_kernel)(module, x, power)
            assert (
                float(got["y"])
                == float(want["y"])
                == pytest.approx(scale * np.sum([0.5, 1.0, 4.0] * x**power))
            )
            assert float(got["n"][0]) == 3.0
    traced = len(TRACES)
    # Four keys (scale × power), each traced once for its export (the filter_jit reference traces too).
    call(Scaled(jnp.array([9.0, 9.0, 9.0]), 3.0), x + 1.0, 2)  # new values, same key: no trace
    assert len(TRACES) == traced
    assert len(list((cache_dir / "semiquad_export").glob("test_stored_kernel-*.export"))) == 4


def test_threads_calling_a_new_kernel_at_once_trace_and_load_it_once(cache_dir, monkeypatch):
    """Threads that call a kernel first at the same time (control.robustness.measure_gains runs
    its chunks so) wait for one export, compile or load: in a fresh process (the loaded
    executables forgotten) the stored executable is read once, not traced, and runs for all."""
    import concurrent.futures

    call = stored.stored_jit("test_threaded_kernel")(_kernel)
    module = Scaled(jnp.array([0.5, 1.0, 4.0]), 2.0)
    xs = [np.array([1.0, -2.0, 0.5]) + i for i in range(6)]
    want = [float(eqx.filter_jit(_kernel)(module, x, 2)["y"]) for x in xs]
    made = []
    real = stored._executable
    monkeypatch.setattr(stored, "_executable", lambda *a: made.append(1) or real(*a))

    def run_all():
        with concurrent.futures.ThreadPoolExecutor(6) as pool:
            return [float(o["y"]) for o in pool.map(lambda x: call(module, x, 2), xs)]

    TRACES.clear()
    assert run_all() == want
    assert len(made) == 1 and len(TRACES) == 1  # one export traced, one executable compiled
    for memo in [m for m in stored._LOADED if m[1] == "test_threaded_kernel"]:
        del stored._LOADED[memo]  # as in a new process
    TRACES.clear()
    assert run_all() == want
    assert len(made) == 2 and TRACES == []  # read from its file, not traced


def _callbacks(fn, *args) -> list:
    """Names of the host-callback primitives in the jaxpr of fn(*args), nested ones included."""
    found = []

    def walk(jaxpr):
        for eqn in jaxpr.eqns:
            if "callback" in eqn.primitive.name:
                found.append(eqn.primitive.name)
            for value in eqn.params.values():
                for sub in value if isinstance(value, (tuple, list)) else [value]:
                    inner = getattr(sub, "jaxpr", sub)  # a closed jaxpr's, or a jaxpr
                    if hasattr(inner, "eqns"):
                        walk(inner)

    walk(jax.make_jaxpr(fn)(*args).jaxpr)
    return found


def test_kernels_have_no_host_callbacks():
    """diffrax's checks of SaveAt(ts=...) are host callbacks, which neither JAX's persistent
    cache nor an export holds: the phase linearisation and the backward Riccati phase (both
    modes) read their samples without them."""
    from semiquad_jax.control import riccati as ric
    from semiquad_jax.control import transverse as tr
    from semiquad_jax.gait import load_gait
    from semiquad_jax.hybrid import SimConfig, simulate_reduced
    from semiquad_jax.params import RobotParams

    params = RobotParams()
    sol = simulate_reduced(
        load_gait("bundled:rigid_medium_deg3"), params, SimConfig.for_impact("rigid", grid=0)
    )
    ph = sol.phases
    k, ts = 1, jnp.linspace(0.0, ph.duration[1], 9)
    w = ric.Weights()
    lin = lambda th, thd, d: tr._phase_linearisation.__wrapped__(params, ph.curve(k), th, thd, d, 9)  # noqa: E731
    assert _callbacks(lin, ph.theta_start[k], ph.thetadot_start[k], ph.duration[k]) == []
    for derivative in (False, True):
        back = lambda h, t, d=derivative: ric._backward_phase.__wrapped__(  # noqa: E731
            params, ph.curve(k), ph.theta_end[k], ph.thetadot_end[k], ph.duration[k], t, h, w.q, w.r, 1e-10, d
        )
        assert _callbacks(back, jnp.asarray(w.q), ts) == []
    # The check finds what it looks for: saved times given to diffrax as SaveAt(ts=...) add them.
    import diffrax

    def saved(d):
        return diffrax.diffeqsolve(
            diffrax.ODETerm(lambda t, y, args: -y),
            diffrax.Dopri5(),
            0.0,
            d,
            None,
            jnp.ones(2),
            saveat=diffrax.SaveAt(ts=jnp.linspace(0.0, d, 5)),
            stepsize_controller=diffrax.PIDController(rtol=1e-6, atol=1e-6),
            throw=False,
        ).ys

    assert _callbacks(saved, ph.duration[k])
