"""Video of a MuJoCo walk: MuJoCo's own renderer when an OpenGL context can be had (headless with
``MUJOCO_GL=egl``, Mesa's software EGL), otherwise a stick figure drawn from MuJoCo's states."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

__all__ = ["save_video"]


def _frame_indices(times: np.ndarray, fps: float, max_seconds: float | None) -> np.ndarray:
    end = times[-1] if max_seconds is None else min(times[-1], times[0] + max_seconds)
    wanted = np.arange(times[0], end, 1.0 / fps)
    return np.clip(np.searchsorted(times, wanted), 0, times.size - 1)


def _render_mujoco(mj_model, qpos, size):
    import mujoco

    data = mujoco.MjData(mj_model)
    renderer = mujoco.Renderer(mj_model, size[1], size[0])
    camera = mujoco.MjvCamera()
    camera.azimuth, camera.elevation, camera.distance = 90.0, -4.0, 0.95
    frames = []
    for qp in qpos:
        data.qpos[:] = qp
        mujoco.mj_kinematics(mj_model, data)
        camera.lookat[:] = [qp[0] + 0.19, 0.0, 0.15]
        renderer.update_scene(data, camera=camera)
        frames.append(renderer.render().copy())
    renderer.close()
    return frames


def _render_sticks(mj_model, qpos, size):
    """Stick figures (hind leg blue, body black, front leg red) from MuJoCo's site positions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import mujoco

    data = mujoco.MjData(mj_model)
    names = ["hind_foot", "hind_knee", "hind_hip", "front_hip", "front_knee", "front_foot"]
    ids = [data.site(f"{n}_site").id for n in names]
    fig, ax = plt.subplots(figsize=(size[0] / 100, size[1] / 100), dpi=100)
    frames = []
    for qp in qpos:
        data.qpos[:] = qp
        mujoco.mj_kinematics(mj_model, data)
        p = np.array([data.site_xpos[i][[0, 2]] for i in ids])
        ax.clear()
        ax.axhline(0.0, color="0.3", lw=2)
        ax.plot(p[:3, 0], p[:3, 1], "-", color="C0", lw=3)
        ax.plot(p[2:4, 0], p[2:4, 1], "-", color="k", lw=4)
        ax.plot(p[3:, 0], p[3:, 1], "-", color="C3", lw=3)
        ax.set_xlim(qp[0] - 0.35, qp[0] + 0.75)
        ax.set_ylim(-0.05, 0.45)
        ax.set_aspect("equal")
        ax.axis("off")
        fig.canvas.draw()
        frames.append(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())
    plt.close(fig)
    return frames


def save_video(
    mj_model, trace: dict, path, fps: float = 10.0, size=(288, 180), max_seconds=None, renderer: str = "auto"
) -> str:
    """Write the walk `trace` (t, qpos samples of :func:`.walk.walk`) as a GIF or MP4.

    Arguments:
        mj_model: the MuJoCo model that was walked.
        path: output file, .gif (Pillow) or .mp4 (imageio-ffmpeg or matplotlib's ffmpeg writer).
        fps: frames per second (real time), > 0; size: (width, height) [px].
        max_seconds: only the first this many simulated seconds (None: all).
        renderer: "mujoco", "sticks" or "auto" (MuJoCo's renderer, the stick figure if it fails).

    Returns:
        The renderer used ("mujoco" or "sticks").
    """
    path = Path(path)
    if path.suffix.lower() not in (".gif", ".mp4"):
        raise ValueError(f"video `path` must end in .gif or .mp4, got {path.name!r}")
    if not fps > 0:
        raise ValueError(f"`fps` must be > 0, got {fps}")
    if renderer not in ("auto", "mujoco", "sticks"):
        raise ValueError(f"`renderer` must be auto, mujoco or sticks, got {renderer!r}")
    times, qpos = np.asarray(trace["t"]), np.asarray(trace["qpos"])
    qpos = qpos[_frame_indices(times, fps, max_seconds)]
    used = "sticks"
    frames = None
    if renderer in ("auto", "mujoco"):
        os.environ.setdefault("MUJOCO_GL", "egl")
        try:
            frames, used = _render_mujoco(mj_model, qpos, size), "mujoco"
        except Exception:  # noqa: BLE001 - no GL context here: fall back to the stick figure
            if renderer == "mujoco":
                raise
    if frames is None:
        frames = _render_sticks(mj_model, qpos, size)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        from PIL import Image

        images = [Image.fromarray(f).quantize(colors=64, method=Image.Quantize.MEDIANCUT) for f in frames]
        images[0].save(
            path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0, optimize=True
        )
    else:
        _write_mp4(frames, path, fps)
    return used


def _write_mp4(frames, path, fps):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import animation

    h, w = frames[0].shape[:2]
    fig = plt.figure(figsize=(w / 100, h / 100), dpi=100)
    ax = fig.add_axes([0, 0, 1, 1])
    ax.axis("off")
    image = ax.imshow(frames[0])
    anim = animation.FuncAnimation(fig, lambda i: (image.set_data(frames[i]),), frames=len(frames))
    anim.save(path, writer=animation.FFMpegWriter(fps=fps))
    plt.close(fig)
