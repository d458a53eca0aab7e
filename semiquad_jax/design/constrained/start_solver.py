"""The per-start solver of the constrained search (:class:`StartSolver`) and the registry of the
rows phase's solvers.

Each start is solved in phases: the rows alone on a coarse node set (a feasibility problem: the
elastic method of :mod:`.solvers.elastic`, then the interior point of :mod:`.solvers.interior`),
then, where that succeeded, a short cost phase on the same nodes and the nearest point that
satisfies the rows on the fine node set (SLSQP, :mod:`.solvers.slsqp`).  The solver is built from
a :class:`ProblemSpec` (the space, the cost, the margins: plain data, so that it pickles to a
worker process, :mod:`.solve`).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

__all__ = ["ProblemSpec", "StartSolver", "ROWS_SOLVERS", "check_rows_solvers", "rows_solvers"]


@dataclasses.dataclass(frozen=True)
class ProblemSpec:
    """What a worker needs to build the problems: the space's arguments, the cost, the margins
    (a dict of :class:`..problem.constraints.Margins` fields), the node sets and the solver limits."""

    degree: int
    step: object  # a step name or a length [m]
    impact: str
    kind: object
    margins: dict
    realisable: bool = True
    nodes: int = 17  # the rows-only phase
    polish_nodes: int = 33  # the cost phase
    tol: float = 1e-8  # rows-only phase (scaled rows)
    polish_tol: float = 1e-9
    max_iter: int = 200
    polish_iter: int = 200
    params: object = None  # RobotParams (default: the robot's)
    space_object: object = None  # a DesignSpace to use as it is (one process only)
    solver: str = (
        "semiquad_jax.design.constrained.start_solver:StartSolver"  # the per-start solver, "module:name"
    )
    cost_iterations: int = 30  # the cost phase on `nodes` (0: none, the rows' solution projected)
    handoff: float = 0.0  # the rows phase is done within this violation (SearchSettings.rows_handoff)
    working_set: float | None = 1.0  # the SLSQP phases' working set (solvers/slsqp.py; None: every row)
    rows_solvers: tuple = ("elastic", "interior")  # the rows phase's solvers, each from the start

    def solver_class(self):
        """The class named by `solver` (imported here, or in a worker)."""
        import importlib

        module, _, name = self.solver.partition(":")
        return getattr(importlib.import_module(module), name)

    def space(self):
        from ..space import DesignSpace

        if self.space_object is not None:
            return self.space_object
        return DesignSpace(self.degree, self.step, self.impact)


# A rows-only IPOPT solve stops early where its largest scaled violation is still above v at
# iteration k, for each (k, v): starts that lead nowhere.
GIVE_UP = ((15, 10.0), (30, 3.0), (50, 0.5))
# Phase 3's iteration limit: a projection that succeeds needs a handful of SLSQP iterations.
PROJECTION_ITERATIONS = 30
# … and a projection stops where its last 3 iterates all violate a row by more than 10
# (:class:`.solvers.slsqp.Slsqp`'s `diverged`): it is leading away from the rows.
PROJECTION_DIVERGED = (3, 10.0)


class StartSolver:
    """The phases of one start (built once per process):

    1. the rows alone on `nodes` (a feasibility problem), done at the first iterate within
       `handoff` of every row (`ProblemSpec.handoff`; 0: within `tol`), by the solvers of
       `ProblemSpec.rows_solvers` in turn, each from the start where the one before failed
       (:func:`rows_solvers`): by default the elastic barrier method (:mod:`.solvers.elastic`:
       the least violation, smoothed ℓ1, by Gauss–Newton steps), then the dense interior point
       (:mod:`.solvers.interior`, given up early per its own schedule); IPOPT (its filter line
       search, restoration phase and watchdog; hopeless starts given up per `GIVE_UP`) can be
       asked for;
    2. SLSQP on rows and cost on `nodes` from there, at most `cost_iterations` (an active-set
       method: from a feasible point it lowers the cost in a few iterations, each cheaper than
       one of IPOPT, whose limited-memory Hessian and barrier make slow work of the same); phase
       1's cost ranks the end costs poorly, so this phase runs on every start (`cost_iterations`
       0 leaves it out: cheaper, fewer gaits, none of them optimised);
    3. SLSQP to the feasible point on `polish_nodes` nearest to where phase 2 stopped (a
       projection: a handful of iterations, at most `PROJECTION_ITERATIONS`, the cost kept);
       where that fails, SLSQP from phase 1's point.

    The SLSQP phases see a working set (`ProblemSpec.working_set`, :mod:`.solvers.slsqp`): the
    equalities and the inequalities within 1.0 of active, rows they violate added as they go.
    The rows phase keeps every row: its iterates, far from feasible, would violate rows left out.
    """

    def __init__(self, spec: ProblemSpec):
        from ..problem.constraints import Margins, make_constraints
        from .solvers.slsqp import slsqp_polisher

        self.spec = spec
        space = spec.space()
        margins = Margins(**spec.margins)
        rows = dict(kind=spec.kind, realisable=spec.realisable, margins=margins, params=spec.params)
        coarse = make_constraints(space, **rows, nodes=spec.nodes)
        fine = make_constraints(space, **rows, nodes=spec.polish_nodes)
        ws = spec.working_set
        self.cost = slsqp_polisher(coarse, spec.tol, max(1, spec.cost_iterations), working_set=ws)
        self.rows = rows_solvers(coarse, spec, share=self.cost)
        self.project = slsqp_polisher(
            fine, spec.polish_tol, min(spec.polish_iter, PROJECTION_ITERATIONS), working_set=ws,
            diverged=PROJECTION_DIVERGED,
        )  # fmt: skip

    def __call__(self, x0) -> dict:
        """Record of one start: x (the end point), f, violation, binding, success, phase,
        iterations, message, wall_s (all phases)."""
        t0 = time.perf_counter()
        rec = self.rows_phase(np.asarray(x0, dtype=float))
        if not rec["success"]:
            rec["phase"] = f"rows ({self.spec.nodes} nodes)"
            rec["wall_s"] = time.perf_counter() - t0
            return rec
        iterations = rec["iterations"]
        fine = f"{self.spec.polish_nodes} nodes"
        attempts = []
        if self.spec.cost_iterations > 0:
            opt = self.cost.solve(rec["x"], cost=True)
            iterations += opt["iterations"]
            attempts.append((self.project, opt["x"], "the cost phase's end"))
        attempts.append((self.project, rec["x"], "the rows' solution"))
        for polisher, start, what in attempts:
            final = polisher.solve(start, nearest=True)
            iterations += final["iterations"]
            final["phase"] = f"nearest feasible point ({fine}, SLSQP) to {what}"
            if final["success"]:
                break
        final["iterations"] = iterations
        final["wall_s"] = time.perf_counter() - t0
        return final

    def warm_up(self) -> None:
        """Compile every function the phases call (the rows solvers share the cost phase's)."""
        for _, polisher in self.rows:
            polisher.warm_up()
        self.project.warm_up()

    def rows_phase(self, x0) -> dict:
        """Phase 1 from x0: each rows solver in turn (`rows_solvers`), every one from x0, until
        one reaches the rows; the record's ``rows_solver`` names that one (or "none"), its
        ``iterations`` count every solver's."""
        iterations, solver = 0, "none"
        for name, polisher in self.rows:
            rec = polisher.solve(x0, cost=False)
            iterations += rec["iterations"]
            if rec["success"]:
                solver = name
                break
        rec["iterations"] = iterations
        rec["rows_solver"] = solver
        return rec


ROWS_SOLVERS = ("elastic", "interior", "ipopt")
"""The rows phase's solvers by name: the elastic method, the interior point, IPOPT (:mod:`.solvers`)."""
_ROWS_SOLVER_NAMES = dict(elastic="elastic", interior="interior point", ipopt="IPOPT")


def check_rows_solvers(names) -> tuple:
    """`names` as a tuple of :data:`ROWS_SOLVERS` names, each at most once.

    Raises:
        ValueError: an unknown or repeated name, or none.
    """
    names = tuple(str(n).strip().lower() for n in names)
    bad = [n for n in names if n not in ROWS_SOLVERS]
    if not names or bad or len(set(names)) != len(names):
        raise ValueError(
            f"`rows_solvers` must be distinct names among {', '.join(ROWS_SOLVERS)}, got {names or 'none'}"
        )
    return names


def rows_solvers(problem, spec: ProblemSpec, share) -> list:
    """The rows phase's polishers of `spec.rows_solvers` on `problem`, as (record name, polisher)
    pairs, sharing `share`'s compiled functions; the elastic method hands on within
    :data:`.solvers.elastic.HANDOFF` (or `spec.handoff` where smaller).  It and the interior point need
    a box of positive width in every free parameter; where it has none, they are left out and
    IPOPT is used (added if it was not asked for)."""
    from .solvers.elastic import HANDOFF as ELASTIC_HANDOFF
    from .solvers.elastic import elastic_polisher
    from .solvers.interior import GIVE_UP as INTERIOR_GIVE_UP
    from .solvers.interior import ITERATIONS as INTERIOR_ITERATIONS
    from .solvers.interior import interior_polisher
    from .solvers.ipopt import ipopt_polisher

    names = check_rows_solvers(spec.rows_solvers)
    accept = max(spec.tol, spec.handoff)
    if not np.all(problem.upper[1:] > problem.lower[1:]):
        names = ("ipopt",)
    out = []
    for name in names:
        if name == "elastic":
            handoff = max(spec.tol, min(spec.handoff, ELASTIC_HANDOFF))
            polisher = elastic_polisher(problem, spec.tol, share=share, accept=handoff)
        elif name == "interior":
            polisher = interior_polisher(
                problem, spec.tol, INTERIOR_ITERATIONS, INTERIOR_GIVE_UP, share=share, accept=accept
            )
        else:
            polisher = ipopt_polisher(problem, spec.tol, spec.max_iter, GIVE_UP, share=share, accept=accept)
        out.append((_ROWS_SOLVER_NAMES[name], polisher))
    return out


_WORKER: StartSolver | None = None
