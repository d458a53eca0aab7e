"""A library's fail-safe in MuJoCo (``semiquad mujoco --library LIB``): the look-ahead of
:func:`.switching.predict_start` in the full model chooses, from the jolted start state, the gait
whose closed loop survives nearest its orbit, and MuJoCo walks that gait under its own controller
from the same state.

The decision is taken once, at the start, in the toolkit's model (the state is the same toolkit
state MuJoCo starts from, :func:`semiquad_jax.engine.walk.walk`'s `x0`); the walk is then one gait's,
reported as ``semiquad mujoco`` reports it, with the decision added under ``library``.
"""

from __future__ import annotations

import numpy as np

from .. import full

__all__ = ["mujoco_library_walk"]


def mujoco_library_walk(lib, start=None, errors=None, floor=None, law_name: str = "default",
                        settings=None, contact=None, mu=None, support: str = "same",
                        contact_aware=None, lookahead: int = 3, runner=None, log=None):  # fmt: skip
    """(result, summary) of the walk of the gait :func:`.switching.predict_start` chooses.

    Arguments:
        lib: a :class:`~.store.Library` or its directory.
        start: the id of the gait whose nominal start `errors` perturb (default the first usable).
        errors: {name: value} of full.ERROR_NAMES added to that start.
        floor: a floor patch [m] under the first front-foot landing (the look-ahead takes the floor
            as flat).  The look-ahead is that of ``closedloop --library --decide predict`` (the
            library's impact mode, the robot's friction: `mu` sets MuJoCo's floor only).
        law_name, settings, contact, mu, support, contact_aware: of
            :func:`semiquad_jax.engine.run.prepare_walk`.
        lookahead: cycles of each gait's look-ahead, ≥ 1.
        runner: a :func:`.switching.library_runner` result to reuse.

    Raises:
        LibraryError: of the library, an unknown `start`, `lookahead` < 1.
    """
    from ..engine.run import prepare_walk, walk_prepared
    from .store import LibraryError, load_library
    from .switching import library_runner, predict_start, run_settings

    if not hasattr(lib, "stack"):
        lib = load_library(lib)
    if int(lookahead) < 1:
        raise LibraryError(f"--lookahead-cycles must be >= 1, got {lookahead}")
    r = library_runner(lib, law=law_name, contact_aware=contact_aware) if runner is None else runner
    ids = r["ids"]
    if start is not None and start not in ids:
        raise LibraryError(
            f"--start {start!r}: no usable gait of that id in {lib.root}; ids: {', '.join(ids)}"
        )
    g0 = 0 if start is None else ids.index(start)
    x0 = np.asarray(full.perturb_state(full.nominal_start(r["sols"][g0]), errors or {}))
    # The look-ahead of `closedloop --library --decide predict` (the robot's own friction: `mu`
    # is MuJoCo's floor only).
    g, why, looked = predict_start(r, x0, g0, int(lookahead), *run_settings(r), log=log)
    entry = lib[ids[g]]
    prep = prepare_walk(
        entry.gait,
        law_name,
        entry.controller,
        lib.impact,
        mu,
        settings,
        contact,
        None,
        support,
        contact_aware,
    )
    result, summary = walk_prepared(prep, None, floor, x0=x0)
    summary["errors"] = dict(errors or {})
    summary["library"] = {
        "library": str(lib.root),
        "library_size": len(ids),
        "start": ids[g0],
        "gait": ids[g],
        "reason": why,
        "horizon": int(lookahead),
        "lookahead": looked,
    }
    return result, summary
