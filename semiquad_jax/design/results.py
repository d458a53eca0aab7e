"""Result records of both searches: a verified member as JSON-able fields, the gait of a record,
the ranking with duplicates dropped, and the saving of the best records as gait files."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from .. import metrics
from ..gait import Gait, save_gait
from .space import DesignSpace

__all__ = ["GAIT_KEYS", "verified_fields", "gait_of_record", "same_gait", "ranked", "save_records"]

# The entries of a verification (:func:`.verify.verify`) that describe the gait, not its metrics.
GAIT_KEYS = ("points", "thetadot0", "theta_e1", "theta_e3")


def verified_fields(met: dict, j: int) -> tuple[dict, dict]:
    """Member j of a verification (:func:`.verify.verify`) as JSON-able (metrics, gait): the
    simulator's metrics, and the verified gait's points, θ̇0, θe¹, θe³."""
    skip = (*GAIT_KEYS, "secant_steps_used")
    mj = metrics.metrics_to_json({k: met[k][j] for k in met if k not in skip})
    gait = dict(
        points=np.asarray(met["points"][j]).tolist(),
        thetadot0=float(met["thetadot0"][j]),
        theta_e1=float(met["theta_e1"][j]),
        theta_e3=float(met["theta_e3"][j]),
    )
    return mj, gait


def gait_of_record(space: DesignSpace, record: dict, name: str = "") -> Gait:
    """The verified gait of a result record."""
    g = record["gait"]
    return Gait(jnp.asarray(g["points"]), g["thetadot0"], g["theta_e1"], g["theta_e3"], space.rules, name)


def same_gait(r: dict, u: dict) -> bool:
    """Whether two records are one gait: the same feasibility, and cost and cycle time equal to
    1e-6 (relative to `u`'s, absolute below 1)."""
    return (
        r["feasible"] == u["feasible"]
        and r["cost"] is not None
        and u["cost"] is not None
        and abs(r["cost"] - u["cost"]) <= 1e-6 * max(1.0, abs(u["cost"]))
        and abs(r["metrics"]["T_tot"] - u["metrics"]["T_tot"]) <= 1e-6 * max(1.0, u["metrics"]["T_tot"])
    )


def ranked(records, key: Callable) -> list[dict]:
    """`records` sorted by `key` (stable), each kept unless an earlier kept one is the same gait
    (:func:`same_gait`)."""
    out = []
    for r in sorted(records, key=key):
        if not any(same_gait(r, u) for u in out):
            out.append(r)
    return out


def save_records(
    space: DesignSpace, records, save_dir, name_of: Callable, metadata_of: Callable
) -> list[str]:
    """Each record's gait saved as ``save_dir/NAME.json`` (``name_of(record)``) with the metadata
    ``metadata_of(record)``; returns the paths (none without `save_dir`)."""
    if save_dir is None:
        return []
    Path(save_dir).mkdir(parents=True, exist_ok=True)
    saved = []
    for r in records:
        name = name_of(r)
        path = Path(save_dir) / f"{name}.json"
        save_gait(gait_of_record(space, r, name), path, metadata=metadata_of(r))
        saved.append(str(path))
    return saved
