"""Ahead-of-time artifacts: a jitted function exported once (`jax.export`), compiled once, and
reloaded as an executable by later runs.

A command that simulates one gait (``semiquad simulate``) would otherwise spend its time tracing
diffrax (seconds) and compiling (tens of seconds) a program that does not change between runs.
:func:`exported_call` keeps two artifacts per function in the compilation cache directory
(``jax_compilation_cache_dir``, sub-folder ``semiquad_export``):

* the **export** (``NAME-SLOT.export``): the traced and lowered function, StableHLO
  (`jax.export.serialize`), zlib-compressed behind a one-line JSON header.  SLOT is a hash of the
  function's name, its static settings, the argument shapes and dtypes, the JAX version and the
  platform.  The header records the SHA-256 of every source file of this package that was loaded
  when it was traced and the versions of the libraries the trace ran through; an export whose
  files or versions differ from the current ones is stale and is traced again.  Exports built
  with the package (:func:`write_export`; ``make aot``) ship in ``semiquad_jax/data/aot``, so a
  first run on a new machine compiles but does not trace.
* the **executable** (``NAME-KEY.xla``, `jax.experimental.serialize_executable`): the compiled
  export, keyed by a hash of the export's bytes, the JAX/jaxlib versions, the platform and its
  version, the devices and ``XLA_FLAGS``.  A warm run loads it and calls it: no tracing, no
  lowering, no compile-cache look-up.

Anything that fails on the way (no cache directory, a function `jax.export` cannot serialise, an
unreadable or stale file) falls back to `jax.jit` or to re-exporting silently: the artifacts are
an optimisation only, and the program they run is the one `jax.jit(fn)` would compile.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import re
import sys
import zlib
from pathlib import Path

import jax

__all__ = ["exported_call", "write_export", "SHIPPED_DIR"]

SHIPPED_DIR = Path(__file__).resolve().parent / "data" / "aot"
"""Exports that ship with the package (searched after the cache directory's; the environment
variable ``SEMIQUAD_JAX_SHIPPED_EXPORTS`` names another folder, empty for none)."""

_ROOT = Path(__file__).resolve().parent
_MAGIC = "semiquad-export"
_FORMAT = 1
# Distributions whose code a trace runs through (besides this package): an export records their
# versions and is stale under others.
_LIBRARIES = ("jax", "jaxlib", "equinox", "diffrax", "optimistix", "lineax", "jaxtyping", "numpy")


# --------------------------------------------------------------------------- keys and headers
def _slot(name: str, static_key, args) -> str:
    leaves = jax.tree_util.tree_leaves(args)
    shapes = [(tuple(a.shape), str(a.dtype), bool(getattr(a, "weak_type", False))) for a in leaves]
    key = repr((name, static_key, shapes, jax.__version__, jax.default_backend()))
    return hashlib.sha256(key.encode()).hexdigest()[:32]


def _file_hash(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _loaded_sources() -> dict:
    """SHA-256 of every source file of this package loaded in this process (by its path
    relative to the package): a superset of the code a trace in this process ran."""
    out = {}
    for module in list(sys.modules.values()):
        file = getattr(module, "__file__", None)
        if not file:
            continue
        path = Path(file).resolve()
        if path.suffix == ".py" and path.is_relative_to(_ROOT):
            out[path.relative_to(_ROOT).as_posix()] = _file_hash(path)
    return dict(sorted(out.items()))


@functools.lru_cache(maxsize=1)
def _library_versions() -> dict:
    from importlib import metadata

    out = {}
    for dist in _LIBRARIES:
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


def _is_current(header: dict) -> bool:
    """Whether an export's recorded sources and library versions are the current ones."""
    if header.get("magic") != _MAGIC or header.get("format") != _FORMAT:
        return False
    sources = header.get("sources")
    if not isinstance(sources, dict) or not sources:
        return False
    for rel, digest in sources.items():
        path = _ROOT / rel
        if not path.is_file() or _file_hash(path) != digest:
            return False
    return header.get("libraries") == _library_versions()


def _pack(payload: bytes, sources: dict) -> bytes:
    header = {"magic": _MAGIC, "format": _FORMAT, "sources": sources, "libraries": _library_versions()}
    return json.dumps(header, sort_keys=True).encode() + b"\n" + zlib.compress(payload, 9)


def _unpack(data: bytes) -> tuple[dict, bytes]:
    head, _, body = data.partition(b"\n")
    return json.loads(head), zlib.decompress(body)


def _read_export(path: Path) -> bytes | None:
    """The serialised export stored at `path`, or None where there is none or it is stale."""
    try:
        header, payload = _unpack(path.read_bytes())
    except (OSError, ValueError, zlib.error):
        return None
    return payload if _is_current(header) else None


def _write_atomic(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    tmp.replace(path)


# --------------------------------------------------------------------------- export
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


def write_export(name: str, fn, args: tuple, static_key=None, directory: Path | str = SHIPPED_DIR) -> Path:
    """Trace and export `fn` at `args` (as :func:`exported_call` would) into `directory`, and
    return the file's path: how the shipped exports are built."""
    payload = _export(fn, args).serialize()
    path = Path(directory) / f"{name}-{_slot(name, static_key, args)}.export"
    _write_atomic(path, _pack(payload, _loaded_sources()))
    return path


def _export_payload(name: str, fn, args, static_key, directory: Path) -> bytes:
    """The serialised export of `fn` at `args`: from the cache directory, else shipped, else
    traced now (and stored in the cache directory)."""
    file = f"{name}-{_slot(name, static_key, args)}.export"
    shipped = os.environ.get("SEMIQUAD_JAX_SHIPPED_EXPORTS", str(SHIPPED_DIR))
    for folder in [directory] + ([Path(shipped)] if shipped else []):
        payload = _read_export(folder / file)
        if payload is not None:
            return payload
    payload = _export(fn, args).serialize()
    _write_atomic(directory / file, _pack(payload, _loaded_sources()))
    return payload


# --------------------------------------------------------------------------- executable
def _executable_key(payload: bytes) -> str:
    import jaxlib

    devices = jax.devices()
    client = devices[0].client
    env = (
        jax.__version__,
        jaxlib.__version__,
        client.platform,
        client.platform_version,
        [d.device_kind for d in devices],
        os.environ.get("XLA_FLAGS", ""),
    )
    digest = hashlib.sha256(payload)
    digest.update(repr(env).encode())
    return digest.hexdigest()[:32]


def _load_scipy_lapack() -> None:
    """Load scipy's ``cython_blas`` and ``cython_lapack`` extension modules (where jaxlib takes
    its LAPACK from) without ``scipy.linalg``'s ``__init__``, which imports most of scipy.linalg
    (0.3–1 s of a warm run).  They are registered under their own names in ``sys.modules``, as a
    full import would; a later ``import scipy.linalg`` imports the package as usual."""
    import importlib.util

    spec = importlib.util.find_spec("scipy")
    folder = Path(spec.origin).parent / "linalg"
    for stem in ("cython_blas", "cython_lapack"):
        name = f"scipy.linalg.{stem}"
        if name in sys.modules:
            continue
        path = next(
            p for p in folder.iterdir() if p.name.startswith(stem + ".") and p.suffix in (".so", ".pyd")
        )
        module_spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(module_spec)
        sys.modules[name] = module
        try:
            module_spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[name]
            raise


def _initialise_lapack() -> None:
    """Point jaxlib's LAPACK kernels at scipy's LAPACK.  JAX does this when it lowers a program
    with a linear solve; a loaded executable is not lowered, and calling one of its LAPACK
    kernels uninitialised crashes the process, so it is done here (an error here makes the
    caller compile instead of loading)."""
    from jax._src.lax import linalg

    if "scipy.linalg" not in sys.modules:
        try:
            _load_scipy_lapack()
        except Exception:  # noqa: BLE001 - an unusual scipy layout: its full import below
            pass
    linalg.initialize_lapack()


@contextlib.contextmanager
def _no_persistent_cache():
    """JAX's persistent compilation cache off: an executable it loads cannot be serialised again
    (jaxlib 0.10: the copy lacks its kernels, ``Function ... not found`` when run), and the
    stored executable replaces the cache entry anyway."""
    from jax.experimental.compilation_cache import compilation_cache

    enabled = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)
    compilation_cache.reset_cache()
    try:
        yield
    finally:
        jax.config.update("jax_enable_compilation_cache", enabled)
        compilation_cache.reset_cache()


def _compile(exported, args, in_tree, path: Path):
    """Compile the export (not through the persistent cache) and store the executable at `path`."""
    from jax.experimental import serialize_executable

    with _no_persistent_cache():
        compiled = jax.jit(exported.call).lower(*args).compile()
    try:
        data, tree_in, tree_out = serialize_executable.serialize(compiled)
        if tree_in == in_tree and tree_out == exported.out_tree:
            _write_atomic(path, data)
    except Exception:  # noqa: BLE001 - a backend that cannot serialise: compiled every run
        pass
    return compiled


def _load(exported, in_tree, path: Path):
    """The executable stored at `path`, or None (none there, or it does not load)."""
    from jax.experimental import serialize_executable

    if not path.exists():
        return None
    try:
        compiled = serialize_executable.deserialize_and_load(path.read_bytes(), in_tree, exported.out_tree)
        _initialise_lapack()
    except Exception:  # noqa: BLE001 - a partial or foreign file, or no LAPACK set-up: compile
        return None
    return compiled


def exported_call(name: str, fn, args: tuple, static_key=None):
    """`jax.jit(fn)(*args)`, through the stored artifacts where they exist (else they are
    written).  `args`: a tuple of arrays (or tuples/dicts of arrays); `fn` must return arrays in
    tuples/dicts only.  `static_key`: everything `fn` closes over that changes its result (its
    settings), as a value with a stable `repr`.  `fn`'s code must live in this package: an
    export records the package's source files, not the caller's."""
    from jax import export

    cache = jax.config.jax_compilation_cache_dir
    if not cache:
        return jax.jit(fn)(*args)
    args = tuple(args)
    directory = Path(cache) / "semiquad_export"
    try:
        payload = _export_payload(name, fn, args, static_key, directory)
        exported = export.deserialize(bytearray(payload))
        in_tree = jax.tree_util.tree_structure((args, {}))
        path = directory / f"{name}-{_executable_key(payload)}.xla"
        compiled = _load(exported, in_tree, path)
        if compiled is not None:
            try:
                return jax.block_until_ready(compiled(*args))
            except jax.errors.JaxRuntimeError:  # a stored executable that does not run: compile
                path.unlink(missing_ok=True)
        compiled = _compile(exported, args, in_tree, path)
    except Exception:  # noqa: BLE001 - not exportable (e.g. a host callback): plain jit
        return jax.jit(fn)(*args)
    return compiled(*args)
