"""The controller's jitted kernels as stored executables (the artifacts of :mod:`semiquad_jax.aot`).

A warm ``semiquad control`` would otherwise trace each of its diffrax integrations (seconds each)
before JAX's persistent cache can hand it the compiled program; with the export and executable
that :func:`semiquad_jax.aot.exported_call` keeps in the compilation cache directory it loads them
and neither traces nor compiles.  :func:`stored_jit` adds two things a kernel called many times
needs: the arguments are split as `eqx.filter_jit` splits them (arrays are arguments, everything
else is part of the key), and the loaded executable is kept for the process, so that a phase of
every Riccati sweep is read, checked and loaded once.

A kernel must return arrays in tuples/dicts and must not contain host callbacks (diffrax's run-time
checks of SaveAt(ts=...) are ones: see transverse._phase_solve), which an export cannot hold; one
that cannot be exported runs as `jax.jit` of the same function.
"""

from __future__ import annotations

import functools
import os
import threading
from pathlib import Path

import equinox as eqx
import jax

from .. import aot

__all__ = ["stored_jit"]

# Executables loaded or compiled in this process, by (cache folder, name, slot); a lock each
# while one is being loaded, so that threads calling a kernel at once load it once.
_LOADED: dict = {}
_LOADING: dict = {}
# Those loaded from a file and not yet run once (a stored executable that does not run is
# compiled afresh): (path, export, input tree) by the same key.
_UNCHECKED: dict = {}


def _executable(name: str, fn, args: tuple, static_key):
    """(callable, the file it was loaded from or None): the stored executable of `fn` at `args`
    (loaded, else compiled from the stored or a new export and stored), as aot.exported_call
    finds it; `jax.jit(fn)` where it cannot be exported."""
    from jax import export

    directory = Path(jax.config.jax_compilation_cache_dir) / "semiquad_export"
    try:
        payload = aot._export_payload(name, fn, args, static_key, directory)
        exported = export.deserialize(bytearray(payload))
        in_tree = jax.tree_util.tree_structure((args, {}))
        path = directory / f"{name}-{aot._executable_key(payload)}.xla"
        compiled = aot._load(exported, in_tree, path)
        if compiled is not None:
            return compiled, (path, exported, in_tree)
        return aot._compile(exported, args, in_tree, path), None
    except Exception:  # noqa: BLE001 - not exportable: plain jit of the same function
        return jax.jit(fn), None


def stored_jit(name: str, static_key=None):
    """Decorator: `fn(*args)` through the stored artifacts, named `name`.  The arrays among the
    arguments (any pytrees) are the exported function's arguments; everything else (Python
    scalars, static fields, the tree structure) and ``static_key()`` (a callable: module settings
    the trace reads, e.g. a step limit) are part of its key.  Without a compilation cache
    directory it is ``eqx.filter_jit(fn)``."""

    def decorate(fn):
        jitted = eqx.filter_jit(fn)

        @functools.wraps(fn)
        def call(*args):
            cache = jax.config.jax_compilation_cache_dir
            # In a worker process of the pool (design.parallel) a stored executable loaded by two
            # workers at once has hung, waiting for its result (a ranking's controllers); the
            # workers jit their own (JAX's persistent cache still serves the compilation).
            if not cache or os.environ.get("SEMIQUAD_JAX_WORKER_PROCESS"):
                return jitted(*args)
            dynamic, static = eqx.partition(args, eqx.is_array)
            leaves, treedef = jax.tree_util.tree_flatten(dynamic)
            leaves = tuple(leaves)
            static_leaves, static_def = jax.tree_util.tree_flatten(static)
            key = (
                str(treedef),
                str(static_def),
                repr(static_leaves),
                None if static_key is None else static_key(),
            )
            memo = (cache, name, aot._slot(name, key, leaves))
            compiled = _LOADED.get(memo)
            if compiled is not None and memo not in _UNCHECKED:
                return compiled(*leaves)

            def flat(*xs):
                return fn(*eqx.combine(jax.tree_util.tree_unflatten(treedef, xs), static))

            with _LOADING.setdefault(memo, threading.Lock()):
                if memo not in _LOADED:
                    _LOADED[memo], loaded = _executable(name, flat, leaves, key)
                    if loaded is not None:
                        _UNCHECKED[memo] = loaded
                compiled = _LOADED[memo]
            if memo not in _UNCHECKED:
                return compiled(*leaves)
            try:  # a loaded executable's first calls: it runs, or it is compiled afresh
                out = jax.block_until_ready(compiled(*leaves))
            except jax.errors.JaxRuntimeError:
                with _LOADING[memo]:
                    if memo in _UNCHECKED:
                        path, exported, in_tree = _UNCHECKED.pop(memo)
                        path.unlink(missing_ok=True)
                        _LOADED[memo] = aot._compile(exported, leaves, in_tree, path)
                return _LOADED[memo](*leaves)
            _UNCHECKED.pop(memo, None)
            return out

        return call

    return decorate
