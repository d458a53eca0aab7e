"""Gait design: the design space, the fast path, and two searches over it — the constrained search
(:mod:`.constrained`, the default for realisable gaits) and the penalty search (:mod:`.penalty`)
— sharing the problem (:mod:`.problem`), the verification by the simulator of record
(:mod:`.verify`) and the result records (:mod:`.results`)."""

from .constrained.search import SearchSettings as SearchSettings
from .constrained.search import constrained_design as constrained_design
from .fast import fast_cycle as fast_cycle
from .penalty.multistart import DesignSettings as DesignSettings
from .penalty.multistart import design as design
from .penalty.polish import polish_periodicity as polish_periodicity
from .problem.constraints import Margins as Margins
from .problem.objective import COST_KINDS as COST_KINDS
from .problem.objective import ObjectiveWeights as ObjectiveWeights
from .problem.objective import fast_gait as fast_gait
from .problem.objective import make_objective as make_objective
from .space import STEP_CONFIGURATIONS as STEP_CONFIGURATIONS
from .space import DesignSpace as DesignSpace
from .verify import stops_at_interval_ends as stops_at_interval_ends
from .verify import verify as verify
