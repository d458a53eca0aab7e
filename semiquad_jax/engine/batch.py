"""Many MuJoCo walks of one gait under one law, in worker processes (``semiquad robustness --mujoco``).

Each worker prepares the gait's nominal cycle and the law once (:func:`.run.prepare_walk`) and
walks the cases it is given; the results come back in the order of the cases, with a line of
progress on stderr as each walk ends.  A walk that raises reports the error as its result and
the other walks go on; a worker that dies reports each of its unfinished cases.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

from ..full import ERROR_NAMES
from .run import prepare_walk, walk_prepared
from .walk import WalkSettings

__all__ = ["walk_batch", "walk_grid", "check_case", "FLOOR_KEY"]

FLOOR_KEY = "floor"  # the key of a case's floor step height [m]
_PREPARED = None  # a worker's PreparedWalk


def check_case(case) -> tuple[dict, float | None]:
    """(errors, floor) of one case: a dict of initial errors NAME=VALUE (names of
    full.ERROR_NAMES) and an optional ``"floor"`` step height [m], |floor| < 0.1.

    Raises:
        ValueError: a key that is neither, or a value that is not a finite number.
    """
    if not isinstance(case, dict):
        raise ValueError(f"a case must be a dict of NAME: VALUE, got {type(case).__name__}")
    errors, floor = {}, None
    for name, value in case.items():
        if name != FLOOR_KEY and name not in ERROR_NAMES:
            raise ValueError(
                f"case key {name!r} is not allowed; allowed: {', '.join(ERROR_NAMES)}, {FLOOR_KEY}"
            )
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"case {name}={value!r}: the value must be a number") from None
        if not math.isfinite(v):
            raise ValueError(f"case {name}={value!r}: the value must be finite")
        if name == FLOOR_KEY:
            if not abs(v) < 0.1:
                raise ValueError(f"case floor={v:g}: the floor step must be below 0.1 m in magnitude")
            floor = v
        else:
            errors[name] = v
    return errors, floor


def _prepare(gait, controller, law, impact, mu, settings, contact, support, contact_aware=None):
    from ..control.controller import load_controller

    loaded = load_controller(controller) if isinstance(controller, str | Path) else controller
    return prepare_walk(
        gait, law, loaded, impact, mu, settings, contact, support=support, contact_aware=contact_aware
    )


def _init_batch_worker(prep_args: tuple, cache: str | None, parent: int) -> None:
    global _PREPARED
    from ..design.parallel import init_process as _init_process

    _init_process(cache, parent)
    _PREPARED = _prepare(*prep_args)


def _walk_case(index: int, case: dict) -> tuple[int, dict]:
    """(index, the result record of one case) with this process's PreparedWalk; never raises."""
    t0 = time.perf_counter()
    errors, floor = check_case(case)
    try:
        _, summary = walk_prepared(_PREPARED, errors, floor)
        return index, {"case": dict(case), "error": None, **_light(summary)}
    except Exception as err:  # a failing walk reports why and blocks no other
        return index, _error_record(case, err, "the walk raised", time.perf_counter() - t0)


def _error_record(case: dict, err: BaseException, what: str, wall: float = 0.0) -> dict:
    why = f"{type(err).__name__}: {err}"
    return {
        "case": dict(case),
        "error": why,
        "survived": False,
        "steps_walked": 0,
        "failure": f"{what} {why}",
        "wall_time_s": wall,
    }


def _light(summary: dict) -> dict:
    """A walk's summary without its per-stance and per-impact lists (the per-step records stay)."""
    return {k: v for k, v in summary.items() if k not in ("stances", "impacts")}


def walk_gait_file(job: tuple) -> dict:
    """One walk of a gait file under its controller's default law from the nominal start, for a
    worker process (a pool's function must be importable): job = (gait file, controller
    directory, steps).  Returns the walk's summary without its per-stance, per-impact and
    per-step lists, or ``{"error", "survived": False, "steps_walked": 0}`` where it cannot start."""
    from ..control.controller import load_controller
    from ..gait import load_gait
    from .run import mujoco_walk

    gait_path, controller, steps = job
    try:
        loaded = load_controller(controller)
        _, s = mujoco_walk(load_gait(gait_path), "default", loaded, settings=WalkSettings(steps=int(steps)))
    except Exception as err:  # noqa: BLE001 - a walk that cannot start is a row of a table
        return {"error": f"{type(err).__name__}: {err}", "survived": False, "steps_walked": 0}
    return {k: v for k, v in s.items() if k not in ("stances", "impacts", "steps")}


def _progress(done: int, total: int, rec: dict, stream) -> None:
    case = ", ".join(f"{k}={v:+g}" for k, v in rec["case"].items()) or "nominal"
    what = (
        f"walked {rec['steps_walked']}/{rec.get('steps_requested', '?')}"
        + ("" if rec.get("failure") is None else f" ({rec['failure']})")
        if rec["error"] is None
        else f"error: {rec['error']}"
    )
    print(
        f"mujoco [{done}/{total}] {case}: {what}, {rec.get('wall_time_s', 0.0):.1f} s",
        file=stream,
        flush=True,
    )


def walk_batch(
    gait,
    controller,
    cases,
    steps: int = 20,
    workers: int = 2,
    law: str = "sdp",
    impact: str = "rigid",
    mu: float | None = None,
    settings: WalkSettings | None = None,
    contact=None,
    support: str = "same",
    progress=True,
    contact_aware: bool | None = None,
) -> list[dict]:
    """Walk `gait` in MuJoCo once per case, `workers` walks at a time, results in the order of
    `cases`.

    Arguments:
        gait: the gait (a :class:`semiquad_jax.gait.Gait`).
        controller: a controller directory or controller.json (``semiquad control --out``), its
            loaded form (``control.controller.load_controller``), or None for the laws "pd" and
            "open"; its θ̇0 and impact mode are used, as in ``semiquad closedloop``.
        cases: dicts of initial errors NAME: VALUE (names of ``full.ERROR_NAMES``: the nominal
            start with those coordinates moved, the meaning of ``closedloop --error``) and an
            optional ``"floor"``: the height [m] of a floor patch under the first front-foot
            landing (the floor step of ``full.bump_floor``); ``{}`` is the nominal walk.
        steps: gait cycles per walk (``settings.steps`` when `settings` is given).
        workers: processes; 1 walks them here, one after another.
        law, impact, mu, contact, support, contact_aware: as :func:`.run.mujoco_walk`.
        settings: the walks' settings (default ``WalkSettings(steps=steps)``).
        progress: one line per finished walk on stderr (True), on this stream, or none (False
            or None).

    Returns:
        One record per case: ``case``, ``error`` (None, or why the walk raised: then
        ``survived`` is False and ``failure`` says so) and the walk's summary
        (:func:`.run.mujoco_walk`: ``survived``, ``steps_walked``, ``failure``, ``failed_phase``,
        speed, slip, step-length error, the per-step records, wall time…) without its per-stance
        and per-impact lists.

    Raises:
        ValueError: a malformed case (:func:`check_case`), `workers` < 1, or what preparing the
            gait and the law raises (an unknown law, a gain law without a controller, a gait that
            does not match the controller); all before any walk starts.
    """
    from ..design.parallel import run_in_pool as _run_in_pool
    from ..design.parallel import worker_count

    cases = [dict(c) if isinstance(c, dict) else c for c in cases]
    for case in cases:
        check_case(case)
    workers = worker_count(workers)
    settings = WalkSettings(steps=steps) if settings is None else settings
    if isinstance(controller, Path):
        controller = str(controller)
    prep_args = (gait, controller, law, impact, mu, settings, contact, support, contact_aware)
    prepared = _prepare(*prep_args)  # errors of the gait and the law here, once, before any walk
    out: list = [None] * len(cases)
    done = 0
    stream = sys.stderr if progress is True else (progress or None)

    def keep(j: int, pair: tuple[int, dict]) -> None:
        nonlocal done
        index, rec = pair
        out[index] = rec
        done += 1
        if stream is not None:
            _progress(done, len(cases), rec, stream)

    global _PREPARED
    if workers == 1 or len(cases) <= 1:
        saved, _PREPARED = _PREPARED, prepared
        try:
            for i, case in enumerate(cases):
                keep(i, _walk_case(i, case))
        finally:
            _PREPARED = saved
        return out
    jobs = [(_walk_case, (i, case)) for i, case in enumerate(cases)]
    try:
        _run_in_pool(min(workers, len(cases)), _init_batch_worker, (prep_args,), jobs, keep)
    except Exception as err:  # a worker died: every case left unfinished says so
        for i, case in enumerate(cases):
            if out[i] is None:
                out[i] = _error_record(case, err, "the worker process ended:")
    return out


def walk_grid(
    gait,
    controller,
    result: dict,
    steps: int = 20,
    workers: int = 2,
    law: str = "default",
    contact_aware: bool | None = None,
    max_points: int | None = None,
    progress=True,
) -> dict:
    """Walk the points of a robustness grid in MuJoCo and hold the two models' verdicts together.

    Arguments:
        gait, controller: as :func:`walk_batch` (the controller of the robustness run).
        result: what :func:`semiquad_jax.control.robustness.measure` returned for that gait and
            controller (its ``points``: the grid's coordinates, the error axes and ``floor``).
        steps, workers, law, contact_aware, progress: as :func:`walk_batch`.
        max_points: walk at most this many points, spread evenly over the grid (every k-th point;
            default all).

    Returns:
        ``steps``, ``law``, ``points`` (per walked point: its index in ``result["points"]``, the
        case, the full model's ``survived`` and ``verdict``, MuJoCo's ``survived``,
        ``steps_walked``, ``failure``, ``speed_error``, ``max_slip_mm``), ``agreement`` (the
        fraction of walked points with the same survive / fall), ``disagreements`` (those points)
        and ``wall_time_s``.

    Raises:
        ValueError: `max_points` < 1, or what :func:`walk_batch` raises.
    """
    points = result["points"]
    if max_points is not None and int(max_points) < 1:
        raise ValueError(f"`max_points` must be >= 1, got {max_points}")
    index = list(range(len(points)))
    if max_points is not None and int(max_points) < len(points):
        stride = len(points) / int(max_points)
        index = sorted(
            {min(len(points) - 1, int(round(i * stride + stride / 2 - 0.5))) for i in range(int(max_points))}
        )
    axes = [a for a in result["axes"]]
    cases = [{a: points[i][a] for a in axes if not (a == FLOOR_KEY and points[i][a] == 0.0)} for i in index]
    t0 = time.perf_counter()
    walks = walk_batch(
        gait, controller, cases, steps=steps, workers=workers, law=law, progress=progress,
        contact_aware=contact_aware,
    )  # fmt: skip
    rows = []
    for i, case, w in zip(index, cases, walks, strict=True):
        p = points[i]
        rows.append(
            {
                "index": i,
                "case": case,
                "full_survived": bool(p["survived"]),
                "full_verdict": p["verdict"],
                "full_failed_phase": p.get("failed_phase"),
                "mujoco_survived": bool(w["survived"]),
                "steps_walked": int(w["steps_walked"]),
                "failure": w.get("failure"),
                "speed_error": w.get("speed_error"),
                "max_slip_mm": w.get("max_slip_mm"),
                "agree": bool(p["survived"]) == bool(w["survived"]),
            }
        )
    agree = [r["agree"] for r in rows]
    return {
        "steps": int(steps),
        "law": law,
        "points": rows,
        "agreement": sum(agree) / len(agree) if agree else None,
        "disagreements": [r for r in rows if not r["agree"]],
        "wall_time_s": time.perf_counter() - t0,
    }
