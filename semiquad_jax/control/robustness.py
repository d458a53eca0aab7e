"""Robustness of a closed loop as one batched measurement: the basin over a grid of initial errors
and floor steps (thesis ch. 10, measured rather than sampled by hand).

Every grid point is a full-order run (10-state model, saturated torques, the lift-off contact on)
from the nominal start plus that point's errors (:func:`semiquad_jax.full.perturb_state`) over a
floor step at the first front-foot landing (:func:`semiquad_jax.full.bump_floor`).  The whole grid
is **one compiled function vmapped over the points**, not a loop of runs (a stored executable,
control.stored: a warm run loads it instead of tracing the simulator).  Each run gets the
physical verdict of :func:`.closed_loop.verdict` (a fall is θ out of range, a knee or the hip on
the floor, the stance foot lost or sliding, a phase that never ends), and the grid reduces to

* per axis, the basin's half-widths: from the grid point nearest zero (the other axes at theirs)
  outward, the largest error in each direction up to which every point survives;
* the surviving fraction of the grid;
* per point the verdict and the failing phase, for the survival map (:func:`plots.survival_map`).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from .. import full
from ..hybrid import HybridSolution, SimConfig
from ..params import RobotParams
from .closed_loop import VERDICTS, feedback_law, run_summary
from .stored import stored_jit
from .transverse import TransverseModel

__all__ = [
    "AXIS_NAMES",
    "DEFAULT_ERRORS",
    "DEFAULT_FLOOR",
    "GridAxis",
    "parse_axis",
    "grid_axes",
    "measure",
    "measure_gains",
    "half_widths",
]

AXIS_NAMES = full.ERROR_NAMES + ("floor",)
DEFAULT_ERRORS = {"thetadot": (-0.4, 0.4, 17)}
DEFAULT_FLOOR = (-0.01, 0.01, 9)
MAX_POINTS = 4096  # a grid beyond this is a study: split it


@dataclasses.dataclass(frozen=True)
class GridAxis:
    """One axis of the grid: a state coordinate of full.ERROR_NAMES (an additive error at the
    start) or ``floor`` (the height [m] of the floor under the first front-foot landing)."""

    name: str
    values: np.ndarray

    def __post_init__(self):
        if self.name not in AXIS_NAMES:
            raise ValueError(f"unknown grid axis {self.name!r}; allowed: {', '.join(AXIS_NAMES)}")


def parse_axis(spec: str, name: str | None = None) -> tuple[str, float, float, int]:
    """(name, lo, hi, n) from ``NAME=LO:HI:N`` (or ``LO:HI:N`` with `name` given).

    Raises:
        ValueError: naming the argument, on an unknown name, a malformed range, non-finite bounds,
            lo > hi, or n < 1 (n = 1 needs lo = hi).
    """
    text = spec
    if name is None:
        name, sep, text = spec.partition("=")
        name = name.strip()
        if not sep:
            raise ValueError(f"grid axis {spec!r}: expected NAME=LO:HI:N")
    if name not in AXIS_NAMES:
        raise ValueError(f"grid axis {spec!r}: unknown name {name!r}; allowed: {', '.join(AXIS_NAMES)}")
    parts = text.split(":")
    if len(parts) != 3:
        raise ValueError(f"grid axis {spec!r}: expected LO:HI:N, e.g. -0.4:0.4:17")
    try:
        lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError:
        raise ValueError(f"grid axis {spec!r}: LO and HI must be numbers and N an integer") from None
    _check_range(name, lo, hi, n)
    return name, lo, hi, n


def _check_range(name, lo, hi, n) -> None:
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError(f"grid axis {name}: LO and HI must be finite, got {lo}, {hi}")
    if int(n) < 1:
        raise ValueError(f"grid axis {name}: the number of points must be >= 1, got {n}")
    if lo > hi or (int(n) == 1 and lo != hi):
        raise ValueError(f"grid axis {name}: need LO <= HI (LO = HI for one point), got {lo}:{hi}:{n}")
    if name == "floor" and max(abs(lo), abs(hi)) >= 0.1:
        raise ValueError(f"grid axis floor: heights must be below 0.1 m in magnitude, got {lo}:{hi}")


def grid_axes(errors: dict | None = None, floor=DEFAULT_FLOOR) -> list[GridAxis]:
    """The axes of a grid: `errors` {name: (lo, hi, n)} (default θ̇0 −0.4…0.4 rad/s in 17) and
    `floor` (lo, hi, n) [m] (default −10…+10 mm in 9; None for a flat floor)."""
    errors = DEFAULT_ERRORS if errors is None else errors
    items = list(errors.items()) + ([] if floor is None else [("floor", tuple(floor))])
    if not items:
        raise ValueError("the grid needs at least one axis (`errors` or `floor`)")
    axes = []
    for name, (lo, hi, n) in items:
        if name not in AXIS_NAMES:
            raise ValueError(f"unknown grid axis {name!r}; allowed: {', '.join(AXIS_NAMES)}")
        _check_range(name, float(lo), float(hi), int(n))
        axes.append(GridAxis(name, np.linspace(float(lo), float(hi), int(n))))
    if len({a.name for a in axes}) != len(axes):
        raise ValueError(f"each grid axis may appear once, got {[a.name for a in axes]}")
    size = math.prod(len(a.values) for a in axes)
    if size > MAX_POINTS:
        raise ValueError(f"the grid has {size} points; at most {MAX_POINTS} in one measurement")
    return axes


def _points(sol: HybridSolution, axes: list[GridAxis], cycles: int):
    """Start states (P, 10), floors (P, cycles, 4) and the grid coordinates (P, n_axes)."""
    coords = np.array(list(itertools.product(*(a.values for a in axes))), dtype=float)
    x_nom = full.nominal_start(sol)
    x0s, floors = [], []
    for row in coords:
        errors = {a.name: v for a, v in zip(axes, row, strict=True) if a.name != "floor"}
        dh = next((v for a, v in zip(axes, row, strict=True) if a.name == "floor"), 0.0)
        x0s.append(full.perturb_state(x_nom, errors))
        floors.append(full.bump_floor(dh, cycles))
    return jnp.stack(x0s), jnp.stack(floors), coords


@stored_jit("control_robustness_lanes")
def _lanes(sol, tm, law, params, config, x0s, floors, cycles, lift_off_contact):
    """The run summaries of the lanes (start, floor), vmapped."""

    def one(x0, floor):
        res = full.simulate_full(sol, x0, law, params, config, cycles, True, floor, lift_off_contact)
        return run_summary(tm, params, config, res, x0)

    return jax.vmap(one)(x0s, floors)


def measure(
    sol: HybridSolution,
    tm: TransverseModel,
    law,
    axes: list[GridAxis] | None = None,
    cycles: int = 10,
    params: RobotParams | None = None,
    config: SimConfig | None = None,
    lift_off_contact: bool = True,
) -> dict:
    """The closed loop's basin over a grid, every point one run of the batch.

    Arguments:
        sol: the nominal (polished, periodic) reduced solution of the gait.
        tm: its transverse model (for x⊥ and the law's tables).
        law: the torque law (a :class:`~.closed_loop.TransverseFeedback`, full.ConstraintPD, …).
        axes: the grid (:func:`grid_axes`; default θ̇0 × floor, 17 × 9).
        cycles: cycles per run, ≥ 1.
        params, config: robot parameters and simulation settings (config.impact must be the
            controller's).

    Returns:
        A JSON-able dict: ``axes`` ({name: values}), ``cycles``, ``points`` (per point: its
        coordinates, ``survived``, ``verdict`` (closed_loop.VERDICTS), ``failed_phase`` (1.. over the
        run, None if it survived), ``cycles_completed``, ``final_error``, ``contacts``),
        ``surviving_fraction``, ``half_widths`` ({axis: {"minus", "plus", "minus_bounded",
        "plus_bounded"}}, see :func:`half_widths`), ``verdict_counts`` and ``seconds``.
    """
    if int(cycles) < 1:
        raise ValueError(f"`cycles` must be >= 1, got {cycles}")
    params = RobotParams() if params is None else params
    config = SimConfig.for_impact("rigid", grid=16) if config is None else config
    axes = grid_axes() if axes is None else axes
    t0 = time.perf_counter()
    x0s, floors, coords = _points(sol, axes, int(cycles))
    runs = _lanes(sol, tm, law, params, config, x0s, floors, int(cycles), bool(lift_off_contact))
    return _reduce(axes, coords, runs, cycles, lift_off_contact, time.perf_counter() - t0)


def _reduce(axes, coords, runs, cycles, lift_off_contact, seconds) -> dict:
    """The JSON-able result of :func:`measure` from the per-point run summaries `runs`."""
    runs = {k: np.asarray(v) for k, v in runs.items()}
    names = [a.name for a in axes]
    points = []
    for i, row in enumerate(coords):
        code = int(runs["verdict"][i])
        points.append(
            {
                **{n: float(v) for n, v in zip(names, row, strict=True)},
                "survived": bool(runs["survived"][i]),
                "verdict": VERDICTS[code],
                "failed_phase": int(runs["verdict_phase"][i]) or None,
                "cycles_completed": int(runs["verdict_phase"][i] - 1) // 4 if code else int(cycles),
                "final_error": float(runs["final_error"][i]) if runs["survived"][i] else None,
                "contacts": int(runs["contact_count"][i]),
                "max_slide_mm": 1000.0 * float(runs["max_slide"][i]),
            }
        )
    alive = np.array([p["survived"] for p in points]).reshape([len(a.values) for a in axes])
    counts = {}
    for p in points:
        counts[p["verdict"]] = counts.get(p["verdict"], 0) + 1
    return {
        "axes": {a.name: [float(v) for v in a.values] for a in axes},
        "cycles": int(cycles),
        "lift_off_contact": bool(lift_off_contact),
        "points": points,
        "surviving_fraction": float(alive.mean()),
        "half_widths": half_widths(axes, alive),
        "verdict_counts": counts,
        "seconds": seconds,
    }


def measure_gains(
    sol: HybridSolution,
    tm: TransverseModel,
    gains,
    axes: list[GridAxis] | None = None,
    cycles: int = 10,
    params: RobotParams | None = None,
    config: SimConfig | None = None,
    stance_limits: tuple | None = None,
    lift_off_contact: bool = True,
) -> list[dict]:
    """:func:`measure` of the TransverseFeedback law (closed_loop.feedback_law with
    `stance_limits`) of each gain in `gains` (G gain samples (4, N, 4, 9)) on the same grid, one
    after another in this thread (the same compiled kernel for every gain; the gains as one
    batched argument split over threads has hung), the results in `gains`' order."""
    gains = [np.asarray(g, dtype=float) for g in gains]
    if not gains:
        raise ValueError("`gains` is empty: give at least one gain (4, N, 4, 9)")
    return [
        measure(sol, tm, feedback_law(tm, g, stance_limits), axes, cycles, params, config, lift_off_contact)
        for g in gains
    ]


def half_widths(axes: list[GridAxis], alive: np.ndarray) -> dict:
    """Per axis, the basin's extent along it through the grid point nearest zero.

    Along axis a, the other axes held at their points nearest zero: ``plus`` is the largest grid
    value ≥ the centre up to which every point survives (``minus`` the same downward), 0 where the
    centre itself falls, None where the centre value is not 0 and the side is empty.
    ``*_bounded`` is False where the basin reaches the end of the grid (the true half-width is
    then at least that value).
    """
    alive = np.asarray(alive, dtype=bool)
    centre = tuple(int(np.argmin(np.abs(a.values))) for a in axes)
    out = {}
    for j, a in enumerate(axes):
        index = list(centre)
        line = []
        for i in range(len(a.values)):
            index[j] = i
            line.append(bool(alive[tuple(index)]))
        c = centre[j]
        entry = {}
        for side, step in (("plus", 1), ("minus", -1)):
            if not line[c]:
                entry[side], entry[f"{side}_bounded"] = 0.0, True
                continue
            i = c
            while 0 <= i + step < len(line) and line[i + step]:
                i += step
            entry[side] = float(a.values[i])
            entry[f"{side}_bounded"] = 0 <= i + step < len(line)
        out[a.name] = entry
    return out
