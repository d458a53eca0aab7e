"""``semiquad library build``: a library filled by the design command's constrained search, one
search per step length, its K most robust gaits kept with their controllers and basins.

For each step length D the search is ``semiquad design --step-length D --free-configuration
--realisable --rank robustness --top K --save K`` (the margins and the other search flags passed
through), into ``LIB/runs/dD/``: the ranking stage builds each kept gait's controller
(``OUT/controllers/NAME``) and measures its basin on ``semiquad robustness``'s default grid (or
the grid of ``rank_errors`` / ``rank_floor``, the design command's ``--rank-errors`` /
``--rank-floor``), and
writes the robustness block into the gait file.  Each saved gait is then added to the library
(:func:`~.store.add_entry`, the basin from that block).  A step length whose search fails, or a
gait that cannot be added, is reported and blocks no other.
"""

from __future__ import annotations

import contextlib
import json
import sys
from pathlib import Path

__all__ = ["MARGIN_FLAGS", "design_argv", "build_library"]

# The design command's margin flags (docs/search.md), passed through unchanged.
MARGIN_FLAGS = (
    "lift_off_margin",
    "friction_margin",
    "torque_headroom",
    "normal_force_margin",
    "clearance_margin",
    "joint_height_margin",
    "joint_speed_limit",
)


def design_argv(step_length: float, out, per_step: int, starts: int, seed: int = 0, order: int = 3,
                objective: str = "energy", margins: dict | None = None, workers=None,
                rank_errors=None, rank_floor: str | None = None) -> list[str]:  # fmt: skip
    """The ``semiquad design`` arguments of one step length's search (module docstring)."""
    argv = [
        "design", "--order", str(order), "--step-length", repr(float(step_length)),
        "--free-configuration", "--realisable", "--objective", objective, "--starts", str(starts),
        "--seed", str(seed), "--impact", "rigid", "--rank", "robustness", "--top", str(per_step),
        "--save", str(per_step), "--out", str(out),
    ]  # fmt: skip
    for name, value in (margins or {}).items():
        if name not in MARGIN_FLAGS:
            raise ValueError(f"unknown margin {name!r}; allowed: {', '.join(MARGIN_FLAGS)}")
        if value is not None:
            argv += ["--" + name.replace("_", "-"), repr(float(value))]
    if workers is not None:
        argv += ["--workers", str(int(workers))]
    if rank_errors:
        argv += ["--rank-errors", *rank_errors]
    if rank_floor is not None:
        argv += ["--rank-floor", str(rank_floor)]
    return argv


def build_library(library, step_lengths, per_step: int = 4, starts: int = 32, seed: int = 0,
                  order: int = 3, objective: str = "energy", margins: dict | None = None,
                  workers=None, log=print, rank_errors=None, rank_floor=None) -> dict:  # fmt: skip
    """Search, rank and add (module docstring).  Returns ``{"library", "added": [entry ids],
    "failed": [{"step_length", "gait", "error"}], "runs": {D: run dir}}``.

    Raises:
        ValueError: no step lengths, a step length not in (0, 0.3] m, `per_step` or `starts` < 1.
    """
    from ..cli import CliError, main
    from .store import LibraryError, add_entry

    step_lengths = [float(d) for d in step_lengths]
    if not step_lengths:
        raise ValueError("--step-lengths: give at least one step length")
    for d in step_lengths:
        if not 0.0 < d <= 0.3:
            raise ValueError(f"--step-lengths: {d:g} m is not in (0, 0.3] m")
    if int(per_step) < 1:
        raise ValueError(f"--per-step must be >= 1, got {per_step}")
    if int(starts) < int(per_step):
        raise ValueError(f"--starts must be >= --per-step {per_step}, got {starts}")
    root = Path(library)
    added, failed, runs = [], [], {}
    for d in step_lengths:
        run = root / "runs" / f"d{d:g}"
        runs[d] = str(run)
        argv = design_argv(
            d, run, per_step, starts, seed, order, objective, margins, workers, rank_errors, rank_floor
        )
        log(f"[library build] step length {d:g} m: semiquad {' '.join(argv)}")
        try:  # the search's one-line result on stdout joins its progress on stderr: the build's
            with contextlib.redirect_stdout(sys.stderr):  # stdout is its own (`--json`: one object)
                rc = main(argv)
        except (CliError, SystemExit) as err:
            rc = f"{type(err).__name__}: {err}"
        summary_path = run / "summary.json"
        if rc != 0 or not summary_path.is_file():
            failed.append({"step_length": d, "gait": None, "error": f"the search failed ({rc})"})
            continue
        for gait_file in json.loads(summary_path.read_text()).get("saved", []):
            name = Path(gait_file).stem
            ctrl = run / "controllers" / name
            gid = f"d{d:g}_deg{int(order)}_{name.rsplit('_', 1)[-1]}"  # step length, degree, start
            unranked = _ranking_error(gait_file)
            if unranked is not None:  # the ranking could not build its controller or measure it
                failed.append({"step_length": d, "gait": gait_file, "error": unranked})
                log(f"[library build] {gait_file}: not added ({unranked})")
                continue
            try:
                add_entry(root, gait_file, ctrl, entry_id=gid)
                added.append(gid)
            except LibraryError as err:
                failed.append({"step_length": d, "gait": gait_file, "error": str(err)})
                log(f"[library build] {gait_file}: not added ({err})")
    return {"library": str(root), "added": added, "failed": failed, "runs": runs}


def _ranking_error(gait_file) -> str | None:
    """The ranking's error for a saved gait (its robustness block says why it has no controller
    or basin), or None: a gait file that cannot be read is left to :func:`~.store.add_entry`."""
    try:
        data = json.loads(Path(gait_file).read_text())
    except (OSError, ValueError):
        return None
    gaits = data if isinstance(data, list) else [data]
    for g in gaits:
        if not isinstance(g, dict):
            continue
        block = g.get("robustness") or (g.get("metadata") or {}).get("robustness")
        if isinstance(block, dict) and "error" in block:
            return f"the ranking built no controller: {block['error']}"
    return None
