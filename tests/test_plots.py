"""Figures and experiment scripts: each plot function writes a non-empty file for a thesis-mode
gait, and ``experiments/ch06_orders.py --quick`` runs end to end and writes its JSON."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from semiquad_jax import cli, plots  # noqa: E402
from semiquad_jax.gait import thesis_gait  # noqa: E402
from semiquad_jax.hybrid import SimConfig, simulate_reduced  # noqa: E402
from semiquad_jax.params import RobotParams  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG"


@pytest.fixture(scope="module")
def sol():
    cli._enable_cache()  # shared with the experiment subprocess below
    s = simulate_reduced(thesis_gait("2_velocity_small"), config=SimConfig.thesis())
    assert int(s.status) == 0
    return s


def _fake_full(sol):
    """A FullSolution-shaped record built from the nominal cycle (two cycles), so that the
    overlay path is exercised without compiling the full-order simulator."""
    tr = plots._jitted_trajectory()(sol, RobotParams())
    x = np.concatenate([np.asarray(tr["q"]), np.asarray(tr["qdot"])], axis=-1)
    dur = np.asarray(sol.phases.duration)
    return SimpleNamespace(
        duration=np.tile(dur, 2),
        t_grid=np.tile(np.asarray(sol.phases.t_grid), (2, 1)),
        x_grid=np.tile(x, (2, 1, 1)),
        u_grid=np.tile(np.asarray(tr["torque"]), (2, 1, 1)),
        x_start=np.tile(x[:, 0], (2, 1)),
        x_end=np.tile(x[:, -1], (2, 1)),
        x_final=x[0, 0],
        failed_phase=0,
    )


def _png(path: Path):
    assert path.exists() and path.stat().st_size > 1000
    assert path.read_bytes()[:4] == PNG_MAGIC


def test_phase_portrait(sol, tmp_path):
    fig = plots.phase_portrait([sol, _fake_full(sol)], ["reduced", "full"], path=tmp_path / "pp.png")
    _png(tmp_path / "pp.png")
    ax = fig.axes[0]
    assert "[rad]" in ax.get_xlabel() and "[rad/s]" in ax.get_ylabel()
    # 4 phases + 2 dashed impacts per reduced cycle are drawn.
    assert sum(line.get_linestyle() == "--" for line in ax.lines) >= 2


def test_phase_portrait_rejects_bad_labels(sol):
    with pytest.raises(ValueError, match="labels"):
        plots.phase_portrait([sol], ["a", "b"])


def test_joint_trajectories_and_torques(sol, tmp_path):
    plots.joint_trajectories(sol, path=tmp_path / "q.png")
    plots.joint_trajectories(sol, _fake_full(sol), path=tmp_path / "q_full.png")
    fig = plots.torques(sol, _fake_full(sol), limit=40, path=tmp_path / "tau.png")
    for name in ("q.png", "q_full.png", "tau.png"):
        _png(tmp_path / name)
    assert len(fig.axes) == 4 and all("[N m]" in ax.get_ylabel() for ax in fig.axes)


def test_stick_animation(sol, tmp_path):
    fig = plots.stick_animation(sol, tmp_path / "walk.gif", frames=8)
    data = (tmp_path / "walk.gif").read_bytes()
    assert data[:3] == b"GIF" and len(data) > 1000
    # Both axis labels lie inside the saved canvas (the y label used to be clipped).
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    width, height = fig.canvas.get_width_height()
    ax = fig.axes[0]
    for label in (ax.yaxis.label, ax.xaxis.label):
        box = label.get_window_extent(renderer)
        assert box.x0 >= 0 and box.y0 >= 0 and box.x1 <= width and box.y1 <= height


def test_stick_frames_walk_forward(sol):
    _, pos, phase = plots._stick_frames(sol, None, 40)
    # The hind foot (index 0 after reordering) is at the origin in phases 1/2 and the front foot
    # (index 5) stays on the landing point in phases 3/4: the robot advances.
    assert np.allclose(pos[phase < 2, 0], 0.0, atol=1e-12)
    assert np.all(pos[phase >= 2, 5, 0] > 0.0)
    assert np.allclose(pos[phase >= 2, 5, 1], 0.0, atol=1e-12)


def test_transverse_and_tolerance(tmp_path):
    t = np.linspace(0, 1, 50)
    lin = np.stack([np.sin(t), np.cos(t), t], axis=1)
    plots.transverse_plot(t, lin, lin + 0.01, path=tmp_path / "tr.png")
    res = {
        name: dict(sizes=[0.01, 0.1, 0.5], directions=["thetadot", "q2"], survival=np.random.rand(2, 3))
        for name in ("constant", "LQR", "SDP")
    }
    fig = plots.tolerance_map(res, path=tmp_path / "tol.png")
    # A panel per direction, a line per law.
    assert len(fig.axes) == 2 and all(len(ax.lines) == 3 for ax in fig.axes)
    assert [t.get_text() for t in fig.axes[1].get_legend().get_texts()] == ["constant", "LQR", "SDP"]
    _png(tmp_path / "tr.png")
    _png(tmp_path / "tol.png")
    with pytest.raises(ValueError, match="survival"):
        plots.tolerance_map({"x": dict(sizes=[1], directions=["a"], survival=[[1, 2]])})


@pytest.mark.slow  # the experiment script in a new process, its simulators compiled there: ~30 s cold
def test_ch06_quick_writes_json(sol, tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
    proc = subprocess.run(
        [sys.executable, str(ROOT / "experiments" / "ch06_orders.py"), "--quick", "--out", str(tmp_path)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    data = json.loads((tmp_path / "ch06_orders.json").read_text())
    thesis = {r["id"]: r for r in data["runs"]["thesis"]}
    # Thesis-mode reproduction of the published cycle times (docs/model.md §4: within 2%).
    assert thesis["2_velocity_small"]["status"] == "ok"
    assert abs(thesis["2_velocity_small"]["T_tot_relative_error"]) < 0.02
    assert (tmp_path / "ch06_phase_portraits_thesis.png").stat().st_size > 1000
