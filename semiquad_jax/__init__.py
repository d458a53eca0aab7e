"""semiquad_jax: differentiable gait design for the SemiQuad robot in JAX."""

import jax as _jax

# Float64 is required: event root finding fails in float32 (DESIGN.md §6). This must run
# before any array is created, hence at import of the package.
_jax.config.update("jax_enable_x64", True)

from .params import RobotParams as RobotParams  # noqa: E402
