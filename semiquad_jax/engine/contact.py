"""Foot contact forces read from MuJoCo, and a debounced contact flag.

Stiff contact chatters for a few milliseconds at touchdown and an impact spreads over 1–3 ms
(docs/model.md §13), so a phase switch on the first contact sample would flip the stance label back
and forth.  :class:`Debounced` turns the raw flag "normal force above a threshold" into a state
that changes only after the raw flag has held its new value for a hold time; it remembers when
the change began (the onset), which is the time reported as the touchdown or lift-off.
"""

from __future__ import annotations

import numpy as np

__all__ = ["FootForces", "foot_forces", "Debounced"]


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
    normal = dict.fromkeys(foot_geoms, 0.0)
    tangential = dict.fromkeys(foot_geoms, 0.0)
    by_id = {gid: name for name, gid in foot_geoms.items()}
    for i in range(data.ncon):
        con = data.contact[i]
        name = by_id.get(con.geom1, by_id.get(con.geom2))
        if name is None:
            continue
        mujoco.mj_contactForce(model, data, i, buffer)
        normal[name] += buffer[0]
        tangential[name] = float(np.hypot(tangential[name], np.hypot(buffer[1], buffer[2])))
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
