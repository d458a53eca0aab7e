"""semiquad_jax: differentiable gait design for the SemiQuad robot in JAX.

The public API (the pipeline from the bottom up):

* :class:`RobotParams` — physical parameters (thesis Table 1).
* :class:`Gait`, :func:`load_gait`, :func:`save_gait` — four-phase Bezier gaits as data.
* :func:`simulate_reduced`, :class:`SimConfig`, :class:`Status` — the hybrid zero dynamics.
* :func:`gait_metrics` — timing, periodicity, torques, energy, realisability.
* :func:`simulate_full`, :class:`ConstraintPD`, :class:`NominalTorque` — the 10-state model.
"""

import jax as _jax

# Float64 is required: event root finding fails in float32 (DESIGN.md §6). This must run
# before any array is created, hence at import of the package.
_jax.config.update("jax_enable_x64", True)

from .full import ConstraintPD as ConstraintPD  # noqa: E402
from .full import NominalTorque as NominalTorque  # noqa: E402
from .full import nominal_start as nominal_start  # noqa: E402
from .full import perturb_state as perturb_state  # noqa: E402
from .full import simulate_full as simulate_full  # noqa: E402
from .gait import ColumnRules as ColumnRules  # noqa: E402
from .gait import Gait as Gait  # noqa: E402
from .gait import load_gait as load_gait  # noqa: E402
from .gait import load_gaits as load_gaits  # noqa: E402
from .gait import save_gait as save_gait  # noqa: E402
from .hybrid import SimConfig as SimConfig  # noqa: E402
from .hybrid import Status as Status  # noqa: E402
from .hybrid import simulate_reduced as simulate_reduced  # noqa: E402
from .metrics import gait_metrics as gait_metrics  # noqa: E402
from .params import RobotParams as RobotParams  # noqa: E402

__version__ = "0.1.0"
