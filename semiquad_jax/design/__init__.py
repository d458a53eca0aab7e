"""Gait design: the design space, differentiable objectives and batched multi-start search."""

from .multistart import DesignSettings as DesignSettings
from .multistart import design as design
from .multistart import polish_periodicity as polish_periodicity
from .multistart import verify as verify
from .objective import COST_KINDS as COST_KINDS
from .objective import ObjectiveWeights as ObjectiveWeights
from .objective import make_objective as make_objective
from .space import DesignSpace as DesignSpace
from .space import STEP_CONFIGURATIONS as STEP_CONFIGURATIONS
