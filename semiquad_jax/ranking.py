"""Gaits ranked by how well their controller holds them (``semiquad design … --rank robustness``).

A search ranks its confirmed gaits by cost, and the cheapest gaits sit on every margin at once:
the least room for a controller.  :func:`rank_by_robustness` takes the `top` cheapest, builds each
one's controller (``semiquad control``'s defaults, weights chosen by basin) and measures its closed
loop on the default robustness grid (θ̇0 × floor step, :mod:`.control.robustness`), one gait a
worker process, then orders them by basin: the θ̇0 half-widths' smaller side first, then the
floor's, then cost.  This module sits above both the search and the controller and is called
after the search's simulator of record.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

__all__ = [
    "gait_robustness",
    "rank_by_robustness",
    "robustness_key",
    "robustness_distribution",
    "ranked_table",
]


class RankingError(ValueError):
    """A ranking that cannot be made as asked (more gaits to rank than the search confirmed)."""


def _side(block: dict | None, axis: str) -> float:
    if not block or "half_widths" not in block or axis not in block["half_widths"]:
        return 0.0
    hw = block["half_widths"][axis]
    return min(-hw["minus"], hw["plus"])


def robustness_key(record: dict) -> tuple:
    """Sort key (ascending = best first): wider θ̇0 basin, wider floor basin, lower cost."""
    block = record.get("robustness")
    return (-_side(block, "thetadot"), -_side(block, "floor"), record["cost"])


def gait_robustness(job: tuple) -> dict:
    """The controller and robustness block of one gait (runs in a worker process).

    Arguments:
        job: (gait, impact, cycles, controller_dir or None, grid axes): the controller is written
            there (controller.json, as ``semiquad control`` writes it) when given.

    Returns:
        The robustness block: ``law``, ``weights``, ``weight_selection`` (its reason), the
        spectral radii, ``half_widths``, ``surviving_fraction``, ``verdict_counts``, ``seconds``
        and ``controller`` (the file, or None); or ``error`` (a ControllerError's message) where
        the controller cannot be built.
    """
    from .control.controller import ControllerError, build_controller, make_law
    from .control.robustness import measure
    from .hybrid import SimConfig
    from .params import RobotParams

    gait, impact, cycles, controller_dir, axes = job[:5]
    reuse = bool(job[5]) if len(job) > 5 else False
    t0 = time.perf_counter()
    path = None if controller_dir is None else Path(controller_dir) / "controller.json"
    try:
        built = _reused_controller(gait, path) if reuse and path is not None and path.is_file() else None
        if built is None:
            summary, data, tm, sol, gains = build_controller(gait, impact)
            if path is not None:
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(json.dumps(data))
        else:
            summary, data, tm, sol, gains = built
        law = data["default_law"]
        config = SimConfig.for_impact(impact, grid=16)
        r = measure(sol, tm, make_law(law, tm, gains, data), axes, cycles, RobotParams(), config)
    except ControllerError as err:
        return {"error": str(err), "seconds": time.perf_counter() - t0}
    except Exception as err:  # a gait whose controller or closed loops break blocks no other
        return {"error": f"{type(err).__name__}: {err}", "seconds": time.perf_counter() - t0}
    selection = data.get("weight_selection") or {}
    return {
        "law": law,
        "contact_aware": data.get("stance_limits") is not None,
        "weights": data["weights_diagonal"],
        "weight_selection": selection.get("reason"),
        "spectral_radius": {
            name: summary[f"spectral_radius_{name}"] for name in ("sdp", "sdp_polished", "reference")
        },
        "half_widths": r["half_widths"],
        "surviving_fraction": r["surviving_fraction"],
        "verdict_counts": r["verdict_counts"],
        "grid": r["axes"],
        "cycles": r["cycles"],
        "controller": None if path is None else str(path),
        "seconds": time.perf_counter() - t0,
    }


def _reused_controller(gait, path: Path):
    """(summary, data, tm, sol, gains) of the controller file `path` where it is `gait`'s (a
    ranking resumed: the controller built before is not built again), else None."""
    from .control.cli import controller_orbit
    from .control.controller import ControllerError, load_controller

    try:
        data, tm, gains = load_controller(path)
        if data.get("id") != gait.name:
            return None
        sol = controller_orbit(gait, data, tm)  # raises where the orbit is not the controller's
    except (ControllerError, ValueError, OSError, RuntimeError):  # unreadable or another's: rebuild
        return None
    return data["summary"], data, tm, sol, gains


def rank_by_robustness(
    records: list[dict],
    gaits: list,
    impact: str,
    top: int = 8,
    cycles: int = 10,
    workers: int | None = None,
    controller_root=None,
    log=None,
    axes=None,
    reuse: bool = False,
) -> list[dict]:
    """The `top` cheapest of `records` (with their Gait objects `gaits`, in the same order, cheapest
    first) get a controller and a robustness block and are reordered by :func:`robustness_key`;
    the rest follow by cost without a block.  `axes`: the grid (default
    :func:`.control.robustness.grid_axes`'s, θ̇0 × floor step, 17 × 9).  `reuse`: a gait's
    controller already in `controller_root` (a ranking resumed) is loaded, not built again.
    `workers` None or 1: one gait after another in this process; more: in worker processes.

    Raises:
        ValueError: `top` < 1; RankingError: `top` larger than the number of records.
    """
    from .design.parallel import map_in_workers

    if int(top) < 1:
        raise ValueError(f"`top` must be >= 1, got {top}")
    if int(top) > len(records):
        raise RankingError(
            f"`top` ({top}) is larger than the number of confirmed gaits ({len(records)}): "
            f"give --top {len(records)} or fewer"
        )
    if len(gaits) != len(records):
        raise ValueError(f"`gaits` ({len(gaits)}) and `records` ({len(records)}) must have the same length")
    from .control.robustness import grid_axes

    log = log or (lambda msg: None)
    t0 = time.perf_counter()
    top = int(top)
    axes = grid_axes() if axes is None else axes
    jobs = [
        (
            g,
            impact,
            int(cycles),
            None if controller_root is None else str(Path(controller_root) / g.name),
            axes,
            bool(reuse),
        )
        for g in gaits[:top]
    ]
    log(f"ranking: a controller and {cycles}-cycle robustness grid for each of the {top} cheapest gaits")
    if workers is None or int(workers) == 1:
        blocks = []
        for i, job in enumerate(jobs):
            blocks.append(gait_robustness(job))
            name = getattr(job[0], "name", job[0])
            log(f"  gait {i + 1}/{len(jobs)} ({name}): {blocks[-1].get('seconds', 0.0):.0f} s")
    else:
        blocks = map_in_workers(gait_robustness, jobs, workers)
    head = []
    for rec, block in zip(records[:top], blocks, strict=True):
        head.append(dict(rec, robustness=block))
        if "error" in block:
            log(f"  {rec.get('name', rec.get('start'))}: no controller ({block['error']})")
    head.sort(key=robustness_key)
    for rec in head:
        log("  " + _row_text(rec))
    log(f"ranking done in {time.perf_counter() - t0:.1f} s")
    return head + [dict(r) for r in records[top:]]


def robustness_distribution(records: list[dict]) -> dict:
    """Quantiles (min, median, max) of the ranked gaits' half-widths and surviving fractions."""
    import numpy as np

    blocks = [r["robustness"] for r in records if r.get("robustness") and "error" not in r["robustness"]]
    if not blocks:
        return {"gaits": 0}

    def q(values):
        v = np.asarray(values, dtype=float)
        return {"min": float(v.min()), "median": float(np.median(v)), "max": float(v.max())}

    out = {"gaits": len(blocks), "surviving_fraction": q([b["surviving_fraction"] for b in blocks])}
    for axis in blocks[0]["half_widths"]:
        out[f"{axis}_minus"] = q([b["half_widths"][axis]["minus"] for b in blocks])
        out[f"{axis}_plus"] = q([b["half_widths"][axis]["plus"] for b in blocks])
    return out


def _row_text(rec: dict) -> str:
    b = rec.get("robustness") or {}
    if "error" in b:
        return f"start {rec.get('start')}: cost {rec['cost']:.4g}, no controller"
    parts = [f"start {rec.get('start')}: cost {rec['cost']:.4g}"]
    for axis, unit, scale in (("thetadot", "rad/s", 1.0), ("floor", "mm", 1000.0)):
        hw = b.get("half_widths", {}).get(axis)
        if hw:
            parts.append(f"{axis} {scale * hw['minus']:+.3g} … {scale * hw['plus']:+.3g} {unit}")
    parts.append(f"surviving {b.get('surviving_fraction', 0.0):.2f}, law {b.get('law')}")
    return ", ".join(parts)


def ranked_table(records: list[dict]) -> list[dict]:
    """One JSON-able row a ranked record: start, cost, half-widths, surviving fraction, law,
    weights, controller file (or the error)."""
    rows = []
    for rec in records:
        b = rec.get("robustness") or {}
        row = {"start": rec.get("start"), "cost": rec["cost"]}
        if "error" in b:
            row["error"] = b["error"]
        else:
            row.update(
                {k: b.get(k) for k in ("half_widths", "surviving_fraction", "law", "weights", "controller")}
            )
        rows.append(row)
    return rows
