"""A library of gaits, each with its controller, and the distance of a state to every one of them.

* :mod:`.store`: the data format (``LIB/library.json`` and the copied files), :func:`load_library`,
  :class:`Library`, :func:`add_entry` (``semiquad library add``).
* :mod:`.distance`: x⊥ of one full-model state against every gait in one vmapped call, and the
  weighted distance (:func:`distances`).
* :mod:`.supervisor`: which gait to hand the robot to, from the distances and the measured basins.
* :mod:`.plot`, :mod:`.cli`: ``semiquad library show`` (table, figure) and ``add``.

docs/library.md describes the format and the measurements.
"""

from .distance import OrbitStack, OrbitTable, distances, orbit_table, stack_orbits, table_from_model
from .store import Library, LibraryEntry, LibraryError, add_entry, load_library

__all__ = [
    "Library",
    "LibraryEntry",
    "LibraryError",
    "OrbitStack",
    "OrbitTable",
    "add_entry",
    "distances",
    "load_library",
    "orbit_table",
    "stack_orbits",
    "table_from_model",
]
