"""The XLA CPU thread pool that importing the package sizes (semiquad_jax/__init__.py): large
enough that jaxlib's batched LAPACK kernels, which split their batch over the pool from inside a
pool thread and wait for the pieces, cannot occupy every thread and deadlock.

The deadlock needs as many such kernels running at once as the pool has threads; with the default
pool of one thread per core, on a 2-core machine, the function below (two independent batched
solves in a loop) hung in two of three runs of 20 calls.  Each check runs in a fresh interpreter,
since the pool is created with the first JAX backend."""

import os
import subprocess
import sys
import textwrap

import pytest

# Two batched solves that XLA may run at once on the intra-op pool, called repeatedly.
_TWO_BATCHED_SOLVES = textwrap.dedent(
    """
    import os
    import semiquad_jax
    import jax, jax.numpy as jnp

    def f(a, b, c, d):
        def body(i, carry):
            x, y = carry
            x = jax.vmap(jnp.linalg.solve)(a + i * 1e-3, x)
            y = jax.vmap(jnp.linalg.solve)(c + i * 1e-3, y)
            return x, y
        return jax.lax.fori_loop(0, 20, body, (b, d))

    k = jax.random.split(jax.random.PRNGKey(0), 4)
    a, c = (jax.random.normal(kk, (4096, 5, 5)) + 5 * jnp.eye(5) for kk in k[:2])
    b, d = (jax.random.normal(kk, (4096, 5)) for kk in k[2:])
    g = jax.jit(f)
    for _ in range(40):
        jax.block_until_ready(g(a, b, c, d))
    names = [open(f"/proc/self/task/{t}/comm").read().strip() for t in os.listdir("/proc/self/task")]
    print(os.environ["NPROC"], names.count("tf_XLAEigen"))
    """
)


def _run(code: str, env_extra: dict | None = None, timeout: float = 240.0):
    env = {k: v for k, v in os.environ.items() if k != "NPROC"}
    env["JAX_PLATFORMS"] = "cpu"  # the pool is the CPU client's; on a GPU install it may not be made
    env.update(env_extra or {})
    return subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=timeout
    )


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="counts threads in /proc")
def test_batched_solves_on_the_pool_complete_and_the_pool_has_the_minimum_size():
    import semiquad_jax

    try:
        out = _run(_TWO_BATCHED_SOLVES)
    except subprocess.TimeoutExpired:
        pytest.fail("two concurrent batched solves deadlocked XLA's CPU thread pool")
    assert out.returncode == 0, out.stderr[-2000:]
    nproc, threads = (int(v) for v in out.stdout.split())
    assert nproc >= semiquad_jax.MIN_XLA_POOL and threads == nproc


def test_a_pool_size_set_by_the_user_is_kept():
    out = _run("import os, semiquad_jax; print(os.environ['NPROC'])", {"NPROC": "3"})
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "3"
