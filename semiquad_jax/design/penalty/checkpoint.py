"""Checkpoints of the penalty search (:func:`.multistart.design`): the optimiser state after every
Adam chunk in one ``.npz`` file, written atomically, and the identity of the run that a checkpoint
must match to be resumed."""

from __future__ import annotations

import dataclasses
import json
import zipfile
from pathlib import Path

import jax
import numpy as np

from ..checkpoint import CheckpointError, atomic_write
from ..problem.objective import ObjectiveWeights
from ..progress import progress

__all__ = ["run_identity", "differences", "save_checkpoint", "load_checkpoint", "resumed_state"]

_CHECKPOINT_VERSION = 1


def _jsonable(x):
    return json.loads(json.dumps(x, sort_keys=True, default=lambda v: np.asarray(v).tolist()))


def run_identity(space, objective_kind, realisable, weights, params, seed, starts, settings) -> dict:
    """What a checkpoint must match to be resumed: `fingerprint` (design space and objective),
    seed, starts and settings (all JSON-able)."""
    weights = ObjectiveWeights() if weights is None else weights
    objective = dict(
        kind=objective_kind if isinstance(objective_kind, str | dict) else repr(objective_kind),
        realisable=bool(realisable),
        weights=dataclasses.asdict(weights),
        params={f.name: getattr(params, f.name) for f in dataclasses.fields(params)},
    )
    return _jsonable(
        dict(
            fingerprint=dict(space=space.describe(), objective=objective),
            seed=int(seed),
            starts=int(starts),
            settings=dataclasses.asdict(settings),
        )
    )


def differences(saved, now, prefix="") -> list[str]:
    if isinstance(saved, dict) and isinstance(now, dict):
        out = []
        for k in sorted(set(saved) | set(now)):
            name = f"{prefix}.{k}" if prefix else str(k)
            if k not in saved or k not in now:
                out.append(f"{name} ({'only in the checkpoint' if k in saved else 'not in the checkpoint'})")
            else:
                out += differences(saved[k], now[k], name)
        return out
    if saved == now:
        return []

    def short(v):
        t = json.dumps(v)
        return t if len(t) <= 60 else t[:57] + "..."

    return [f"{prefix} (checkpoint {short(saved)}, now {short(now)})"]


def save_checkpoint(
    path: Path, identity: dict, chunk: int, n_chunks: int, starts: int, z, state, best_z, best_loss
) -> None:
    """Write the optimiser state after `chunk` Adam chunks to `path` atomically
    (:func:`..checkpoint.atomic_write`).  Batch arrays are stored without the padding rows."""
    leaves = jax.tree_util.tree_leaves(state)
    arrays = dict(
        version=np.array(_CHECKPOINT_VERSION),
        chunk=np.array(chunk),
        n_chunks=np.array(n_chunks),
        seed=np.array(identity["seed"]),
        starts=np.array(identity["starts"]),
        settings=np.array(json.dumps(identity["settings"], sort_keys=True)),
        fingerprint=np.array(json.dumps(identity["fingerprint"], sort_keys=True)),
        z=np.asarray(z)[:starts],
        best_z=np.asarray(best_z)[:starts],
        best_loss=np.asarray(best_loss)[:starts],
        adam_leaves=np.array(len(leaves)),
        **{f"adam_{i}": np.asarray(leaf)[:starts] for i, leaf in enumerate(leaves)},
    )
    atomic_write(path, lambda f: np.savez(f, **arrays))


def load_checkpoint(path) -> dict:
    """The contents of a :func:`design` checkpoint: ``chunk``, ``n_chunks`` (ints), ``z``,
    ``best_z``, ``best_loss``, ``adam_leaves`` (list, the leaves of the optax Adam state, batch
    axis first) as numpy arrays, and ``identity`` (dict: fingerprint, seed, starts, settings).

    Raises:
        CheckpointError: the file cannot be read or is not a checkpoint of this version.
    """
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
        if int(data["version"]) != _CHECKPOINT_VERSION:
            raise CheckpointError(
                f"checkpoint {path} has version {int(data['version'])}, expected {_CHECKPOINT_VERSION}"
            )
        return dict(
            chunk=int(data["chunk"]),
            n_chunks=int(data["n_chunks"]),
            z=data["z"],
            best_z=data["best_z"],
            best_loss=data["best_loss"],
            adam_leaves=[data[f"adam_{i}"] for i in range(int(data["adam_leaves"]))],
            identity=dict(
                fingerprint=json.loads(str(data["fingerprint"])),
                seed=int(data["seed"]),
                starts=int(data["starts"]),
                settings=json.loads(str(data["settings"])),
            ),
        )
    except CheckpointError:
        raise
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as err:
        raise CheckpointError(f"cannot read checkpoint {path}: {err}") from None


def resumed_state(ckpt_path: Path, identity: dict, shape: tuple, n_chunks: int) -> dict | None:
    """The checkpoint at `ckpt_path` when it matches this run (identity, z of `shape`, at most
    `n_chunks` chunks), None when there is none (a note on stderr); CheckpointError otherwise."""
    if not ckpt_path.exists():
        progress()(f"note: no checkpoint at {ckpt_path}; starting afresh")
        return None
    saved_state = load_checkpoint(ckpt_path)
    diff = differences(saved_state["identity"], identity)
    if diff:
        raise CheckpointError(f"checkpoint {ckpt_path} does not match this run: " + "; ".join(diff))
    if saved_state["z"].shape != shape or saved_state["chunk"] > n_chunks:
        raise CheckpointError(
            f"checkpoint {ckpt_path} is inconsistent: z {saved_state['z'].shape}, "
            f"chunk {saved_state['chunk']}/{saved_state['n_chunks']}; expected z {shape}, "
            f"{n_chunks} chunks"
        )
    return saved_state
