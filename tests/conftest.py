"""Shared test configuration.

`semiquad_jax` is imported first: it switches JAX to float64, which must happen before any array
exists (docs/model.md §6).  Strict rank promotion (`jax_numpy_rank_promotion = "raise"`) is *not* set:
the package relies on implicit rank promotion in `model.kinetic_energy` and `model.angular_momentum`
((5, 2) link velocities/positions against a (2,) base velocity or point, so the rigid impact fails
under it) and in `reduced.speed_profile` ((64, 1) panel half-widths times the (8,) Gauss nodes).

The thesis's published gaits ship with the package (`semiquad_jax/data/thesis_gaits.json`); the
fixtures below give them as the file, its raw entries and `Gait`s.

Compiles dominate the suite's time, so the test run keeps a persistent XLA compilation cache in
the checkout (`.jax_cache/`, git-ignored; `SEMIQUAD_JAX_CACHE` overrides it).  It is exported in
the environment, so the subprocesses the tests start (the CLI, scripts) and the pytest-xdist
workers (`make test` runs `pytest -n 2`) share it: a function compiled once is loaded, not
recompiled, by the others.  Set it here, not in a test module: a module that sets its own cache
directory at import changes it for every test after it.

Fixtures that compile (a jitted simulator, a designed gait) should be `scope="session"` or
`"module"` and live where their users are; with `--dist loadfile` a module runs in one worker, so
a module-scoped fixture is built once per run.  Mark a test `@pytest.mark.slow` only when it is
genuinely long (over ~30 s cold on an idle machine) and cannot be made cheaper: `make test` leaves
the slow tests out (so that a cold run stays inside 10 minutes), `make test-slow` runs them, and CI
(`.ci/run`) runs both.
"""

import os
from pathlib import Path

_CACHE = os.environ.setdefault("SEMIQUAD_JAX_CACHE", str(Path(__file__).resolve().parents[1] / ".jax_cache"))
# XLA's CPU backend without LLVM's optimisation passes (``--xla_backend_optimization_level=0``): the
# same programs, compiled faster and run slower, which suits a suite that is four fifths compiling.
# Exported, so the tests' subprocesses get it too.  SEMIQUAD_JAX_TEST_OPTIMISE=1 keeps XLA's default.
_FLAGS = os.environ.get("XLA_FLAGS", "")
if os.environ.get("SEMIQUAD_JAX_TEST_OPTIMISE") != "1" and "xla_backend_optimization_level" not in _FLAGS:
    os.environ["XLA_FLAGS"] = f"{_FLAGS} --xla_backend_optimization_level=0".strip()

import semiquad_jax  # noqa: E402, F401  (first of the package: enables float64 before any array exists)

# isort: split
import json  # noqa: E402

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_compilation_cache_dir", _CACHE)
# Cache every compile of half a second or more (the default, 1 s, leaves many of the tests' out).
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

from semiquad_jax.gait import THESIS_GAITS_FILE, load_gaits  # noqa: E402


def pytest_generate_tests(metafunc):
    """Parametrise every test that asks for `thesis_gait_id` over the published gaits."""
    if "thesis_gait_id" in metafunc.fixturenames:
        ids = [entry["id"] for entry in json.loads(THESIS_GAITS_FILE.read_text())["gaits"]]
        metafunc.parametrize("thesis_gait_id", ids)


@pytest.fixture(scope="session")
def run_on_two_devices():
    """`run(script, *args, timeout=300)`: `script` in a new Python process with two forced CPU
    devices (``--xla_force_host_platform_device_count=2``), the arguments on its command line;
    asserts that it succeeded and returns the JSON it printed after ``RESULT ``."""
    import subprocess
    import sys

    def run(script: str, *args, timeout: float = 300):
        flags = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
        env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS=flags)
        proc = subprocess.run(
            [sys.executable, "-c", script, *map(str, args)],
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout,
        )
        assert proc.returncode == 0, proc.stderr[-4000:]
        return json.loads(next(line for line in proc.stdout.splitlines() if line.startswith("RESULT "))[7:])

    return run


@pytest.fixture(scope="session")
def thesis_gaits_file() -> Path:
    """The published gaits' file (shipped with the package)."""
    return THESIS_GAITS_FILE


@pytest.fixture(scope="session")
def thesis_entries() -> dict:
    """The published entries (with `T_tot`), by id."""
    return {entry["id"]: entry for entry in json.loads(THESIS_GAITS_FILE.read_text())["gaits"]}


@pytest.fixture(scope="session")
def thesis_gaits() -> dict:
    """The published gaits as `Gait`s, by id."""
    return {gait.name: gait for gait in load_gaits(THESIS_GAITS_FILE)}
