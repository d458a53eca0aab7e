"""MuJoCo as an independent judge of walking (issue 13).

* :func:`mjcf_xml`, :func:`build_model`, :class:`ContactSettings` — the planar MJCF model.
* :func:`toolkit_state`, :func:`mujoco_state`, :func:`mujoco_torque` — the state mapping.
* :func:`walk`, :class:`WalkSettings` — a toolkit torque law driving MuJoCo, with contact events.
* :func:`mujoco_walk` — the same from a gait and a controller file (the ``semiquad mujoco`` command).
* :func:`walk_batch` — many walks of one gait and law in worker processes (``robustness --mujoco``).

The package is named ``engine`` so that it does not shadow the ``mujoco`` package.
"""

from .batch import walk_batch as walk_batch
from .batch import walk_grid as walk_grid
from .mapping import mujoco_state as mujoco_state
from .mapping import mujoco_torque as mujoco_torque
from .mapping import toolkit_state as toolkit_state
from .mjcf import ContactSettings as ContactSettings
from .mjcf import FloorStep as FloorStep
from .mjcf import build_model as build_model
from .mjcf import mjcf_xml as mjcf_xml
from .run import mujoco_walk as mujoco_walk
from .walk import WalkSettings as WalkSettings
from .walk import walk as walk
