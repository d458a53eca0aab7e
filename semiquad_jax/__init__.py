"""semiquad_jax: differentiable gait design for the SemiQuad robot in JAX.

The public API (the pipeline from the bottom up):

* :class:`RobotParams` — physical parameters (thesis Table 1).
* :class:`Gait`, :func:`load_gait`, :func:`save_gait` — four-phase Bezier gaits as data.
* :func:`thesis_gait`, :func:`thesis_gaits` — the thesis's published gaits (shipped in ``data/``).
* :func:`simulate_reduced`, :class:`SimConfig`, :class:`Status` — the hybrid zero dynamics.
* :func:`gait_metrics` — timing, periodicity, torques, energy, realisability.
* :func:`simulate_full`, :class:`ConstraintPD`, :class:`NominalTorque` — the 10-state model.
* :func:`load_library`, :class:`Library` — a gait library (gaits with their controllers) and the
  distance of a state to every gait of it (docs/library.md).

The names are loaded on first use (module ``__getattr__``): ``import semiquad_jax`` costs only
JAX, so that a command that needs one module (``semiquad simulate``) does not import the others
and their dependencies (diffrax, cvxpy, scipy, mujoco).
"""

import importlib as _importlib
import os as _os

# XLA's CPU client runs a compiled function's operations on one intra-op thread pool, by default
# one thread per core.  jaxlib's batched LAPACK kernels (the LU and triangular solves of a vmapped
# `jnp.linalg.solve`) split their batch over that same pool from inside a pool thread and block
# until the pieces are done; when every pool thread is such a kernel, no thread is left to run the
# pieces, and the execution never returns (every thread waiting on a futex).  On a 2-core machine
# two batched solves that XLA runs at once suffice: the closed-loop kernel of a robustness grid
# hung that way.  A pool of at least MIN_XLA_POOL threads leaves threads free to run the pieces
# unless that many such kernels run at once (not ruled out, but far beyond the two seen).
# NPROC is the pool size XLA's CPU client reads at its creation; a value set by the user is kept,
# and a JAX backend created before this import keeps its pool (tests/test_xla_pool.py).
MIN_XLA_POOL = 8
try:
    _cores = len(_os.sched_getaffinity(0))
except AttributeError:  # not on Linux
    _cores = _os.cpu_count() or 1
_os.environ.setdefault("NPROC", str(max(_cores, MIN_XLA_POOL)))

import jax as _jax  # noqa: E402 - after NPROC, which the CPU client reads when it is created

# Float64 is required: event root finding fails in float32 (docs/model.md §6). This must run
# before any array is created, hence at import of the package.
_jax.config.update("jax_enable_x64", True)

# Public name -> the module (of this package) that defines it.
_PUBLIC = {
    "ConstraintPD": "full",
    "NominalTorque": "full",
    "nominal_start": "full",
    "perturb_state": "full",
    "simulate_full": "full",
    "ColumnRules": "gait",
    "Gait": "gait",
    "load_gait": "gait",
    "load_gaits": "gait",
    "save_gait": "gait",
    "thesis_gait": "gait",
    "thesis_gaits": "gait",
    "SimConfig": "hybrid",
    "Status": "hybrid",
    "simulate_reduced": "hybrid",
    "Library": "library",
    "load_library": "library",
    "gait_metrics": "metrics",
    "RobotParams": "params",
}

__all__ = sorted(_PUBLIC)
__version__ = "0.1.0"


def __getattr__(name: str):
    module = _PUBLIC.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(_importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__():
    return sorted(set(globals()) | set(_PUBLIC))
