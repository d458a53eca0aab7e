"""Figures of gaits, open-loop runs and controller studies (thesis figs. 6–12 and ch. 8–10).

Every function takes solution objects (or plain arrays), returns the matplotlib ``Figure`` and,
when `path` is given, saves it there (PNG at 150 dpi, tight layout; the animation as a GIF).
Importing this module has no side effects: matplotlib is imported lazily, and the backend is
left to the caller (set ``MPLBACKEND=Agg`` for headless use).

Conventions of the data (see :mod:`hybrid`, :mod:`full`, :mod:`metrics`):

* a :class:`~semiquad_jax.hybrid.HybridSolution` samples each phase on ``phases.t_grid`` (needs
  ``SimConfig(grid > 0)``, the default); only the phases up to the failing one are drawn;
* a :class:`~semiquad_jax.full.FullSolution` stacks 4 × cycles phases; x = (q, q̇), θ = q1;
* after each impact the coordinates are relabelled (the chain starts at the new stance foot),
  so q2..q5 jump at impacts, as in the thesis's figures.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

__all__ = [
    "phase_portrait",
    "joint_trajectories",
    "torques",
    "stick_animation",
    "transverse_plot",
    "tolerance_map",
    "survival_map",
    "save_figure",
]

DPI = 150
_JOINTS = ("q2", "q3", "q4", "q5")
_PHASE_NAMES = (
    "phase 1 (front leg lifts)",
    "phase 2 (front leg swings)",
    "phase 3 (hind leg lifts)",
    "phase 4 (hind leg swings)",
)


def _plt():
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path=None):
    """Tight layout and, if `path` is given, save as PNG (150 dpi). Returns `fig`."""
    fig.tight_layout()
    if path is not None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=DPI)
    return fig


def _is_full(sol) -> bool:
    return hasattr(sol, "x_grid")


def _phases_run(sol) -> int:
    """Number of phases to draw: all if the run succeeded, else up to the failing phase."""
    n = int(np.asarray(sol.duration).shape[0]) if _is_full(sol) else 4
    failed = int(sol.failed_phase)
    return n if failed == 0 else failed


def _portrait_segments(sol):
    """((θ, θ̇) arrays per phase, list of impact jumps ((θ⁻, θ̇⁻), (θ⁺, θ̇⁺)))."""
    n = _phases_run(sol)
    ok = int(sol.failed_phase) == 0
    if _is_full(sol):
        xg = np.asarray(sol.x_grid)
        curves = [(xg[i, :, 0], xg[i, :, 5]) for i in range(n)]
        x_end, x_start = np.asarray(sol.x_end), np.asarray(sol.x_start)
        jumps = []
        for i in range(n):
            if i % 2 == 0:  # the switches after phases 1/3 (θ̇ = 0) are continuous
                continue
            if i + 1 < n:
                after = x_start[i + 1]
            elif ok:
                after = np.asarray(sol.x_final)
            else:
                continue
            jumps.append(((x_end[i, 0], x_end[i, 5]), (after[0], after[5])))
        return curves, jumps
    ph = sol.phases
    th, thd = np.asarray(ph.theta_grid), np.asarray(ph.thetadot_grid)
    if th.ndim != 2 or th.shape[1] < 2:
        raise ValueError("the solution has no dense grid: simulate with SimConfig(grid > 0)")
    curves = [(th[k], thd[k]) for k in range(n)]
    jumps = []
    for k in (1, 3):
        if k >= n or (k == n - 1 and not ok):
            continue
        before = (float(ph.theta_end[k]), float(ph.thetadot_end[k]))
        if k == 1:
            after = (float(ph.theta_start[2]), float(ph.thetadot_start[2]))
        else:
            after = (float(sol.theta_final), float(sol.thetadot_final))
        jumps.append((before, after))
    return curves, jumps


def phase_portrait(sols_or_list, labels=None, path=None, title=None):
    """θ–θ̇ phase portrait of one or more cycles (thesis figs. 6–9, 12).

    Arguments:
        sols_or_list: a HybridSolution or FullSolution, or a list of them (mixed is fine).
        labels: one legend label per solution (default "run i").
        path: where to save the PNG (optional).
        title: axes title (optional).

    Returns:
        The Figure. Continuous phases are solid lines, the impacts (pre-impact state to the
        relabelled post-impact state) dashed, the start of each run a dot, a failure a cross.
    """
    plt = _plt()
    sols = list(sols_or_list) if isinstance(sols_or_list, (list, tuple)) else [sols_or_list]
    if labels is None:
        labels = [f"run {i + 1}" for i in range(len(sols))]
    if len(labels) != len(sols):
        raise ValueError(f"`labels` must have one entry per solution: {len(labels)} != {len(sols)}")
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (sol, label) in enumerate(zip(sols, labels, strict=False)):
        color = colors[i % len(colors)]
        curves, jumps = _portrait_segments(sol)
        for j, (th, thd) in enumerate(curves):
            ax.plot(th, thd, "-", color=color, lw=1.4, label=label if j == 0 else None)
        for a, b in jumps:
            ax.plot([a[0], b[0]], [a[1], b[1]], "--", color=color, lw=1.0)
        if curves:
            ax.plot(curves[0][0][0], curves[0][1][0], "o", color=color, ms=4)
            if int(sol.failed_phase) != 0:
                ax.plot(curves[-1][0][-1], curves[-1][1][-1], "x", color=color, ms=8, mew=2)
    ax.axhline(0.0, color="0.6", lw=0.6)
    ax.set_xlabel(r"stance-ankle angle $\theta$ [rad]")
    ax.set_ylabel(r"ankle rate $\dot\theta$ [rad/s]")
    ax.plot([], [], "--", color="0.3", lw=1.0, label="impact (relabelled)")
    ax.legend(fontsize=8, loc="best")
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


@functools.cache
def _jitted_trajectory():
    import equinox as eqx

    from .metrics import trajectory

    return eqx.filter_jit(trajectory)


def _nominal_series(sol, params=None):
    from .params import RobotParams

    tr = _jitted_trajectory()(sol, RobotParams() if params is None else params)
    n = _phases_run(sol)
    t = np.asarray(tr["t"])[:n]
    return t, np.asarray(tr["q"])[:n], np.asarray(tr["qdot"])[:n], np.asarray(tr["torque"])[:n]


def _full_series(full_solution):
    n = _phases_run(full_solution)
    dur = np.asarray(full_solution.duration)
    offsets = np.concatenate([[0.0], np.cumsum(dur)[:-1]])
    t = np.asarray(full_solution.t_grid)[:n] + offsets[:n, None]
    x = np.asarray(full_solution.x_grid)[:n]
    u = np.asarray(full_solution.u_grid)[:n]
    return t, x[..., :5], x[..., 5:], u


def _nominal_repeats(sol, full_solution) -> int:
    if full_solution is None:
        return 1
    return max(1, int(np.ceil(np.asarray(full_solution.duration).shape[0] / 4)))


def _plot_phases(ax, t, y, **kw):
    """One line per phase (no lines drawn across the impact jumps); label only the first."""
    label = kw.pop("label", None)
    for k in range(t.shape[0]):
        ax.plot(t[k], y[k], label=label if k == 0 else None, **kw)


def joint_trajectories(sol, full_solution=None, path=None, params=None):
    """Actuated joint angles q2..q5 and rates versus time (thesis fig. 11).

    Arguments:
        sol: the nominal HybridSolution (repeated once per cycle of `full_solution`).
        full_solution: optional FullSolution overlaid dashed (e.g. an open-loop run).
        path: where to save the PNG (optional).
        params: robot parameters (default Table 1).
    """
    plt = _plt()
    t, q, qd, _ = _nominal_series(sol, params)
    period = float(np.sum(np.asarray(sol.phases.duration)))
    repeats = _nominal_repeats(sol, full_solution)
    fig, axes = plt.subplots(2, 1, figsize=(7.5, 6.0), sharex=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for j, name in enumerate(_JOINTS):
        for r in range(repeats):
            lab = f"{name} nominal" if r == 0 else None
            _plot_phases(axes[0], t + r * period, q[..., j + 1], color=colors[j], lw=1.4, label=lab)
            _plot_phases(axes[1], t + r * period, qd[..., j + 1], color=colors[j], lw=1.4, label=lab)
    if full_solution is not None:
        tf, qf, qdf, _ = _full_series(full_solution)
        for j, name in enumerate(_JOINTS):
            _plot_phases(axes[0], tf, qf[..., j + 1], color=colors[j], ls="--", lw=1.1, label=f"{name} full")
            _plot_phases(axes[1], tf, qdf[..., j + 1], color=colors[j], ls="--", lw=1.1, label=f"{name} full")
    axes[0].set_ylabel("joint angle [rad]")
    axes[1].set_ylabel("joint rate [rad/s]")
    axes[1].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=2 if full_solution is not None else 4, loc="best")
    return save_figure(fig, path)


def torques(sol, full_solution=None, limit=40.0, path=None, params=None):
    """The four joint torques of the nominal cycle (and optionally of a full run) with ±limit.

    Arguments:
        sol: the nominal HybridSolution.
        full_solution: optional FullSolution whose applied (saturated) torques are overlaid.
        limit: torque limit [N m] drawn as horizontal lines (None: no lines).
        path: where to save the PNG (optional).
    """
    plt = _plt()
    t, _, _, tau = _nominal_series(sol, params)
    period = float(np.sum(np.asarray(sol.phases.duration)))
    repeats = _nominal_repeats(sol, full_solution)
    fig, axes = plt.subplots(2, 2, figsize=(8.0, 5.6), sharex=True)
    full = _full_series(full_solution) if full_solution is not None else None
    for j, ax in enumerate(axes.flat):
        for r in range(repeats):
            _plot_phases(
                ax, t + r * period, tau[..., j], color="C0", lw=1.4, label="nominal" if r == 0 else None
            )
        if full is not None:
            _plot_phases(ax, full[0], full[3][..., j], color="C1", ls="--", lw=1.1, label="full model")
        if limit is not None:
            for s in (1, -1):
                ax.axhline(
                    s * limit, color="C3", ls=":", lw=1.0, label=f"±{limit:g} N m limit" if s > 0 else None
                )
        ax.set_title(f"joint {_JOINTS[j]}", fontsize=10)
        ax.set_ylabel(r"torque $\tau$ [N m]")
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time [s]")
    axes[0, 0].legend(fontsize=7, loc="best")
    return save_figure(fig, path)


def _stick_frames(sol, params, frames):
    """World positions (frames, 6, 2) of the joints and the phase index of each frame."""
    import jax

    from . import model
    from .params import RobotParams

    params = RobotParams() if params is None else params
    t, q, _, _ = _nominal_series(sol, params)
    pos = np.asarray(
        jax.jit(jax.vmap(jax.vmap(lambda x: model.joint_positions(params, x))))(q)
    )  # (n, grid, 6, 2)
    n = t.shape[0]
    # Origin of each phase: the stance foot. After the front-foot impact the front foot, which
    # landed at x = swing_foot(impact_q[0]).x in the phase-1/2 frame, becomes the origin.
    x_front = float(np.asarray(model.swing_foot(params, sol.impact_q[0]))[0])
    origin = np.array([0.0, 0.0, x_front, x_front])[:n]
    pos = pos + np.stack([origin, np.zeros(n)], axis=-1)[:, None, None, :]
    flat_t = t.reshape(-1)
    flat_pos = pos.reshape(-1, 6, 2)
    flat_phase = np.repeat(np.arange(n), t.shape[1])
    # Phases 3/4 run the chain from the front foot: reverse it so that index 0 is always the
    # hind foot and the legs keep their colours.
    rev = flat_phase >= 2
    flat_pos[rev] = flat_pos[rev, ::-1]
    times = np.linspace(flat_t[0], flat_t[-1], frames)
    idx = np.clip(np.searchsorted(flat_t, times), 0, flat_t.size - 1)
    return times, flat_pos[idx], flat_phase[idx]


def stick_animation(sol, path_gif, params=None, frames=60, fps=20):
    """GIF of the robot over one cycle (stick figure, floor, hind and front feet marked).

    Arguments:
        sol: a HybridSolution (phases up to a failure are drawn).
        path_gif: output file (.gif), written with matplotlib's PillowWriter.
        params: robot parameters (default Table 1).
        frames: number of frames, evenly spaced in time; fps: frames per second of the GIF.

    Returns:
        The Figure of the animation (its last frame).
    """
    if int(frames) < 2:
        raise ValueError(f"`frames` must be >= 2, got {frames}")
    plt = _plt()
    from matplotlib import animation

    times, pos, phase = _stick_frames(sol, params, int(frames))
    xmin, xmax = pos[..., 0].min() - 0.1, pos[..., 0].max() + 0.1
    ymax = pos[..., 1].max() + 0.08
    # Equal aspect: size the figure to the data and fix the margins, so the axes box (not a
    # shrunken one placed by tight_layout before the aspect applies) leaves room for the labels;
    # PillowWriter saves the whole canvas, so nothing may lie outside it.
    left, right, bottom, top = 0.75, 0.15, 0.55, 0.15  # inches
    aspect = (ymax + 0.05) / (xmax - xmin)
    width = 6.4
    height = (width - left - right) * aspect + bottom + top
    if height > 5.0:  # a tall robot on a short step: fix the height instead
        height = 5.0
        width = (height - bottom - top) / aspect + left + right
    fig, ax = plt.subplots(figsize=(width, height))
    fig.subplots_adjust(
        left=left / width, right=1 - right / width, bottom=bottom / height, top=1 - top / height
    )
    ax.axhline(0.0, color="0.3", lw=2)
    ax.fill_between([xmin, xmax], -0.05, 0.0, color="0.85")
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(-0.05, ymax)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    (hind,) = ax.plot([], [], "-", color="C0", lw=3, label="hind leg")
    (body,) = ax.plot([], [], "-", color="k", lw=4, label="body")
    (front,) = ax.plot([], [], "-", color="C3", lw=3, label="front leg")
    (hind_foot,) = ax.plot([], [], "s", color="C0", ms=7, label="hind foot")
    (front_foot,) = ax.plot([], [], "^", color="C3", ms=8, label="front foot")
    text = ax.text(0.02, 0.95, "", transform=ax.transAxes, va="top", fontsize=9)
    ax.legend(fontsize=7, loc="upper right", ncol=2)

    def draw(i):
        p = pos[i]
        hind.set_data(p[:3, 0], p[:3, 1])
        body.set_data(p[2:4, 0], p[2:4, 1])
        front.set_data(p[3:, 0], p[3:, 1])
        hind_foot.set_data([p[0, 0]], [p[0, 1]])
        front_foot.set_data([p[5, 0]], [p[5, 1]])
        text.set_text(f"t = {times[i]:.3f} s, {_PHASE_NAMES[phase[i]]}")
        return hind, body, front, hind_foot, front_foot, text

    anim = animation.FuncAnimation(fig, draw, frames=len(times), blit=False)
    path_gif = Path(path_gif)
    path_gif.parent.mkdir(parents=True, exist_ok=True)
    anim.save(path_gif, writer=animation.PillowWriter(fps=fps))
    return fig


def transverse_plot(times, xperp_linear, xperp_nonlinear, path=None, labels=None, title=None):
    """Transverse coordinates along a run: linearised prediction (solid) against the nonlinear
    simulation (dashed), one panel per component (thesis §8.3).

    Arguments:
        times: sample times [s], shape (N,).
        xperp_linear, xperp_nonlinear: shape (N,) or (N, m).
        labels: component names (default x⊥1..x⊥m).
    """
    plt = _plt()
    t = np.asarray(times, dtype=float)
    lin = np.asarray(xperp_linear, dtype=float).reshape(t.shape[0], -1)
    non = np.asarray(xperp_nonlinear, dtype=float).reshape(t.shape[0], -1)
    if lin.shape != non.shape:
        raise ValueError(f"`xperp_linear` and `xperp_nonlinear` differ in shape: {lin.shape} != {non.shape}")
    m = lin.shape[1]
    labels = labels or [rf"$x_{{\perp,{i + 1}}}$" for i in range(m)]
    ncol = 1 if m == 1 else 2
    nrow = int(np.ceil(m / ncol))
    fig, axes = plt.subplots(
        nrow, ncol, figsize=(4.0 * ncol + 0.5, 2.2 * nrow + 0.6), sharex=True, squeeze=False
    )
    for i, ax in enumerate(axes.flat):
        if i >= m:
            ax.set_visible(False)
            continue
        ax.plot(t, lin[:, i], "-", color="C0", lw=1.3, label="linearised")
        ax.plot(t, non[:, i], "--", color="C1", lw=1.3, label="nonlinear")
        ax.set_ylabel(labels[i])
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    axes.flat[0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


def tolerance_map(results_dict, path=None, title=None):
    """Survival fraction against error size, a line per controller, a panel per error direction
    (ch. 10).  (Drawn as lines rather than heat maps: with one or two directions, the laws are
    compared at a glance and the labels do not crowd.)

    Arguments:
        results_dict: {controller name: {"sizes": (n_size,), "directions": [n_dir names],
            "survival": (n_dir, n_size) fractions in [0, 1]}}.
        path: where to save the PNG (optional).
    """
    plt = _plt()
    if not results_dict:
        raise ValueError("`results_dict` is empty")
    names = list(results_dict)
    entries = {}
    for name in names:
        entry = results_dict[name]
        surv = np.asarray(entry["survival"], dtype=float)
        sizes = np.asarray(entry["sizes"], dtype=float)
        dirs = list(entry["directions"])
        if surv.shape != (len(dirs), len(sizes)):
            raise ValueError(
                f"`survival` of {name!r} must have shape ({len(dirs)}, {len(sizes)}), got {surv.shape}"
            )
        entries[name] = (sizes, dirs, surv)
    directions = list(dict.fromkeys(d for _, dirs, _ in entries.values() for d in dirs))
    fig, axes = plt.subplots(
        1, len(directions), figsize=(5.2 * len(directions) + 1.0, 3.6), squeeze=False, sharey=True
    )
    markers = "osD^vP*X"
    for ax, direction in zip(axes[0], directions, strict=True):
        for i, (name, (sizes, dirs, surv)) in enumerate(entries.items()):
            if direction not in dirs:
                continue
            # Small vertical offsets keep coinciding lines (all survive / all fall) apart.
            offset = 0.012 * (i - (len(entries) - 1) / 2)
            ax.plot(
                sizes,
                surv[dirs.index(direction)] + offset,
                marker=markers[i % len(markers)],
                ms=5,
                lw=1.4,
                label=name,
            )
        ax.set_xlabel(f"|error| in {direction} [rad or rad/s]")
        ax.set_ylim(-0.06, 1.06)
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("survival fraction (both signs)")
    axes[0, -1].legend(fontsize=8, loc="upper right", frameon=True)  # large errors: all at 0
    if title:
        fig.suptitle(title, fontsize=10)
    return save_figure(fig, path)


_AXIS_LABELS = {"thetadot": "θ̇0 error [rad/s]", "theta": "θ0 error [rad]", "floor": "floor step [mm]"}


_VERDICT_TAGS = {
    "fell": "F",
    "knee_or_hip_on_floor": "K",
    "stance_lost": "L",
    "slipped": "S",
    "no_impact": "NI",
    "no_stop": "NS",
    "step_limit": "SL",
    "foot_through_floor": "FT",
    "solver_failure": "SF",
    "singular": "SG",
    "invalid_input": "IN",
}


def _axis_label(name):
    return _AXIS_LABELS.get(name, f"{name} error [{'rad/s' if name.startswith('d') else 'rad'}]")


def survival_map(result: dict, path=None, title=None):
    """The basin of a closed loop on a grid (:func:`semiquad_jax.control.robustness.measure`):
    survived, or fell in phase 1–4 of the cycle (colour) with the verdict's tag as a label
    (F fell, K knee or hip on the floor, L stance foot lost, S slipped, NI no impact, NS no stop,
    SL step limit, FT foot through the floor, SF solver failure).

    A 2-D grid is drawn as a map (first axis horizontal), a 1-D grid as a strip; a grid of more
    axes is an error (slice it first).  Floor heights are shown in mm.
    """
    plt = _plt()
    from matplotlib.colors import ListedColormap

    names = list(result["axes"])
    if not 1 <= len(names) <= 2:
        raise ValueError(f"`result` must have a 1-D or 2-D grid to draw, got axes {names}")
    shape = [len(result["axes"][n]) for n in names]
    points = result["points"]
    cell = np.array([0 if p["survived"] else 1 + (p["failed_phase"] - 1) % 4 for p in points]).reshape(shape)
    tags = [_VERDICT_TAGS.get(p["verdict"], "?") for p in points]
    labels = np.array(["" if p["survived"] else t for p, t in zip(points, tags, strict=True)]).reshape(shape)
    if len(names) == 1:
        cell, labels, names = cell[:, None], labels[:, None], names + [None]
    scale = {n: (1000.0 if n == "floor" else 1.0) for n in names}
    xs = np.asarray(result["axes"][names[0]]) * scale[names[0]]
    ys = np.asarray(result["axes"][names[1]]) * scale[names[1]] if names[1] else np.array([0.0])
    colours = ["#4caf50", "#d32f2f", "#f57c00", "#7b1fa2", "#1565c0"]
    fig, ax = plt.subplots(figsize=(6.4, 4.2 if names[1] else 2.0))

    def edges(v):
        if len(v) == 1:
            return np.array([v[0] - 0.5, v[0] + 0.5])
        mid = 0.5 * (v[1:] + v[:-1])
        return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])

    ax.pcolormesh(
        edges(xs), edges(ys), cell.T, cmap=ListedColormap(colours), vmin=-0.5, vmax=4.5, edgecolors="white"
    )
    for i, x in enumerate(xs):
        for j, y in enumerate(ys):
            if labels[i, j]:
                ax.text(x, y, labels[i, j], ha="center", va="center", fontsize=6, color="white")
    ax.set_xlabel(_axis_label(names[0]))
    if names[1]:
        ax.set_ylabel(_axis_label(names[1]))
    else:
        ax.set_yticks([])
    from matplotlib.patches import Patch

    legend = [Patch(color=colours[0], label="survived")] + [
        Patch(color=colours[k], label=f"fell in phase {k}") for k in range(1, 5)
    ]
    ax.legend(handles=legend, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False)
    counts = ", ".join(
        f"{_VERDICT_TAGS.get(k, '?')} {k} {n}"
        for k, n in sorted(result.get("verdict_counts", {}).items())
        if k != "survived"
    )
    ax.set_title(
        title
        or f"survival over {result['cycles']} cycles: {100 * result['surviving_fraction']:.0f} % of the grid"
        + (f"\n({counts})" if counts else ""),
        fontsize=9,
    )
    return save_figure(fig, path)
