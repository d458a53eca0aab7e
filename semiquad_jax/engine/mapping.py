"""The state mapping between the toolkit's (q, q̇) and MuJoCo's (qpos, qvel) (model of :mod:`.mjcf`).

With φ the body angle, h the hip and k the knee hinge angles of MuJoCo's model and S, W the stance
and swing legs (S = hind in phases 1–2, front in phases 3–4), the toolkit's relative angles are

    q = (φ + h_S + k_S + c_S,  −k_S,  −h_S,  h_W,  k_W),    c_hind = 0,  c_front = π,

(the chain read from the stance foot: shank, thigh, body, thigh, shank), and q̇ the same linear
map of the rates.  The torques follow by virtual work (τ_MuJoCo = Aᵀ B u for q = A qpos[2:]): the
stance hip and knee motors get −u2, −u1, the swing hip and knee motors u3, u4.  θ = q1 is taken in (−π/2, 3π/2], around the upright stance (0, π).  Going back,
the body's position is the hind hip, placed from the stance foot's world position by the toolkit's
kinematics (:func:`semiquad_jax.model.joint_positions`), with the stance foot at rest.
"""

from __future__ import annotations

import math

import jax
import numpy as np

from .. import model
from ..params import RobotParams

__all__ = ["STANCE_OFFSET", "toolkit_state", "mujoco_state", "mujoco_torque", "stance_of_phase"]
MOTORS = ("hind_hip", "hind_knee", "front_hip", "front_knee")  # the order of the MJCF motors

STANCE_OFFSET = {"hind": 0.0, "front": np.pi}
_QPOS = {"x": 0, "z": 1, "pitch": 2, "hind_hip": 3, "hind_knee": 4, "front_hip": 5, "front_knee": 6}


def stance_of_phase(k: int) -> str:
    """The stance leg of phase k (0..3): the hind leg in phases 1–2, the front leg in phases 3–4."""
    return "hind" if int(k) % 4 < 2 else "front"


def _other(stance: str) -> str:
    if stance not in STANCE_OFFSET:
        raise ValueError(f"`stance` must be 'hind' or 'front', got {stance!r}")
    return "front" if stance == "hind" else "hind"


def _leg_indices(stance: str) -> tuple[int, int, int, int]:
    """qpos / qvel indices of the stance hip and knee and the swing hip and knee."""
    swing = _other(stance)
    return (_QPOS[f"{stance}_hip"], _QPOS[f"{stance}_knee"], _QPOS[f"{swing}_hip"], _QPOS[f"{swing}_knee"])


_LEG_INDICES = {leg: _leg_indices(leg) for leg in STANCE_OFFSET}


def _angles_to_q(values: list, stance: str) -> list:
    """q (or q̇) from MuJoCo's qpos (or qvel) as a list (no wrapping)."""
    hs, ks, hw, kw = _LEG_INDICES[stance]
    h_s, k_s = values[hs], values[ks]
    return [values[_QPOS["pitch"]] + h_s + k_s, -k_s, -h_s, values[hw], values[kw]]


def toolkit_state(qpos, qvel, stance: str) -> tuple[np.ndarray, np.ndarray]:
    """(q, q̇) in the toolkit's coordinates for stance leg `stance` from MuJoCo's qpos, qvel (7,).

    The translational root rates are not used: the toolkit's coordinates assume the stance foot
    at rest (a slipping foot shows up as the difference between the two)."""
    if stance not in _LEG_INDICES:
        _other(stance)  # the one-line error
    q = _angles_to_q(np.asarray(qpos, dtype=float).tolist(), stance)
    q[0] = (q[0] + STANCE_OFFSET[stance] + 0.5 * math.pi) % (2 * math.pi) - 0.5 * math.pi
    return np.array(q), np.array(_angles_to_q(np.asarray(qvel, dtype=float).tolist(), stance))


def mujoco_state(params: RobotParams, q, qdot, stance: str, foot_x: float = 0.0):
    """(qpos, qvel) (7,) of MuJoCo's model for the toolkit state (q, q̇) with stance leg `stance`
    whose foot rests at world (foot_x, 0)."""
    swing = _other(stance)
    q, qdot = np.asarray(q, dtype=float), np.asarray(qdot, dtype=float)
    hip_index = 2 if stance == "hind" else 3  # the hind hip in the chain read from the stance foot
    positions, velocities = jax.jvp(lambda x: model.joint_positions(params, x), (q,), (qdot,))
    hip, hip_rate = np.asarray(positions)[hip_index], np.asarray(velocities)[hip_index]

    def angles(x, offset):
        a = np.cumsum(x)
        out = np.zeros(7)
        out[_QPOS["pitch"]] = a[2] - offset
        out[_QPOS[f"{stance}_knee"]] = -x[1]
        out[_QPOS[f"{stance}_hip"]] = -x[2]
        out[_QPOS[f"{swing}_hip"]] = x[3]
        out[_QPOS[f"{swing}_knee"]] = x[4]
        return out

    qpos = angles(q, STANCE_OFFSET[stance])
    qpos[:2] = hip + np.array([foot_x, 0.0])
    qvel = angles(qdot, 0.0)
    qvel[:2] = hip_rate
    return qpos, qvel


def _torque_matrix(stance: str) -> np.ndarray:
    """The (4, 4) map of the toolkit's torques u on q2..q5 → MuJoCo's motor controls (MOTORS order)."""
    swing = _other(stance)
    sign_of = {
        f"{stance}_knee": (0, -1.0),
        f"{stance}_hip": (1, -1.0),
        f"{swing}_hip": (2, 1.0),
        f"{swing}_knee": (3, 1.0),
    }
    t = np.zeros((4, 4))
    for row, motor in enumerate(MOTORS):
        column, sign = sign_of[motor]
        t[row, column] = sign
    return t


_TO_CTRL = {leg: _torque_matrix(leg) for leg in STANCE_OFFSET}


def mujoco_torque(u, stance: str) -> np.ndarray:
    """MuJoCo motor controls (order of MOTORS) for the toolkit's torques u on q2..q5 (stance `stance`)."""
    if stance not in _TO_CTRL:
        _other(stance)
    return _TO_CTRL[stance] @ np.asarray(u, dtype=float)
