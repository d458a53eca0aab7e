"""Foot contact forces read from MuJoCo, and a debounced contact flag.

Stiff contact chatters for a few milliseconds at touchdown and an impact spreads over 1–3 ms
(docs/model.md §13), so a phase switch on the first contact sample would flip the stance label back
and forth.  :class:`Debounced` turns the raw flag "normal force above a threshold" into a state
that changes only after the raw flag has held its new value for a hold time; it remembers when
the change began (the onset), which is the time reported as the touchdown or lift-off.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["FootForces", "foot_forces", "FootSensor", "Debounced"]


class FootForces:
    """Per foot geom id: the normal force [N] and the tangential force magnitude [N] on the foot."""

    __slots__ = ("normal", "tangential")

    def __init__(self, normal: dict, tangential: dict):
        self.normal = normal
        self.tangential = tangential


def foot_forces(mujoco, model, data, foot_geoms: dict, buffer: np.ndarray) -> FootForces:
    """Sum the contact forces of each foot (`foot_geoms`: name → geom id) over MuJoCo's contacts.

    mj_contactForce gives the force in the contact frame (normal first, then the two tangential
    directions); the foot's normal is the floor's, so the normal component is the push of the floor.
    """
    return FootSensor(mujoco, model, data, foot_geoms, buffer)()


class FootSensor:
    """:func:`foot_forces` for one (model, data), its lookups made once (a walk reads it after
    every control period)."""

    def __init__(self, mujoco, model, data, foot_geoms: dict, buffer: np.ndarray | None = None):
        self.contact_force, self.model, self.data = mujoco.mj_contactForce, model, data
        self.names = tuple(foot_geoms)
        self.by_id = {gid: name for name, gid in foot_geoms.items()}
        self.buffer = np.zeros(6) if buffer is None else buffer

    def __call__(self) -> FootForces:
        normal = dict.fromkeys(self.names, 0.0)
        tangential = dict.fromkeys(self.names, 0.0)
        data, buffer, by_id = self.data, self.buffer, self.by_id
        n = data.ncon
        if n:
            contact = data.contact
            for i, (g1, g2) in enumerate(zip(contact.geom1.tolist(), contact.geom2.tolist(), strict=True)):
                name = by_id.get(g1, by_id.get(g2))
                if name is None:
                    continue
                self.contact_force(self.model, data, i, buffer)
                f_n, f_1, f_2 = buffer[:3].tolist()
                normal[name] += f_n
                tangential[name] = math.hypot(tangential[name], f_1, f_2)
        return FootForces(normal, tangential)


class Debounced:
    """A contact flag that changes after the raw flag held its new value for `hold` seconds.

    Attributes:
        on: the debounced state.
        onset: time at which the raw flag first took the current debounced value.
    """

    __slots__ = ("on", "onset", "_pending", "_hold")

    def __init__(self, on: bool, hold: float, t: float = 0.0):
        if not hold >= 0:
            raise ValueError(f"`hold` must be >= 0 s, got {hold}")
        self.on = bool(on)
        self.onset = float(t)
        self._pending = None  # time at which the raw flag started to differ from `on`
        self._hold = float(hold)

    def update(self, raw: bool, t: float) -> bool:
        """Feed the raw flag at time t; returns True when the debounced state changed."""
        if raw == self.on:
            self._pending = None
            return False
        if self._pending is None:
            self._pending = t
        if t - self._pending >= self._hold - 1e-12:
            self.on, self.onset, self._pending = raw, self._pending, None
            return True
        return False

    @property
    def pending_since(self):
        """Start of a raw change not yet confirmed (None when there is none)."""
        return self._pending
