"""The controller's weights chosen by the basin they give, not fixed in advance.

The transverse cost's weights (Q = diag(q_I, q_y I4, q_ẏ I4), R = r I4) decide how hard the law
pulls the joints back onto the constraint and how much of the speed error it corrects per cycle.
No one choice holds every gait: stiff constraint gains fight a speed error with large joint
accelerations (and the stance foot slips), soft ones let the joints drift into the floor.  So
:func:`select_weights` tries a small set of candidates on the gait itself: for each, the periodic
Riccati gain (what the polished SDP gain converges to) and its closed loop's basin on a coarse grid
(:func:`.robustness.measure`), and keeps the candidate with the widest basin — the θ̇0 half-widths
first (the smaller side), then the floor's, then the surviving fraction.  The candidates' closed
loops are measured by :func:`.robustness.measure_gains`, one call of the same compiled kernel a
candidate.
"""

from __future__ import annotations

import time

import numpy as np

from .closed_loop import feedback_law
from .riccati import Weights, periodic_riccati
from .robustness import grid_axes, measure_gains

__all__ = [
    "CANDIDATES",
    "SELECTION_ERRORS",
    "SELECTION_FLOOR",
    "SELECTION_CYCLES",
    "MUJOCO_STEPS",
    "MUJOCO_SPEED_TOLERANCE",
    "mujoco_check",
    "diagonal_weights",
    "select_weights",
]

# (q_I, q_y, q_ẏ, r): from a constraint loop of kp = sqrt(q_y / r) = 100 (the thesis's proportions)
# to 400 with a damped speed term; "soft" corrects the speed error least per cycle.  A tie goes to
# the earlier candidate: "medium" first, the weights under which the bundled realisable gait walks
# MuJoCo's 20 steps at its nominal speed (+1.7 %; "stiff", whose q_I = 0.1 corrects the speed
# least, walks them 12 % fast: docs/control.md, "Choosing the weights"), the thesis's last.
CANDIDATES = {
    "medium": (1.0, 400.0, 4.0, 0.01),
    "stiff": (0.1, 1600.0, 8.0, 0.01),
    "soft": (0.1, 100.0, 1.0, 0.01),
    "thesis": (10.0, 100.0, 1.0, 0.01),
}
# The selection's grid: θ̇0 errors of ±0.2 rad/s and floor steps of ±5 mm, each with the others
# (9 closed loops a candidate), over SELECTION_CYCLES cycles — enough to tell the candidates
# apart at a fraction of the default robustness grid's cost.
SELECTION_ERRORS = {"thetadot": (-0.2, 0.2, 3)}
SELECTION_FLOOR = (-0.005, 0.005, 3)
SELECTION_CYCLES = 6
# The MuJoCo confirmation: steps walked from the nominal start, and the largest mean-speed error
# (relative to the nominal speed) that counts as walking the gait (README, "Must show").
MUJOCO_STEPS = 10
MUJOCO_SPEED_TOLERANCE = 0.05


def diagonal_weights(q_i: float, q_y: float, q_ydot: float, r: float) -> Weights:
    """Weights with Q = diag(q_I, q_y I4, q_ẏ I4), R = r I4, Q_J = 0 (each finite and > 0)."""
    values = (q_i, q_y, q_ydot, r)
    for name, v in zip(("q_I", "q_y", "q_ydot", "r"), values, strict=True):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"weight {name} must be finite and > 0, got {v}")
    return Weights(q=np.diag([float(q_i)] + [float(q_y)] * 4 + [float(q_ydot)] * 4), r=float(r) * np.eye(4))


def _score(result: dict) -> tuple:
    """Larger is better: the θ̇0 basin's smaller side, the floor's, the surviving fraction."""

    def side(name):
        hw = result["half_widths"].get(name)
        return 0.0 if hw is None else min(-hw["minus"], hw["plus"])

    return (round(side("thetadot"), 9), round(side("floor"), 9), result["surviving_fraction"])


def select_weights(
    params,
    config,
    sol,
    tm,
    candidates: dict | None = None,
    errors: dict | None = None,
    floor=SELECTION_FLOOR,
    cycles: int = SELECTION_CYCLES,
    log=None,
    stance_limits: tuple | None = None,
    mujoco_steps: int = MUJOCO_STEPS,
) -> dict:
    """The candidate weights whose Riccati closed loop has the widest basin on `sol`'s orbit and
    walks in MuJoCo.

    The candidates are ranked by their basin in the full model (:func:`_score`); then, in that
    order, each is walked `mujoco_steps` steps in MuJoCo under its Riccati gain (the law the
    controller's default is within 1e-2 of in spectral radius), and the first that walks them with
    its mean speed within MUJOCO_SPEED_TOLERANCE of the nominal one is kept.  The full model's
    rigid impact and MuJoCo's compliant landing differ, and a weight choice that corrects the speed
    error weakly (a small q_I) can hold the rigid model's orbit yet drift onto a faster one in
    MuJoCo.  Where none walks, the widest basin is kept and the reason says so.

    Arguments:
        params, config: robot parameters and the run settings (config.impact the gait's).
        sol, tm: the polished nominal orbit and its transverse model.
        candidates: {name: (q_I, q_y, q_ẏ, r)} (default CANDIDATES).
        errors, floor, cycles: the grid of :func:`.robustness.grid_axes` each candidate is measured
            on (default θ̇0 −0.2, 0, +0.2 rad/s × floor −5, 0, +5 mm, 6 cycles).
        stance_limits: (μ', N_min) of the contact-aware law (closed_loop.feedback_law), or None.
        mujoco_steps: steps of each MuJoCo walk; 0 ranks by the full model's basin alone.

    Returns:
        JSON-able: ``chosen`` (name), ``weights`` (its 4 numbers), ``reason``, ``candidates`` (per
        name: weights, the reference's Riccati sweeps, half_widths, surviving_fraction,
        verdict_counts, the seconds of its Riccati sweeps, and ``mujoco`` where it was walked:
        survived, steps_walked, speed_error, max_slip_mm, failure, seconds), ``grid`` (the axes
        measured), ``measure_seconds`` (the batch of every candidate's closed loops),
        ``mujoco_steps`` and ``references`` ({name: its riccati.RiccatiSolution}, not JSON-able:
        the caller reuses the chosen one and drops the key).
    """
    candidates = CANDIDATES if candidates is None else candidates
    if not candidates:
        raise ValueError("`candidates` is empty: give at least one (q_I, q_y, q_ydot, r)")
    log = log or (lambda msg: None)
    axes = grid_axes(SELECTION_ERRORS if errors is None else errors, floor)
    ph = sol.phases
    names = list(candidates)

    def reference(name):
        t0 = time.perf_counter()
        w = diagonal_weights(*candidates[name])
        return periodic_riccati(
            params, tm, ph.theta_end, ph.thetadot_end, weights=w
        ), time.perf_counter() - t0

    # One after another: JAX executions launched from several threads at once have hung.
    references = [reference(name) for name in names]
    t0 = time.perf_counter()
    results = measure_gains(
        sol, tm, [r.gain for r, _ in references], axes, cycles, params, config, stance_limits
    )  # fmt: skip
    batch_seconds = time.perf_counter() - t0
    table, scores = {}, {}
    for name, (ref, seconds), r in zip(names, references, results, strict=True):
        values = candidates[name]
        scores[name] = _score(r)
        table[name] = {
            "weights": [float(v) for v in values],
            "riccati_sweeps": int(ref.sweeps),
            "half_widths": r["half_widths"],
            "surviving_fraction": r["surviving_fraction"],
            "verdict_counts": r["verdict_counts"],
            "seconds": seconds,
        }
        hw = r["half_widths"]["thetadot"] if "thetadot" in r["half_widths"] else None
        basin = "" if hw is None else f"θ̇0 basin {hw['minus']:+.2f} … {hw['plus']:+.2f} rad/s, "
        log(
            f"weights {name} {tuple(values)}: {basin}surviving {r['surviving_fraction']:.2f} "
            f"(Riccati {seconds:.1f} s)"
        )
    log(f"closed loops of the {len(names)} candidates measured together in {batch_seconds:.1f} s")
    order = sorted(candidates, key=lambda n: scores[n], reverse=True)  # stable: ties keep their order
    chosen, walked = order[0], None
    if mujoco_steps:
        laws = {
            name: feedback_law(tm, ref.gain, stance_limits)
            for name, (ref, _) in zip(names, references, strict=True)
        }
        chosen, walked = _confirm_in_mujoco(order, laws, sol, params, int(mujoco_steps), table, log)
    reason = (
        f"widest basin of {len(candidates)} candidates on {len(r['points'])} closed loops each (θ̇0 half-width's smaller side {scores[chosen][0]:.3g} rad/s, floor "
        f"{1000 * scores[chosen][1] + 0.0:.3g} mm, surviving fraction {scores[chosen][2]:.3f})"
    )
    if walked is not None:
        reason = (f"{reason}; " if walked == "confirmed" and chosen == order[0] else f"{reason}, ") + {
            "confirmed": f"walks {mujoco_steps} MuJoCo steps within {MUJOCO_SPEED_TOLERANCE:.0%} of its speed",
            "none": f"no candidate walks {mujoco_steps} MuJoCo steps within {MUJOCO_SPEED_TOLERANCE:.0%} of its speed: the widest basin kept",
            "unavailable": "MuJoCo not installed: not walked",
        }[walked]
        if walked == "confirmed" and chosen != order[0]:
            before = order[: order.index(chosen)]
            reason = f"{reason}; {', '.join(before)}, ranked before it by basin, {'does' if len(before) == 1 else 'do'} not"
    return {
        "chosen": chosen,
        "weights": [float(v) for v in candidates[chosen]],
        "reason": reason,
        "candidates": table,
        "grid": {a.name: [float(v) for v in a.values] for a in axes},
        "cycles": int(cycles),
        "stance_limits": None if stance_limits is None else [float(v) for v in stance_limits],
        "mujoco_steps": int(mujoco_steps),
        "mujoco_speed_tolerance": MUJOCO_SPEED_TOLERANCE,
        "measure_seconds": batch_seconds,
        "references": {name: ref for name, (ref, _) in zip(names, references, strict=True)},
    }


def mujoco_check(sol, law, params, steps: int = MUJOCO_STEPS) -> dict | None:
    """Walk `sol`'s orbit `steps` steps in MuJoCo under `law` from the nominal start (the MuJoCo
    engine's default contact and walk settings); None where MuJoCo is not installed."""
    try:  # the walk itself (engine.walk), not engine.run, which builds laws from controllers
        from ..engine.mjcf import ContactSettings
        from ..engine.walk import WalkSettings, walk
    except ImportError:
        return None
    from ..full import nominal_start

    t0 = time.perf_counter()
    settings = WalkSettings(steps=int(steps))
    result = walk(sol, law, params, ContactSettings(), settings, np.asarray(nominal_start(sol)))
    s = result.summary()
    return {
        "survived": bool(s["survived"]),
        "steps_walked": int(s["steps_walked"]),
        "speed_error": None if s.get("speed_error") is None else float(s["speed_error"]),
        "max_slip_mm": None if s.get("max_slip_mm") is None else float(s["max_slip_mm"]),
        "failure": s.get("failure"),
        "seconds": time.perf_counter() - t0,
    }


def _walks(check: dict | None) -> bool:
    return bool(
        check
        and check["survived"]
        and check["speed_error"] is not None
        and abs(check["speed_error"]) <= MUJOCO_SPEED_TOLERANCE
    )


def _confirm_in_mujoco(order, laws, sol, params, steps, table, log):
    """(the first of `order` that walks, "confirmed") — or (order[0], "none" / "unavailable");
    each walk recorded in `table`."""
    for name in order:
        check = mujoco_check(sol, laws[name], params, steps)
        if check is None:
            return order[0], "unavailable"
        table[name]["mujoco"] = check
        speed = "—" if check["speed_error"] is None else f"{check['speed_error']:+.1%}"
        log(
            f"weights {name} in MuJoCo: {check['steps_walked']}/{steps} steps, speed {speed}"
            + ("" if check["failure"] is None else f" ({check['failure']})")
            + f" ({check['seconds']:.1f} s)"
        )
        if _walks(check):
            return name, "confirmed"
    return order[0], "none"
