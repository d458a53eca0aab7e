"""Gait design: the design space, differentiable objectives and batched multi-start search."""

from .fast import fast_cycle as fast_cycle
from .multistart import DesignSettings as DesignSettings
from .multistart import design as design
from .multistart import polish_periodicity as polish_periodicity
from .multistart import verify as verify
from .objective import COST_KINDS as COST_KINDS
from .objective import ObjectiveWeights as ObjectiveWeights
from .objective import fast_gait as fast_gait
from .objective import make_objective as make_objective
from .objective import make_sim_objective as make_sim_objective
from .space import STEP_CONFIGURATIONS as STEP_CONFIGURATIONS
from .space import DesignSpace as DesignSpace
from .verify import stops_at_interval_ends as stops_at_interval_ends
