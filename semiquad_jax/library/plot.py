"""The figure of ``semiquad library show --plot``: the gaits by step length and speed."""

from __future__ import annotations

import numpy as np

__all__ = ["library_figure", "basin_width", "speed_figure"]

MIN_SPAN = 0.005  # [m, m/s]: half the shortest axis range drawn


def basin_width(record: dict, axis: str = "thetadot") -> float | None:
    """The smaller side of an entry's basin half-widths along `axis` (min(−minus, plus)), None
    without a robustness block or that axis."""
    hw = ((record.get("basin") or {}).get("half_widths") or {}).get(axis)
    if not hw or hw.get("minus") is None or hw.get("plus") is None:
        return None
    return float(min(-hw["minus"], hw["plus"]))


def library_figure(records: list[dict], path=None, title=None):
    """Step length [m] against speed [m/s], one marker per gait: colour the cost of transport, size
    the θ̇0 basin's smaller half-width (hollow markers: no robustness block), the ids beside them.
    Returns the matplotlib Figure (saved to `path` if given)."""
    from ..plots import _plt, save_figure

    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.0, 4.8))
    rows = [r for r in records if r.get("speed") is not None and r.get("step_length") is not None]
    if not rows:
        ax.text(0.5, 0.5, "no usable gait", ha="center", va="center", transform=ax.transAxes)
        return save_figure(fig, path)
    speed = np.array([r["speed"] for r in rows])
    step = np.array([r["step_length"] for r in rows])
    cot = np.array([r.get("cost_of_transport", np.nan) for r in rows], dtype=float)
    widths = [basin_width(r) for r in rows]
    known = np.array([w is not None for w in widths])
    w = np.array([0.0 if v is None else v for v in widths])
    top = max(float(w.max()), 1e-9)
    sizes = 40.0 + 400.0 * w / top
    vmin, vmax = np.nanmin(cot), np.nanmax(cot)
    if known.any():
        ax.scatter(
            speed[known], step[known], s=sizes[known], c=cot[known], cmap="viridis",
            vmin=vmin, vmax=vmax, edgecolors="k", linewidths=0.6,
        )  # fmt: skip
    norm = plt.Normalize(vmin, vmax)
    if (~known).any():
        ax.scatter(
            speed[~known], step[~known], s=60.0, facecolors="none",
            edgecolors=plt.get_cmap("viridis")(norm(cot[~known])), linewidths=1.5,
        )  # fmt: skip
    mappable = plt.cm.ScalarMappable(norm=norm, cmap="viridis")
    fig.colorbar(mappable, ax=ax, label="cost of transport (positive work)")
    # Gaits of one step length lie on one line: their ids are staggered above and below it, in
    # the order of their speeds, so that neighbours' labels do not overlap.
    line = np.round(step, 4)  # the step lengths of one search agree to the solver's tolerance
    order = np.lexsort((speed, line))
    for rank, i in enumerate(order):
        same = np.flatnonzero(line[order] == line[i])
        j = int(np.searchsorted(same, rank))
        dy = (8 + 9 * (j // 2)) * (1 if j % 2 == 0 else -1)
        ax.annotate(
            str(rows[i]["id"]), (speed[i], step[i]), xytext=(4, dy), textcoords="offset points",
            fontsize=7, va="center", arrowprops={"arrowstyle": "-", "lw": 0.4, "color": "0.5"},
        )  # fmt: skip
    ax.set_xlabel("speed [m/s]")
    ax.set_ylabel("step length [m]")
    ax.margins(x=0.35, y=0.2)  # room for the ids
    for values, setter in ((speed, ax.set_xlim), (step, ax.set_ylim)):
        if np.ptp(values) < MIN_SPAN:  # gaits of one step length (or speed): a readable axis
            mid = 0.5 * (values.min() + values.max())
            setter(mid - MIN_SPAN, mid + MIN_SPAN)
    if not known.any():
        note = "no robustness blocks (hollow markers)"
    elif w.max() > 0:
        note = f"marker size: θ̇0 basin half-width (largest {top:.3g} rad/s)"
    else:
        note = "every measured θ̇0 basin half-width is 0"
    ax.set_title(title or f"{len(rows)} gaits; {note}", fontsize=9)
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


def speed_figure(run: dict, path=None, title=None):
    """A switching run's speed per cycle (markers coloured by the gait used) against the commanded
    speed (a step line, where the run had a schedule), from ``run_library``'s result.  Returns the
    matplotlib Figure (saved to `path` if given)."""
    from ..plots import _plt, save_figure

    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    rows = run.get("per_cycle") or []
    cycles = np.array([r["cycle"] for r in rows])
    if any("commanded_speed" in r for r in rows):
        ax.step(cycles, [r["commanded_speed"] for r in rows], where="mid", color="0.4", label="command")
    ids = run["ids"]
    cmap = plt.get_cmap("tab10")
    for g, gid in enumerate(ids):
        sel = [i for i, r in enumerate(rows) if r["gaits"][-1] == gid]
        if sel:
            ax.plot(cycles[sel], [rows[i]["speed"] for i in sel], "o", color=cmap(g % 10), label=gid)
    ax.set_xlabel("cycle")
    ax.set_ylabel("speed [m/s]")
    verdict = "survived" if run.get("survived") else f"fell ({run.get('status')})"
    ax.set_title(
        title or f"{run['library_size']} gaits, {len(run.get('switches', []))} switch(es), {verdict}",
        fontsize=9,
    )
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return save_figure(fig, path)
