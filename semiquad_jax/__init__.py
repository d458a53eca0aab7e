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

import jax as _jax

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
