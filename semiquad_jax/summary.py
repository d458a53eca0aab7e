"""The summary of one simulated gait that ``semiquad simulate`` prints (and the demo and the
benchmarks record): reduced cycle, metrics, margins and optionally the full model.

:func:`simulate_file` is the one library call behind ``semiquad simulate FILE``: one gait (by id,
or the only one) gives a dict, a multi-gait file without an id a list with one dict per entry, a
malformed entry among them a dict with status ``invalid`` and the reason.
:func:`gait_record` is what a saved gait records about itself (the same ``metrics`` and
``margins``), :func:`refresh_gait_metadata` recomputes it in a gait file.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "simulate_summary",
    "simulate_file",
    "verification_config",
    "verified_solution",
    "full_summary",
    "contact_line",
    "gait_record",
    "refresh_gait_metadata",
    "ship_exports",
]


def verification_config(impact: str, floor_tolerance: float | None = None):
    """The simulator of record for verification: tight tolerances, so that the 1e-9 periodicity
    test of a feasible gait measures the gait, not the solver (`floor_tolerance`: see
    :class:`~semiquad_jax.hybrid.SimConfig`; None keeps the mode's default)."""
    from .hybrid import SimConfig

    extra = {} if floor_tolerance is None else {"floor_tolerance": float(floor_tolerance)}
    return SimConfig.for_impact(impact, rtol=1e-12, atol=1e-12, **extra)


def verified_solution(gait, impact: str = "rigid"):
    """The reduced cycle of the simulator of record (:func:`verification_config`), from the same
    compiled function as :func:`simulate_summary` with `full` (a caller that verified a gait and
    then wants its solution, the demo's figures, compiles nothing more)."""
    return _reduced_cycle_metrics(gait, verification_config(impact), keep_solution=True)[0]


def _status_name(code) -> str:
    from .hybrid import Status

    return Status(int(code)).name.lower()


def full_summary(sol, config, cycles: int, lift_off_contact: bool = True) -> dict:
    """The 10-state model under constraint control for `cycles` cycles from the nominal start:
    status, timing, the 10-state periodicity residual after each cycle and how often the floor
    had to hold a lifting foot (:func:`~semiquad_jax.full.simulate_full`)."""
    import jax.numpy as jnp

    from .full import ConstraintPD, contact_report, nominal_start, simulate_full

    x0 = nominal_start(sol)
    fs = simulate_full(
        sol, x0, ConstraintPD(), config=config, cycles=cycles, lift_off_contact=lift_off_contact
    )
    final = np.asarray(fs.x_final)
    # State at the start of every completed cycle (after its closing impact).
    starts = np.asarray(fs.x_start)[4::4]
    per_cycle = [float(np.linalg.norm(x - np.asarray(x0))) for x in starts] + [
        float(np.linalg.norm(final - np.asarray(x0)))
    ]
    return {
        "status": "ok" if int(fs.status) == 0 else _status_name(fs.status),
        "failed_phase": int(fs.failed_phase) or None,
        "cycles": int(cycles),
        "lift_off_contact": bool(lift_off_contact),
        "cycles_completed": int(fs.cycles_completed),
        "T_tot": float(jnp.sum(fs.duration[:4])),
        "phase_times": np.asarray(fs.duration).tolist(),
        "max_abs_torque": float(fs.max_abs_torque),
        "periodicity_residual_state": (final - np.asarray(x0)).tolist(),
        "periodicity_residual_norm": float(np.linalg.norm(final - np.asarray(x0))),
        "periodicity_residual_norm_per_cycle": per_cycle[: int(fs.cycles_completed)],
        "contacts": contact_report(fs),
    }


def _cycle_metrics(gait, config):
    from .hybrid import simulate_reduced
    from .metrics import gait_metrics, margins_from_metrics

    sol = simulate_reduced(gait, config=config)
    raw = gait_metrics(sol)
    return sol, raw, margins_from_metrics(raw)


def _cycle_call(gait, config):
    """One reduced cycle's metrics as an exportable function of arrays: (name, fn, args,
    static_key) for :func:`~semiquad_jax.aot.exported_call` (the gait's arrays are the arguments;
    its rules and the simulator settings are static)."""
    import jax.numpy as jnp

    from .gait import Gait

    rules = gait.rules

    def flat(points, thetadot0, theta_e1, theta_e3):
        g = Gait(points, thetadot0, theta_e1, theta_e3, rules, "")
        sol, raw, margins = _cycle_metrics(g, config)
        return raw, margins, sol.phases.theta_end

    args = tuple(jnp.asarray(x) for x in (gait.points, gait.thetadot0, gait.theta_e1, gait.theta_e3))
    return "reduced_cycle_metrics", flat, args, (repr(config), repr(rules))


def _reduced_cycle_metrics(gait, config, keep_solution: bool):
    """(solution or None, metrics, margins, θ at each phase end) of one reduced cycle, traced and
    compiled as one function: evaluated op by op, the metrics cost more than the simulation.
    Without `keep_solution` the function goes through the stored artifacts
    (:func:`~semiquad_jax.aot.exported_call`): a warm `semiquad simulate` loads a compiled
    executable and neither traces nor compiles."""
    if keep_solution:
        import equinox as eqx

        sol, raw, margins = eqx.filter_jit(_cycle_metrics)(gait, config)
        return sol, raw, margins, sol.phases.theta_end

    from .aot import exported_call

    raw, margins, theta_end = exported_call(*_cycle_call(gait, config))
    return None, raw, margins, theta_end


def ship_exports(gaits, impacts=("rigid", "thesis"), directory=None) -> list:
    """Export the reduced cycle of :func:`simulate_summary` for every distinct (shape, rules) of
    `gaits` under every impact mode of `impacts` (default floor tolerance) into `directory`
    (default: the package's shipped exports, :data:`~semiquad_jax.aot.SHIPPED_DIR`), so that a
    first ``semiquad simulate`` of such a gait compiles but does not trace; returns the paths."""
    from .aot import SHIPPED_DIR, write_export

    seen, paths = set(), []
    for gait in gaits:
        for impact in impacts:
            config = verification_config(impact)
            name, fn, args, static_key = _cycle_call(gait, config)
            key = (tuple(gait.points.shape), static_key)
            if key in seen:
                continue
            seen.add(key)
            paths.append(
                write_export(name, fn, args, static_key, SHIPPED_DIR if directory is None else directory)
            )
    return paths


def simulate_summary(
    gait,
    impact: str = "rigid",
    full: bool = False,
    cycles: int = 1,
    lift_off_contact: bool = True,
    floor_tolerance: float | None = None,
) -> dict:
    """Simulate a gait with the simulator of record: the reduced cycle's metrics
    (:func:`~semiquad_jax.metrics.gait_metrics`) and margins
    (:func:`~semiquad_jax.metrics.gait_margins`, under ``margins``; None for a failed cycle);
    with `full`, also the full model under constraint control for `cycles` cycles from the
    nominal start (:func:`full_summary`; `lift_off_contact`: the floor holds a lifting foot,
    the default).  `floor_tolerance` [m]: see :class:`~semiquad_jax.hybrid.SimConfig`."""
    from .metrics import margins_to_json, metrics_to_json

    config = verification_config(impact, floor_tolerance)
    sol, raw, margins, theta_end = _reduced_cycle_metrics(gait, config, keep_solution=full)
    out = metrics_to_json(raw)
    out = {"id": gait.name, "impact": impact, "degree": gait.degree, **out}
    out["floor_tolerance"] = config.floor_tolerance
    if out["status"] == "fell":
        k = out["failed_phase"] - 1
        theta = float(np.asarray(theta_end)[k])
        lo, hi = config.theta_bounds
        out["message"] += f" (at θ = {theta:.4f} rad; bounds ({lo:.4g}, {hi:.4g}) rad)"
        out["theta_at_failure"] = theta
    out["margins"] = margins_to_json(margins, out["status"] == "ok")
    if full:
        if out["status"] != "ok":
            out["full"] = {"status": "skipped", "reason": "the reduced cycle failed"}
        else:
            out["full"] = full_summary(sol, config, cycles, lift_off_contact)
    return out


def simulate_file(
    path,
    gait_id: str | None = None,
    impact: str = "rigid",
    full: bool = False,
    cycles: int = 1,
    lift_off_contact: bool = True,
    floor_tolerance: float | None = None,
):
    """:func:`simulate_summary` of the gait `gait_id` of a file (a dict), or, without an id, of
    its only gait (a dict) or of every gait of a multi-gait file (a list; an entry that does not
    parse gives ``{"id", "status": "invalid", "message"}`` and blocks none of the others).

    Raises:
        ValueError: the file cannot be read, or (with `gait_id`) that entry is missing or invalid.
    """
    from .gait import load_entries

    kwargs = dict(
        impact=impact,
        full=full,
        cycles=cycles,
        lift_off_contact=lift_off_contact,
        floor_tolerance=floor_tolerance,
    )
    if gait_id is not None:
        from .gait import load_gait

        return simulate_summary(load_gait(path, gait_id), **kwargs)
    entries = load_entries(path)
    if len(entries) == 1:
        gait = entries[0][1]
        if isinstance(gait, Exception):
            raise ValueError(f"gait {entries[0][0]!r} of {path}: {gait}")
        return simulate_summary(gait, **kwargs)
    out = []
    for gid, gait in entries:
        if isinstance(gait, Exception):
            out.append({"id": gid, "status": "invalid", "message": f"invalid entry: {gait}"})
        else:
            out.append(simulate_summary(gait, **kwargs))
    return out


# Keys of simulate_summary that describe the run rather than the cycle's metrics.
_RUN_KEYS = ("id", "impact", "degree", "floor_tolerance", "margins")


def gait_record(gait, impact: str = "rigid") -> dict:
    """What a saved gait records about itself: ``metrics`` and ``margins`` (the convention of
    :func:`~semiquad_jax.metrics.margins_from_metrics`) of the simulator of record, the values that
    ``semiquad simulate --json`` prints for it (:func:`simulate_summary`)."""
    out = simulate_summary(gait, impact)
    return dict(metrics={k: v for k, v in out.items() if k not in _RUN_KEYS}, margins=out["margins"])


def refresh_gait_metadata(path, impact: str | None = None) -> dict:
    """Recompute ``metrics`` and ``margins`` in the metadata of the one-gait file `path`
    (:func:`gait_record`) and rewrite the file; the gait's numbers and the other metadata entries
    are kept as they are.  `impact`: default the file's ``metadata.space.impact``, else rigid.
    Returns the new metadata.

    Raises:
        ValueError: the file cannot be read or validated, or it holds several gaits.
    """
    import json
    from pathlib import Path

    from .gait import atomic_write_text, load_gait

    gait = load_gait(path)
    data = json.loads(Path(path).read_text())
    if not isinstance(data, dict) or "gaits" in data or "phases" not in data:
        raise ValueError(f"`path` must be a one-gait file in the semiquad_jax format, got {path}")
    meta = data.get("metadata") or {}
    if impact is None:
        impact = (meta.get("space") or {}).get("impact", "rigid")
    meta.update(gait_record(gait, impact))
    data["metadata"] = meta
    atomic_write_text(path, json.dumps(data, indent=2) + "\n")
    return meta


def contact_line(contacts: dict) -> str:
    """One line on how often the floor held a lifting foot (full.contact_report)."""
    if not contacts["count"]:
        return "lift-off contact: none (every lifting foot left the floor by itself)"
    per = ", ".join(str(c) for c in contacts["per_cycle"])
    return (
        f"lift-off contact: {contacts['count']} impulses (per cycle {per}; in phases "
        f"{', '.join(str(p) for p in contacts['phases'])}), largest {contacts['max_impulse']:.3g} N s"
    )
