"""Ahead-of-time artifacts: a jitted function exported once (`jax.export`) and reloaded by later runs.

The persistent compilation cache spares the XLA compile, but not the tracing: a command that
simulates one gait spends most of a warm run re-tracing diffrax.  :func:`exported_call` stores
the traced and lowered function (StableHLO, `jax.export.serialize`) in the compilation cache
directory and calls the stored artifact on later runs, whose compile the persistent cache then
serves.  The artifact is keyed by the function's name and static settings, the argument shapes,
the JAX version and a hash of this package's source files, so any code change re-exports.
Anything that fails on the way (no cache directory, a function `jax.export` cannot serialise,
an unreadable file) falls back to `jax.jit` silently: the artifacts are an optimisation only.
"""

from __future__ import annotations

import functools
import hashlib
import os
import re
from pathlib import Path

import jax

__all__ = ["exported_call"]


@functools.lru_cache(maxsize=1)
def _source_hash() -> str:
    digest = hashlib.sha256()
    root = Path(__file__).resolve().parent
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def _artifact_path(name: str, static_key, args) -> Path | None:
    cache = jax.config.jax_compilation_cache_dir
    if not cache:
        return None
    shapes = [(tuple(a.shape), str(a.dtype)) for a in jax.tree_util.tree_leaves(args)]
    key = repr((name, static_key, shapes, jax.__version__, jax.default_backend(), _source_hash()))
    digest = hashlib.sha256(key.encode()).hexdigest()[:32]
    return Path(cache) / "semiquad_export" / f"{name}-{digest}.bin"


def _export(fn, args):
    """`jax.export.export` that allows the LAPACK custom calls the solvers lower to (lineax's QR
    in the event root finds): the artifact is only reused by the same JAX version (its key), so
    their lack of a cross-version guarantee does not matter."""
    from jax import export

    disabled: list = []
    for _ in range(8):
        try:
            return export.export(jax.jit(fn), disabled_checks=disabled)(*args)
        except ValueError as err:
            targets = set(re.findall(r"custom_call @(\w+)\(", str(err)))
            new = [export.DisabledSafetyCheck.custom_call(t) for t in sorted(targets)]
            if "custom calls" not in str(err) or not new:
                raise
            disabled += new
    raise ValueError("too many custom-call targets to export")


def exported_call(name: str, fn, args: tuple, static_key=None):
    """`jax.jit(fn)(*args)`, through a stored `jax.export` artifact where one exists (else one is
    written).  `args`: a tuple of arrays (or tuples/dicts of arrays); `fn` must return arrays in
    tuples/dicts only.  `static_key`: everything `fn` closes over that changes its result (its
    settings), as a value with a stable `repr`."""
    from jax import export

    path = _artifact_path(name, static_key, args)
    if path is None:
        return jax.jit(fn)(*args)
    exported = None
    if path.exists():
        try:
            exported = export.deserialize(bytearray(path.read_bytes()))
        except Exception:  # noqa: BLE001 - a stale or partial file: export again
            exported = None
    if exported is None:
        try:
            exported = _export(fn, args)
            data = exported.serialize()
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".{os.getpid()}.tmp")
            tmp.write_bytes(data)
            tmp.replace(path)
        except Exception:  # noqa: BLE001 - not exportable (e.g. a host callback): plain jit
            return jax.jit(fn)(*args)
    return exported.call(*args)
