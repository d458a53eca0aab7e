"""The margins of the constrained search: those its rows impose (the requested ones plus a
sampling allowance) and those the simulator of record confirms."""

from __future__ import annotations

import dataclasses

import numpy as np

from ... import metrics
from ...params import RobotParams
from ..problem.constraints import Margins

__all__ = [
    "SAMPLING_ALLOWANCE",
    "JOINT_SPEED_ALLOWANCE",
    "tightened",
    "simulator_margins",
    "confirmed",
    "CONFIRMED_BY",
    "MARGIN_KEYS",
]

# Margins are imposed a little tighter than requested: the rows are sampled on Chebyshev nodes,
# the verification on the simulator's dense grid.
SAMPLING_ALLOWANCE = dict(lift_off=5e-4, friction=0.01, normal_force=1.0, torque=0.005)
# A joint-speed limit is imposed this fraction lower (the torque's allowance).  The largest joint
# speeds sit at phase ends (before an impact, after one), which the nodes and the simulator's grid
# both have: on the bundled realisable gait the 17 and 33 nodes and the simulator's 48- and
# 400-point grids give the same maxima to 1e-4 rad/s; the allowance covers the fast path's and
# the simulator's difference in θ̇ and a maximum inside a phase.
JOINT_SPEED_ALLOWANCE = 0.005

MARGIN_KEYS = metrics.MARGIN_KEYS  # one list of margin names, the simulator's
# The requested margin (a field of Margins) that each achieved margin must reach. `clearance` is
# left out: its row bounds h/(1 − w²) at the fast path's nodes, another quantity than the
# simulator's swing clearance.
CONFIRMED_BY = dict(
    lift_off="lift_off",
    friction_stance="friction",
    friction_impact="friction",
    normal_force="normal_force",
    torque="torque",
    joint_height="joint_height",
)
# Slack of the joint-height check: its row has no sampling allowance, the polish meets it to 1e-9.
JOINT_HEIGHT_SLACK = 1e-9


def tightened(margins: Margins) -> Margins:
    """`margins` plus :data:`SAMPLING_ALLOWANCE`, a joint-speed limit lowered by
    :data:`JOINT_SPEED_ALLOWANCE` (the margins the solver imposes)."""
    out = dataclasses.replace(margins, **{k: getattr(margins, k) + v for k, v in SAMPLING_ALLOWANCE.items()})
    if margins.joint_speed is not None:
        out = dataclasses.replace(out, joint_speed=margins.joint_speed * (1.0 - JOINT_SPEED_ALLOWANCE))
    return out


def simulator_margins(
    met: dict, j: int, params: RobotParams | None = None, joint_speed: float | None = None
) -> dict | None:
    """The margins the simulator of record measures for member j of :func:`..verify.verify`:
    :func:`~semiquad_jax.metrics.margins_from_metrics` as ``semiquad simulate --json`` reports
    them (:func:`~semiquad_jax.metrics.margins_to_json`: positive = inside, in the units of the
    margin flags; None for a failed cycle, and for a ratio without a positive normal impulse),
    and with a joint-speed limit `joint_speed` [rad/s] also ``joint_speed``, the limit minus the
    largest speed of q2..q5 on the simulator's grid (:func:`~semiquad_jax.metrics.joint_speed_margin`)."""
    member = {k: np.asarray(met[k][j]) for k in met}
    if int(member["status"]) != 0:
        return None
    out = metrics.margins_to_json(metrics.margins_from_metrics(member, params))
    if joint_speed is not None:
        out["joint_speed"] = metrics.joint_speed_margin(member["max_joint_speed"], joint_speed)
    return out


def confirmed(achieved: dict | None, margins: Margins, realisable_flag: bool) -> tuple[bool, str]:
    """Whether simulator margins (:func:`simulator_margins`) meet the requested ones: each
    achieved margin ≥ the requested one of :data:`CONFIRMED_BY` (joint height within
    :data:`JOINT_HEIGHT_SLACK`), and with a joint-speed limit every speed of q2..q5 within it
    (``joint_speed`` ≥ 0); (ok, the first one that fails or '')."""
    if not realisable_flag or achieved is None:
        return False, "not realisable in the simulator"
    for name, field in CONFIRMED_BY.items():
        need = getattr(margins, field) - (JOINT_HEIGHT_SLACK if name == "joint_height" else 0.0)
        if achieved[name] is None or not achieved[name] >= need:
            return False, name
    if margins.joint_speed is not None and not achieved.get("joint_speed", -np.inf) >= 0.0:
        return False, "joint_speed"
    return True, ""
