"""The switching supervisor as a torque law of the full model: the gait in use is part of the
simulation's state, decided at each impact by :func:`.supervisor.supervise` (or, for a speed
command, :func:`speed_decision`), the torques then those of the chosen gait's law.

The run is :func:`semiquad_jax.full.simulate_full`'s, stage by stage (the same phase step, status
code, impact and relabelling, ``full._run_phase`` and its neighbours), with one more entry in the
scanned carry: the index g of the gait in use.  A phase of gait g uses g's effective constraint
curves (the law's Φ, and in thesis mode the θ at which a swing phase ends); in rigid mode the phase
ends are events of the state alone (θ̇ = 0, the swing foot on the floor), so a switch at an impact
changes only the curves and gains the law tracks from the next phase on.  Decisions:

* at each impact (the end of phases 2 and 4), from the state after the impact and relabelling, in
  the phase that follows (``decide="impact"``, the default), at every phase end
  (``decide="phase"``), or at the closing impact only (``decide="cycle"``: the next phase starts
  a cycle, where the basins were measured);
* at the start (``decide_at_start``), from the initial state: a jolt is seen when it happens.

The basin test sees only the axes a gait's robustness grid measured (θ̇0, usually), so it can hand
a jolted state to a gait whose orbit is far from it in the joints.  :func:`predict_start` decides
by simulation instead (``run_library(decide="predict")``): from the jolted state, each gait's own
closed loop is run for a few cycles (the current gait first), and the robot goes to the gait that
survives them nearest its orbit; the chosen gait then keeps it.

Each gait's law is one branch of a ``lax.switch`` (gaits may differ in degree and in their
controller's samples); with one gait the switch is that gait's law itself, and a library of one
gait reproduces :func:`~semiquad_jax.full.simulate_full` bit for bit (tested).  The curves of all
gaits are stacked at the highest Bezier degree by degree elevation (the same polynomials).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import full
from ..bezier import elevate
from ..gait import LIFT_PHASES
from ..hybrid import Status
from .distance import distances
from .supervisor import basin_errors, inside_basins
from .supervisor import decide as nearest_decision

__all__ = [
    "PhaseStack",
    "SwitchingSolution",
    "stack_phases",
    "speed_decision",
    "simulate_switching",
    "predict_start",
    "predict_schedule",
    "DECIDE_AT",
    "PREDICT_REASONS",
]

# Where decisions are taken, per phase end: the two impacts, every phase end, or the closing
# impact only (the start of phase 1, where the basins were measured: the basin test is exact there).
DECIDE_AT = {
    "impact": (False, True, False, True),
    "phase": (True, True, True, True),
    "cycle": (False, False, False, True),
}


# The look-ahead's reasons (predict_start), after supervisor.REASONS in the run's records.
PREDICT_REASONS = (
    "the current gait survives the look-ahead",
    "the current gait falls in the look-ahead; this gait survives it nearest its orbit",
    "no gait survives the look-ahead: the current gait kept",
)


class PhaseStack(eqx.Module):
    """The effective phase curves and nominal phase starts of G gaits (axis 0 = gait), the curves
    at the highest degree among them: points (G, 4, 4, m+1), theta_a, theta_b, theta_start,
    thetadot_start (G, 4)."""

    points: jax.Array
    theta_a: jax.Array
    theta_b: jax.Array
    theta_start: jax.Array
    thetadot_start: jax.Array


def stack_phases(sols) -> PhaseStack:
    """The :class:`PhaseStack` of reduced solutions `sols` (one per gait, at least one)."""
    sols = list(sols)
    if not sols:
        raise ValueError("`sols` is empty: a switching run needs at least one gait")
    degree = max(int(s.phases.points.shape[-1]) - 1 for s in sols)
    return PhaseStack(
        points=jnp.stack([elevate(s.phases.points, degree) for s in sols]),
        theta_a=jnp.stack([s.phases.theta_a for s in sols]),
        theta_b=jnp.stack([s.phases.theta_b for s in sols]),
        theta_start=jnp.stack([s.phases.theta_start for s in sols]),
        thetadot_start=jnp.stack([s.phases.thetadot_start for s in sols]),
    )


class SwitchingSolution(eqx.Module):
    """A switching run: the run as a :class:`~semiquad_jax.full.FullSolution` and, per phase
    (leading axis 4 × cycles), the gait that drove it and the decision taken at its end.

    Attributes:
        run: the FullSolution (its status, grids, per-phase states).
        gait: the gait index used in each phase.
        decided: whether a decision was taken at the phase's end (an impact, or every phase end
            with ``decide="phase"``; none after a failure).
        choice, reason: the decision (gait index, index into supervisor.REASONS), valid where
            `decided`.
        distance, inside: per decision the distances (G,) to every orbit and the basins holding
            the state.
        start_gait, start_reason, start_distance, start_inside: the decision at the start (the
            given gait and reason -1 without ``decide_at_start``).
    """

    run: full.FullSolution
    gait: jax.Array
    decided: jax.Array
    choice: jax.Array
    reason: jax.Array
    distance: jax.Array
    inside: jax.Array
    start_gait: jax.Array
    start_reason: jax.Array
    start_distance: jax.Array
    start_inside: jax.Array


def speed_decision(d, inside, speeds, command, current, hysteresis=0.2):
    """(gait, reason) for a commanded speed: the gait of speed nearest `command` among those whose
    basin holds the state (reason 5); where none does, :func:`.supervisor.decide`'s nearest orbit
    (reasons 2–4).  Jit-able."""
    gap = jnp.where(inside, jnp.abs(jnp.asarray(speeds) - command), jnp.inf)
    by_speed = jnp.argmin(gap)
    far, far_reason = nearest_decision(d, jnp.zeros_like(inside), current, hysteresis)
    held = jnp.any(inside)
    return jnp.where(held, by_speed, far), jnp.where(held, 5, far_reason)


def _decision(stack, bounds, x, k, current, hysteresis, margin, speeds, command):
    """One decision (choice, reason, d, inside): the nearest rule, or the speed rule when `speeds`
    is given."""
    lower, upper, known = bounds
    _, d = distances(stack, x, k)
    inside = inside_basins(basin_errors(stack, x, k), lower, upper, known, margin)
    if speeds is None:
        choice, reason = nearest_decision(d, inside, current, hysteresis)
    else:
        choice, reason = speed_decision(d, inside, speeds, command, current, hysteresis)
    return choice, reason, d, inside


def simulate_switching(
    sols,
    laws,
    stack,
    x0,
    start: int = 0,
    basins=None,
    params=None,
    config=None,
    cycles: int = 1,
    saturate: bool = True,
    floor=None,
    lift_off_contact: bool = True,
    hysteresis: float = 0.2,
    margin: float = 0.0,
    decide: str = "impact",
    decide_at_start: bool = True,
    speeds=None,
    commands=None,
) -> SwitchingSolution:
    """Simulate the full model for `cycles` cycles from `x0` under a library of gaits.

    Arguments:
        sols: the gaits' nominal reduced solutions (their curves and phase starts), G of them.
        laws: one torque law per gait, in the same order (e.g. a controller's ``make_law``).
        stack: the :class:`~.distance.OrbitStack` of the same gaits, in the same order (their
            distance tables and weights: ``Library.stack``).
        x0: the initial full state (10,).
        start: the index of the gait in use at the start.
        basins: (lower (G, 9), upper (G, 9), known (G,)) of :func:`.supervisor.basin_bounds`
            (default: no basin known, every decision by distance).
        params, config, cycles, saturate, floor, lift_off_contact: as
            :func:`~semiquad_jax.full.simulate_full`.
        hysteresis, margin: of :func:`.supervisor.decide` and :func:`.supervisor.inside_basins`.
        decide: "impact" (decisions at the two impacts of a cycle), "phase" (at every phase end) or
            "cycle" (at the closing impact only, where the next phase starts the cycle at which the
            basins were measured).
        decide_at_start: also decide from `x0` before the first phase.
        speeds, commands: for a speed command, each gait's speed (G,) and the commanded speed per
            cycle (cycles,); the decision is then :func:`speed_decision` for the command of the
            cycle that the next phase belongs to.

    Raises:
        ValueError: mismatched counts, a bad `start`, `decide`, `cycles`, `floor`, hysteresis or
            margin, `speeds` without `commands` or of the wrong shapes.
    """
    sols, laws = list(sols), tuple(laws)
    count = len(sols)
    if count == 0 or len(laws) != count or len(stack) != count:
        raise ValueError(
            f"`sols`, `laws` and `stack` must hold the same gaits (at least one), got {count}, "
            f"{len(laws)}, {len(stack)}"
        )
    if not 0 <= int(start) < count:
        raise ValueError(f"`start` must be a gait index in 0..{count - 1}, got {start}")
    if decide not in DECIDE_AT:
        raise ValueError(f"`decide` must be one of {', '.join(DECIDE_AT)}, got {decide!r}")
    if not 0.0 <= float(hysteresis) < 1.0:
        raise ValueError(f"`hysteresis` must be in [0, 1), got {hysteresis}")
    if not 0.0 <= float(margin) < 1.0:
        raise ValueError(f"`margin` must be in [0, 1), got {margin}")
    if (speeds is None) != (commands is None):
        raise ValueError("`speeds` and `commands` go together (a speed command needs both)")
    if int(cycles) < 1:
        raise ValueError(f"`cycles` must be >= 1, got {cycles}")
    if speeds is not None:
        speeds = jnp.asarray(speeds, dtype=float)
        commands = jnp.asarray(commands, dtype=float)
        if speeds.shape != (count,) or commands.shape != (int(cycles),):
            raise ValueError(
                f"`speeds` must have shape ({count},) and `commands` ({int(cycles)},), got "
                f"{speeds.shape} and {commands.shape}"
            )
    params, config, floor = full._run_settings(params, config, cycles, floor)
    if basins is None:
        basins = (np.zeros((count, 9)), np.zeros((count, 9)), np.zeros(count, dtype=bool))
    lower, upper, known = (jnp.asarray(b) for b in basins)
    if lower.shape != (count, 9) or upper.shape != (count, 9) or known.shape != (count,):
        raise ValueError(f"`basins` must be (lower ({count}, 9), upper ({count}, 9), known ({count},))")
    return _simulate_switching(
        stack_phases(sols),
        laws,
        stack,
        (lower, upper, known.astype(bool)),
        jnp.asarray(x0, dtype=float),
        jnp.asarray(int(start)),
        *(params, config, int(cycles), bool(saturate), floor, bool(lift_off_contact)),
        float(hysteresis),
        float(margin),
        DECIDE_AT[decide],
        bool(decide_at_start),
        speeds,
        commands,
    )


@eqx.filter_jit
def _simulate_switching(
    ph, laws, stack, bounds, x0, start, params, config, cycles, saturate, floor, contact,
    hysteresis, margin, decide_at, at_start, speeds, commands,
):  # fmt: skip
    torques = [full._saturated_torque(law, params, saturate) for law in laws]
    track = any(full.uses_nominal_state(law) for law in laws)
    count = len(laws)

    def command(cycle):
        return None if commands is None else commands[jnp.minimum(cycle, cycles - 1)]

    def curve_of(g, k):
        return full._phase_curve(ph.points[g], ph.theta_a[g], ph.theta_b[g], k)

    if at_start:
        g0, r0, d0, in0 = _decision(stack, bounds, x0, 0, start, hysteresis, margin, speeds, command(0))
    else:
        g0, r0, d0, in0 = start, jnp.asarray(-1), jnp.full(count, jnp.nan), jnp.zeros(count, bool)

    def step(carry, i):
        x, failed, g = carry
        k = i % 4
        lift_k = jnp.array(LIFT_PHASES)[k]
        curve = curve_of(g, k)
        x, impulse = full._hold_lifting_foot(params, x, k, failed, contact)

        def torque(k, curve, t, x, z):
            return jax.lax.switch(g, torques, k, curve, t, x, z)

        z0 = jnp.stack([ph.theta_start[g, k], ph.thetadot_start[g, k]])
        x_end, t_end, code, t_grid, x_grid, u_grid = full._run_phase(
            params, config, torque, track, k, curve, ph.theta_b[g, k], z0, x, floor[i // 4, k], failed
        )
        kn = (k + 1) % 4
        x_next = jnp.where(lift_k, x_end, full._impact_relabel(params, config, x_end, k, curve_of(g, kn)))
        failed_now = failed | (code != Status.OK) | ~jnp.all(jnp.isfinite(x_next))
        choice, reason, d, inside = _decision(
            stack, bounds, jnp.where(failed_now, x0, x_next), kn, g, hysteresis, margin, speeds,
            command((i + 1) // 4),
        )  # fmt: skip
        decided = jnp.array(decide_at)[k] & ~failed_now
        g_next = jnp.where(decided, choice, g)
        if config.impact != "rigid":  # the joint rates onto the chosen gait's next constraint
            x_next = jnp.where(lift_k, x_next, full._onto_constraint(x_next, curve_of(g_next, kn)))
        x_next = jnp.where(failed_now, x0, x_next)
        log = full._phase_log(t_end, x, x_end, code, t_grid, x_grid, u_grid, impulse)
        log.update(gait=g, decided=decided, choice=choice, reason=reason, distance=d, inside=inside)
        return (x_next, failed_now, g_next), log

    carry0 = (x0, jnp.array(False), jnp.asarray(g0))
    (x_final, _, _), log = jax.lax.scan(step, carry0, jnp.arange(4 * cycles))
    return SwitchingSolution(
        run=full._full_solution(log, x_final, cycles),
        gait=log["gait"],
        decided=log["decided"],
        choice=log["choice"],
        reason=log["reason"],
        distance=log["distance"],
        inside=log["inside"],
        start_gait=jnp.asarray(g0),
        start_reason=jnp.asarray(r0),
        start_distance=jnp.asarray(d0),
        start_inside=jnp.asarray(in0),
    )


# ----------------------------------------------------------------------------- a library's run
def parse_speed_schedule(text: str, cycles: int, speed_range=None) -> np.ndarray:
    """The commanded speed per cycle (cycles,) of ``"0:V1,5:V2,…"``: from cycle C on, speed V
    [m/s], until the next pair; the first pair must be cycle 0, the cycles increasing.

    Raises:
        ValueError: naming --speed-schedule, on a malformed pair, a first cycle other than 0,
            cycles not increasing or not below `cycles`, a non-finite speed, or one outside
            `speed_range` (lo, hi) — the library's slowest and fastest gaits.
    """
    pairs = []
    for item in str(text).split(","):
        cyc, sep, speed = item.strip().partition(":")
        try:
            if not sep:
                raise ValueError
            pairs.append((int(cyc), float(speed)))
        except ValueError:
            raise ValueError(
                f"--speed-schedule: {item.strip()!r} is not CYCLE:SPEED (e.g. 0:0.05,5:0.08)"
            ) from None
    if not pairs or pairs[0][0] != 0:
        raise ValueError("--speed-schedule: the first pair must be for cycle 0")
    cycs = [c for c, _ in pairs]
    if any(b <= a for a, b in zip(cycs, cycs[1:], strict=False)) or cycs[-1] >= cycles:
        raise ValueError(
            f"--speed-schedule: the cycles must increase and be below --cycles {cycles}, got {cycs}"
        )
    for _, v in pairs:
        if not np.isfinite(v):
            raise ValueError(f"--speed-schedule: speed {v} is not finite")
        if speed_range is not None and not speed_range[0] - 1e-12 <= v <= speed_range[1] + 1e-12:
            raise ValueError(
                f"--speed-schedule: speed {v:g} m/s is outside the library's range "
                f"{speed_range[0]:.4g} … {speed_range[1]:.4g} m/s"
            )
    out = np.empty(cycles)
    for (c, v), nxt in zip(pairs, [*cycs[1:], cycles], strict=True):
        out[c:nxt] = v
    return out


def _holding(count: int):
    """Basin bounds under which every gait's basin holds every state: the current gait is kept
    at every decision (a run of one gait inside a library's compiled switching run)."""
    return (np.full((count, 9), -np.inf), np.full((count, 9), np.inf), np.ones(count, dtype=bool))


def run_settings(runner):
    """(params, config) of a library's closed loops: the default robot, the library's impact mode
    and the robustness grid's samples a phase (``closedloop --library`` and its look-ahead,
    ``mujoco --library``'s look-ahead)."""
    from ..control.cli import ROBUSTNESS_GRID_SAMPLES
    from ..hybrid import SimConfig
    from ..params import RobotParams

    return RobotParams(), SimConfig.for_impact(runner["impact"], grid=ROBUSTNESS_GRID_SAMPLES)


def _held_run(runner, x0, g: int, cycles: int, params, config, floor=None, lift_off_contact: bool = True):
    """Gait g's closed loop alone from `x0` inside the library's compiled switching run (every gait
    held, :func:`_holding`; no decision from the start): the runs of the look-ahead."""
    return simulate_switching(
        runner["sols"], runner["laws"], runner["stack"], x0, g, _holding(len(runner["ids"])), params,
        config, int(cycles), True, floor, lift_off_contact, 0.2, 0.0, "cycle", False,
    )  # fmt: skip


def _step_length(params, x_end, c: int) -> float:
    """The advance of cycle c of a run: the swing foot's x at its two impacts (ends of phases 2, 4)."""
    from .. import model

    return sum(float(model.swing_foot(params, jnp.asarray(x_end[4 * c + j, :5]))[0]) for j in (1, 3))


def _error_after_impact(params, config, model, x_pre) -> float:
    """‖x⊥‖ against the orbit of `model`'s gait of the state after the closing impact from the
    pre-impact state `x_pre` (the end of phase 4)."""
    from ..control.closed_loop import transverse_error
    from ..control.transverse import switch_map

    x_after = switch_map(params, config, 3, model.curve(0), jnp.asarray(x_pre))
    return float(np.linalg.norm(transverse_error(model, x_after)))


def predict_start(runner, x0, current: int, horizon: int = 3, params=None, config=None,
                  lift_off_contact: bool = True, log=None) -> tuple[int, str, list[dict]]:  # fmt: skip
    """The look-ahead decision at a start state: each gait's closed loop alone from `x0`.

    The current gait's closed loop is run for `horizon` cycles from `x0` (the full model, the
    library's compiled switching run with every gait held); if it survives them (the verdict of
    control.closed_loop.verdict) it is kept.  Otherwise every other gait's is run the same way, and
    the robot goes to the survivor whose state after the last of those cycles is nearest its own
    orbit (‖x⊥‖); where none survives, the current gait is kept.  The floor is taken as flat: the
    look-ahead knows the state, not the ground ahead.

    Arguments:
        runner: a :func:`library_runner` result.
        x0: the full state (10,) at the start of phase 1.
        current: the index of the gait in use.
        horizon: cycles each candidate is run, ≥ 1.
        params, config, lift_off_contact: of :func:`simulate_switching`.
        log: a function of one line per candidate (default silent).

    Returns:
        (the chosen gait's index, the reason (:data:`PREDICT_REASONS`), one record per gait run:
        ``id``, ``survived``, ``status``, ``failed_phase``, ``transverse_error`` (after the
        horizon, survivors only), ``seconds``).
    """
    import time

    from ..control.closed_loop import VERDICTS, verdict

    if int(horizon) < 1:
        raise ValueError(f"the look-ahead's `horizon` must be >= 1 cycle, got {horizon}")
    ids, count = runner["ids"], len(runner["ids"])
    params, config, _ = full._run_settings(params, config, int(horizon), None)
    records = []

    def run(g):
        t0 = time.perf_counter()
        sw = _held_run(runner, x0, g, horizon, params, config, None, lift_off_contact)
        code, phase = (int(v) for v in verdict(params, config, sw.run))
        rec = {"id": ids[g], "survived": code == 0, "status": VERDICTS[code], "failed_phase": phase or None}
        x_pre = np.asarray(sw.run.x_end)[4 * int(horizon) - 1]
        rec["transverse_error"] = (
            _error_after_impact(params, config, runner["models"][g], x_pre) if code == 0 else None
        )
        rec["seconds"] = time.perf_counter() - t0
        records.append(rec)
        if log is not None:
            log(f"  look-ahead {ids[g]}: {'survives' if rec['survived'] else rec['status']}")
        return rec

    if run(current)["survived"]:
        return current, PREDICT_REASONS[0], records
    for g in range(count):
        if g != current:
            run(g)
    survivors = [
        (r["transverse_error"], ids.index(r["id"]))
        for r in records
        if r["survived"] and np.isfinite(r["transverse_error"])
    ]
    if not survivors:
        return current, PREDICT_REASONS[2], records
    return min(survivors)[1], PREDICT_REASONS[1], records


def predict_schedule(runner, x0, start: int, commands, horizon: int = 2, params=None, config=None,
                     floor=None, lift_off_contact: bool = True) -> dict:  # fmt: skip
    """A speed command by look-ahead: the run split at each cycle's start, where the gait for the
    cycle is decided, the gaits tried in the order of their speed's distance to the cycle's
    command (the current gait first among equals): the first whose closed loop survives `horizon`
    cycles from the state (:func:`predict_start`'s runs) walks the cycle; where none survives, the
    current gait does.  The floor of `floor` (rows per cycle) is walked, not foreseen.

    Returns ``run_library``'s keys for a run (``survived``, ``status``, ``failed_phase``,
    ``cycles_completed``, ``gaits_used``, ``switches`` (phase 4c, from, to, reason),
    ``per_cycle`` with ``commanded_speed`` and ``lookahead`` (the gaits tried, their verdicts),
    ``final_transverse_error``, ``max_abs_torque``, ``contacts``: the counts of every cycle's).
    """
    import time

    from ..control.closed_loop import VERDICTS, verdict

    ids, count, speeds = runner["ids"], len(runner["ids"]), np.asarray(runner["speeds"], dtype=float)
    commands = np.asarray(commands, dtype=float)
    cycles = len(commands)
    params, config, floor = full._run_settings(params, config, cycles, floor)
    x, g = jnp.asarray(x0, dtype=float), int(start)
    per_cycle, switches, gaits_used, torque, contacts = [], [], [], 0.0, 0
    status, failed_phase, t0 = "survived", None, time.perf_counter()

    def run(gait, x_start, n, rows):
        return _held_run(runner, x_start, gait, n, params, config, rows, lift_off_contact)

    def onto(gait, x_start):  # thesis mode: the joint rates on the gait's own phase-1 constraint
        if config.impact == "rigid" or gait == g:
            return x_start
        return full._onto_constraint(x_start, runner["sols"][gait].phases.curve(0))

    for c in range(cycles):
        order = sorted(range(count), key=lambda j: (abs(speeds[j] - commands[c]), j != g))
        tried, chosen = [], g
        for cand in order:
            ahead = run(cand, onto(cand, x), int(horizon), None)
            code = int(verdict(params, config, ahead.run)[0])
            tried.append({"id": ids[cand], "survived": code == 0, "status": VERDICTS[code]})
            if code == 0:
                chosen = cand
                break
        if chosen != g:
            switches.append({"phase": 4 * c, "from": ids[g], "to": ids[chosen],
                             "reason": "commanded speed: the nearest gait that survives the look-ahead"})  # fmt: skip
        x = onto(chosen, x)
        g = chosen
        sw = run(g, x, 1, floor[c : c + 1])
        res = sw.run
        code, phase = (int(v) for v in verdict(params, config, res))
        gaits_used.append([ids[g]])
        torque = max(torque, float(res.max_abs_torque))
        contacts += int(full.contact_report(res)["count"])
        if code != 0:
            status, failed_phase = VERDICTS[code], 4 * c + phase
            break
        x_end = np.asarray(res.x_end)
        step = _step_length(params, x_end, 0)
        t_cycle = float(np.asarray(res.duration).sum())
        err = _error_after_impact(params, config, runner["models"][g], x_end[3])
        per_cycle.append({
            "cycle": c + 1, "gaits": [ids[g]] * 4, "step_length": step, "duration": t_cycle,
            "speed": step / t_cycle, "next_gait": ids[g], "commanded_speed": float(commands[c]),
            "transverse_error": err, "lookahead": tried,
        })  # fmt: skip
        x = jnp.asarray(res.x_final)
    survived = status == "survived"
    return {
        "library_size": count,
        "ids": ids,
        "impact": runner["impact"],
        "start": ids[int(start)],
        "start_decision": None,
        "cycles": cycles,
        "decide": "predict",
        "horizon": int(horizon),
        "survived": survived,
        "status": status,
        "failed_phase": failed_phase,
        "cycles_completed": len(per_cycle),
        "gaits_used": gaits_used,
        "switches": switches,
        "per_cycle": per_cycle,
        "final_transverse_error": per_cycle[-1]["transverse_error"] if survived and per_cycle else None,
        "max_abs_torque": torque,
        "lift_off_contact": bool(lift_off_contact),
        "contacts": {"count": contacts},
        "seconds": time.perf_counter() - t0,
    }


def library_runner(lib, ids=None, law: str = "default", contact_aware=None, weights=None, unmeasured=np.inf):
    """What a switching run of library `lib` needs, read once: ``{"ids", "entries", "sols",
    "laws", "models", "stack", "basins", "speeds", "impact"}`` — the usable entries (or `ids`),
    their orbits at the controllers' θ̇0, laws (the controller's `law`, by default its default
    law, :func:`~semiquad_jax.control.controller.make_law`), transverse models, the distance
    stack (weights: each controller's Q unless `weights`) and the basin bounds (the axes a gait's
    robustness grid did not measure bounded by ±`unmeasured`, :func:`.supervisor.basin_bounds`).

    Raises:
        LibraryError: no usable gait, an entry of `ids` broken or absent, a gait whose cycle fails,
            a law the controller lacks.
    """
    from ..control.controller import ControllerError, make_law
    from ..hybrid import SimConfig, simulate_reduced
    from .store import LibraryError
    from .supervisor import basin_bounds

    stack = lib.stack(ids, weights=weights)
    entries = [lib[i] for i in stack.ids]
    sols, laws, models = [], [], []
    for e in entries:
        data, tm, gains = e.controller
        sol = simulate_reduced(e.gait, config=SimConfig.for_impact(lib.impact, grid=0))
        if int(sol.status) != 0:
            raise LibraryError(f"library entry {e.id!r}: its cycle at θ̇0 {e.record['thetadot0']:.6g} fails")
        try:
            laws.append(make_law(law, tm, gains, data, contact_aware))
        except ControllerError as err:
            raise LibraryError(f"library entry {e.id!r}: {err}") from None
        sols.append(sol)
        models.append(tm)
    return {
        "ids": list(stack.ids),
        "entries": entries,
        "sols": sols,
        "laws": laws,
        "models": models,
        "stack": stack,
        "basins": basin_bounds([e.record.get("basin") for e in entries], unmeasured),
        "speeds": np.array([float(e.record["speed"]) for e in entries]),
        "impact": lib.impact,
    }


def run_library(
    lib,
    start=None,
    errors=None,
    floor_dh=None,
    cycles: int = 10,
    speed_schedule=None,
    runner=None,
    hysteresis: float = 0.2,
    margin: float = 0.0,
    decide: str = "impact",
    decide_at_start: bool = True,
    lift_off_contact: bool = True,
    lookahead: int = 3,
    **runner_kw,
) -> dict:
    """A switching closed loop of a library (``semiquad closedloop --library``), JSON-able.

    Arguments:
        lib: a :class:`~.store.Library` (or its directory).
        start: the id of the gait in use at the start, whose nominal start the `errors` perturb
            (default the first usable entry).
        errors: {name: value} added to that start (names of full.ERROR_NAMES).
        floor_dh: a floor bump [m] at the first landing (:func:`~semiquad_jax.full.bump_floor`).
        cycles: cycles to run.
        speed_schedule: ``"0:V1,5:V2,…"`` or a per-cycle array: the supervisor picks the gait
            nearest the commanded speed among those whose basin holds the state.
        runner: a :func:`library_runner` result to reuse (else built with `runner_kw`).
        hysteresis, margin, decide, decide_at_start, lift_off_contact: of
            :func:`simulate_switching`; or `decide` "predict": the start decision is
            :func:`predict_start`'s (each gait's closed loop run `lookahead` cycles from the start
            state), and the chosen gait keeps the robot for the run; with a `speed_schedule`,
            :func:`predict_schedule`.

    Returns:
        ``library_size``, ``ids``, ``start``, ``survived``, ``status`` (a verdict of
        control.closed_loop.VERDICTS) and ``failed_phase``, ``cycles_completed``,
        ``gaits_used`` (per cycle, the gaits of its phases), ``switches`` (phase, from, to,
        reason), ``per_cycle`` (gait, speed, duration, transverse error, commanded speed),
        ``final_transverse_error``, ``max_abs_torque``, ``contacts``.
    """
    from ..control.closed_loop import VERDICTS, verdict
    from .store import LibraryError, load_library
    from .supervisor import REASONS

    if not hasattr(lib, "stack"):
        lib = load_library(lib)
    r = library_runner(lib, **runner_kw) if runner is None else runner
    ids = r["ids"]
    if start is None:
        g0 = 0
    elif start in ids:
        g0 = ids.index(start)
    else:
        raise LibraryError(
            f"--start {start!r}: no usable gait of that id in {lib.root}; ids: {', '.join(ids)}"
        )
    if int(cycles) < 1:
        raise LibraryError(f"--cycles must be >= 1, got {cycles}")
    if decide == "predict" and int(lookahead) < 1:
        raise LibraryError(f"--lookahead-cycles must be >= 1, got {lookahead}")
    commands = None
    if speed_schedule is not None:
        speed_range = (float(r["speeds"].min()), float(r["speeds"].max()))
        if isinstance(speed_schedule, str):
            try:
                commands = parse_speed_schedule(speed_schedule, int(cycles), speed_range)
            except ValueError as err:
                raise LibraryError(str(err)) from None
        else:
            commands = np.asarray(speed_schedule, dtype=float)
            if commands.shape != (int(cycles),):
                raise LibraryError(
                    f"a speed schedule needs one speed a cycle ({int(cycles)}), got shape {commands.shape}"
                )
    params, config = run_settings(r)
    x0 = full.perturb_state(full.nominal_start(r["sols"][g0]), errors or {})
    floor = None if floor_dh is None else full.bump_floor(float(floor_dh), int(cycles))
    predicted = None
    if decide == "predict" and commands is not None:
        out = predict_schedule(r, x0, g0, commands, int(lookahead), params, config, floor, lift_off_contact)
        out.update(library=str(lib.root), errors=dict(errors or {}), floor=floor_dh, hysteresis=hysteresis,
                   margin=margin)  # fmt: skip
        return out
    if decide == "predict":
        g_pick, why, looked = predict_start(r, x0, g0, int(lookahead), params, config, lift_off_contact)
        predicted = {"gait": ids[g_pick], "reason": why, "horizon": int(lookahead), "lookahead": looked}
        sw = _held_run(r, x0, g_pick, cycles, params, config, floor, lift_off_contact)
    else:
        sw = simulate_switching(
            r["sols"], r["laws"], r["stack"], x0, g0, r["basins"], params, config, int(cycles), True,
            floor, lift_off_contact, hysteresis, margin, decide, decide_at_start,
            None if commands is None else r["speeds"], commands,
        )  # fmt: skip
    res = sw.run
    code, phase = (int(v) for v in verdict(params, config, res))
    survived = code == 0
    completed = int(res.cycles_completed) if survived else (phase - 1) // 4
    gait = np.asarray(sw.gait)
    decided, choice, reason = np.asarray(sw.decided), np.asarray(sw.choice), np.asarray(sw.reason)
    phases_run = 4 * int(cycles) if survived else phase
    switches = []
    if int(sw.start_gait) != g0:
        switches.append(
            {
                "phase": 0,
                "from": ids[g0],
                "to": ids[int(sw.start_gait)],
                "reason": predicted["reason"] if predicted else REASONS[int(sw.start_reason)],
            }
        )
    for i in range(phases_run):
        if decided[i] and choice[i] != gait[i]:
            switches.append(
                {"phase": i + 1, "from": ids[gait[i]], "to": ids[choice[i]], "reason": REASONS[reason[i]]}
            )
    x_end = np.asarray(res.x_end)
    dur = np.asarray(res.duration)

    per_cycle = []
    for c in range(completed):
        step = _step_length(params, x_end, c)
        t_cycle = float(dur[4 * c : 4 * c + 4].sum())
        g_next = int(choice[4 * c + 3]) if decided[4 * c + 3] else int(gait[4 * c + 3])
        err = _error_after_impact(params, config, r["models"][g_next], x_end[4 * c + 3])
        row = {
            "cycle": c + 1,
            "gaits": [ids[g] for g in gait[4 * c : 4 * c + 4]],
            "step_length": step,
            "duration": t_cycle,
            "speed": step / t_cycle,
            "next_gait": ids[g_next],
            "transverse_error": err,
            "distance": float(np.asarray(sw.distance)[4 * c + 3, g_next]),
        }
        if commands is not None:
            row["commanded_speed"] = float(commands[c])
        per_cycle.append(row)
    return {
        "library": str(lib.root),
        "library_size": len(ids),
        "ids": ids,
        "impact": r["impact"],
        "start": ids[g0],
        "start_decision": predicted
        if predicted is not None or not decide_at_start
        else {
            "gait": ids[int(sw.start_gait)],
            "reason": REASONS[int(sw.start_reason)],
            "distances": dict(zip(ids, np.asarray(sw.start_distance).tolist(), strict=True)),
            "inside": [ids[g] for g in np.flatnonzero(np.asarray(sw.start_inside))],
        },  # fmt: skip
        "errors": dict(errors or {}),
        "floor": floor_dh,
        "cycles": int(cycles),
        "decide": decide,
        "hysteresis": hysteresis,
        "margin": margin,
        "survived": survived,
        "status": VERDICTS[code],
        "failed_phase": phase or None,
        "cycles_completed": completed,
        "gaits_used": [
            sorted({ids[g] for g in gait[4 * c : 4 * c + 4]}, key=ids.index)
            for c in range(int(cycles))
            if 4 * c < phases_run
        ],
        "switches": switches,
        "per_cycle": per_cycle,
        "final_transverse_error": per_cycle[-1]["transverse_error"] if survived and per_cycle else None,
        "max_abs_torque": float(res.max_abs_torque),
        "lift_off_contact": bool(lift_off_contact),
        "contacts": full.contact_report(res),
    }
