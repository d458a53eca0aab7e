"""A gait library on disk: gaits with their controllers, indexed by ``LIB/library.json``.

Layout (every path in the index relative to LIB)::

    LIB/library.json                 the index (FORMAT), one entry per gait
    LIB/gaits/ID.json                the gait (our gait format, its metadata kept)
    LIB/controllers/ID/controller.json   its controller (`semiquad control … --out`), summary.txt

The index holds what the library is for (impact mode, the robot's parameters and their hash) and
per entry what a supervisor or a user choosing a gait needs without opening the files: the id,
step length, speed, T_tot, cost of transport (positive work), the controller's polished θ̇0, the
Bezier degree, the transverse model's samples per phase, the robot-parameter hash, the basin
half-widths where the gait came with a robustness block (``semiquad robustness`` or issue 32's
``robustness`` block in the gait's metadata or the controller), and the two file paths.

:func:`load_library` reads the index; each entry's gait and controller are read on first use
(:class:`LibraryEntry`).  A bad entry (a file missing or unreadable, another impact mode or robot)
is marked broken with the reason and blocks no other; a bad index is a :class:`LibraryError`.
:func:`add_entry` is ``semiquad library add``.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import re
import shutil
from pathlib import Path

import numpy as np

__all__ = [
    "FORMAT",
    "INDEX",
    "LibraryError",
    "LibraryEntry",
    "Library",
    "load_library",
    "add_entry",
    "params_record",
    "params_hash",
    "basin_from_block",
]

FORMAT = "semiquad_jax.library/1"
INDEX = "library.json"
ID_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,99}$")
ENTRY_KEYS = ("id", "gait", "controller", "impact", "robot_params_hash")


class LibraryError(ValueError):
    """A library, its index or one of its entries cannot be used (the message names the file or
    the argument)."""


def params_record(params=None) -> dict:
    """The robot's parameters as JSON (lists of floats), the default RobotParams when None."""
    from ..params import RobotParams

    params = RobotParams() if params is None else params
    out = {}
    for field in dataclasses.fields(params):
        v = np.asarray(getattr(params, field.name), dtype=float)
        out[field.name] = v.tolist()
    return out


def params_hash(record: dict) -> str:
    """A short hash of a parameter record (sha256 of its canonical JSON, values to 12 significant
    digits so that a float's last bit does not make another robot)."""
    canon = {k: np.round(np.asarray(v, dtype=float), 12).tolist() for k, v in sorted(record.items())}
    return hashlib.sha256(json.dumps(canon, sort_keys=True).encode()).hexdigest()[:16]


def basin_from_block(block, where: str) -> dict | None:
    """The basin of a robustness block: ``{"half_widths": {axis: {minus, plus, minus_bounded,
    plus_bounded}}, "law", "cycles", "surviving_fraction"}`` (None for no block).

    Raises:
        LibraryError: naming `where`, when the block has no half-widths of that form.
    """
    if block is None:
        return None
    hw = block.get("half_widths") if isinstance(block, dict) else None
    if not isinstance(hw, dict) or not hw:
        raise LibraryError(f"{where}: the robustness block has no `half_widths` per axis")
    out = {}
    for axis, entry in hw.items():
        try:
            out[str(axis)] = {
                "minus": None if entry.get("minus") is None else float(entry["minus"]),
                "plus": None if entry.get("plus") is None else float(entry["plus"]),
                "minus_bounded": bool(entry.get("minus_bounded", True)),
                "plus_bounded": bool(entry.get("plus_bounded", True)),
            }
        except (AttributeError, TypeError, ValueError):
            raise LibraryError(f"{where}: half-width of axis {axis!r} is not {{minus, plus}}") from None
    extra = {k: block.get(k) for k in ("law", "cycles", "surviving_fraction", "weights") if k in block}
    return {"half_widths": out, **extra}


def _read_json(path: Path, what: str):
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise LibraryError(f"{what} not found: {path}") from None
    except (OSError, UnicodeDecodeError) as err:
        raise LibraryError(f"cannot read {what} {path}: {err}") from None
    except json.JSONDecodeError as err:
        raise LibraryError(f"{what} {path} is not valid JSON: {err}") from None


def _inside(root: Path, rel) -> Path:
    """LIB/rel, refusing a path that is absolute or leaves LIB."""
    if not isinstance(rel, str) or not rel:
        raise LibraryError(f"path {rel!r} is not a relative path")
    path = (root / rel).resolve()
    if Path(rel).is_absolute() or root.resolve() not in (path, *path.parents):
        raise LibraryError(f"path {rel!r} leaves the library")
    return path


@dataclasses.dataclass
class LibraryEntry:
    """One gait of a library: its index record, and its files read on first use.

    Attributes:
        library: the library's directory.
        record: the index entry (a dict).
        error: why the entry cannot be used (None when it can).
    """

    library: Path
    record: dict
    error: str | None = None

    @property
    def id(self) -> str:
        return str(self.record.get("id", "?"))

    @property
    def ok(self) -> bool:
        return self.error is None

    @property
    def gait_file(self) -> Path:
        return _inside(self.library, self.record["gait"])

    @property
    def controller_dir(self) -> Path:
        return _inside(self.library, self.record["controller"])

    def _require(self):
        if self.error is not None:
            raise LibraryError(f"library entry {self.id!r} is broken: {self.error}")

    @functools.cached_property
    def controller(self):
        """(data, TransverseModel, gains) of the entry's controller (control.controller.load_controller)."""
        from ..control.controller import ControllerError, load_controller

        self._require()
        try:
            data, tm, gains = load_controller(self.controller_dir)
        except (ControllerError, KeyError, TypeError, ValueError) as err:
            self.error = f"controller: {err}"
            raise LibraryError(f"library entry {self.id!r}: {self.error}") from None
        if data.get("impact") != self.record.get("impact"):
            self.error = (
                f"controller {self.controller_dir}: impact {data.get('impact')!r} differs from the index's"
            )
            raise LibraryError(f"library entry {self.id!r}: {self.error}")
        return data, tm, gains

    @functools.cached_property
    def gait(self):
        """The gait at the controller's polished θ̇0 (the periodic orbit the controller stabilises)."""
        import jax.numpy as jnp

        from ..gait import load_gait

        self._require()
        try:
            gait = load_gait(self.gait_file)
        except (ValueError, KeyError, TypeError) as err:
            self.error = f"gait: {err}"
            raise LibraryError(f"library entry {self.id!r}: {self.error}") from None
        return dataclasses.replace(gait, thetadot0=jnp.asarray(float(self.record["thetadot0"])))

    @property
    def table(self):
        """The orbit's :class:`~.distance.OrbitTable` (from the controller's transverse model)."""
        from .distance import table_from_model

        return table_from_model(self.controller[1])

    @property
    def weights(self) -> np.ndarray:
        """The controller's Q (9, 9): the default weights of the distance."""
        data = self.controller[0]
        try:
            q = np.asarray(data["weights"]["q"], dtype=float)
        except (KeyError, TypeError, ValueError):
            q = None
        if q is None or q.shape != (9, 9):
            self.error = f"controller {self.controller_dir}: no 9 x 9 `weights.q`"
            raise LibraryError(f"library entry {self.id!r}: {self.error}")
        return q

    def check(self) -> bool:
        """Read both files (the gait, the controller and its weights); False, with `error` set, if
        one fails."""
        if self.error is not None:
            return False
        try:
            self.gait  # noqa: B018 - read for its check
            self.weights  # noqa: B018
        except LibraryError:
            return False
        return True


class Library:
    """A gait library read from ``LIB/library.json`` (:func:`load_library`).

    Attributes:
        root: the directory LIB.
        impact: the impact mode of every gait ("rigid" or "thesis").
        robot_params: the robot's parameters (params_record) and `robot_params_hash` their hash.
        entries: every entry of the index, broken ones included (:class:`LibraryEntry`).
    """

    def __init__(self, root: Path, index: dict, entries: list[LibraryEntry]):
        self.root = root
        self.index = index
        self.impact = index["impact"]
        self.robot_params = index["robot_params"]
        self.robot_params_hash = index["robot_params_hash"]
        self.entries = entries

    def __len__(self) -> int:
        return len(self.entries)

    def __iter__(self):
        return iter(self.entries)

    def __getitem__(self, key) -> LibraryEntry:
        if isinstance(key, int):
            return self.entries[key]
        for e in self.entries:
            if e.id == key:
                return e
        raise KeyError(f"no entry {key!r} in library {self.root}; ids: {[e.id for e in self.entries]}")

    @property
    def ids(self) -> list[str]:
        return [e.id for e in self.entries]

    @property
    def usable(self) -> list[LibraryEntry]:
        """The entries not (yet) found broken."""
        return [e for e in self.entries if e.ok]

    @property
    def broken(self) -> list[LibraryEntry]:
        return [e for e in self.entries if not e.ok]

    def check(self) -> list[LibraryEntry]:
        """Read every entry's files; returns the broken entries (each with its `error`)."""
        for e in self.entries:
            e.check()
        return self.broken

    def stack(self, ids=None, weights=None):
        """The :class:`~.distance.OrbitStack` of the entries `ids` (default every usable one; an
        entry whose files fail on reading is marked broken and left out), with the distance weights
        `weights` (default each controller's Q; see distance.check_weights).

        Raises:
            LibraryError: no usable entry, or an entry of `ids` that is broken or absent.
        """
        from .distance import stack_orbits

        if ids is None:
            chosen = [e for e in self.usable if e.check()]
        else:
            chosen = [self[i] if isinstance(i, str) else self.entries[i] for i in ids]
            for e in chosen:
                if not e.check():
                    raise LibraryError(f"library entry {e.id!r} is broken: {e.error}")
        if not chosen:
            raise LibraryError(f"library {self.root} has no usable gait ({len(self.entries)} broken)")
        w = np.stack([e.weights for e in chosen]) if weights is None else weights
        try:
            return stack_orbits([e.table for e in chosen], w, [e.id for e in chosen])
        except ValueError as err:
            raise LibraryError(str(err)) from None

    def distances(self, x, k=0, weights=None, stack=None):
        """{id: (x⊥ (9,), d)} of the full state `x` in phase `k` against every usable gait (one
        vmapped call, :func:`~.distance.distances`); `stack` reuses a :meth:`stack`."""
        from .distance import distances

        stack = self.stack(weights=weights) if stack is None else stack
        xp, d = distances(stack, x, k)
        xp, d = np.asarray(xp), np.asarray(d)
        return {gid: (xp[i], float(d[i])) for i, gid in enumerate(stack.ids)}


def _index_path(root) -> Path:
    """LIB/library.json for a directory LIB; a path ending in .json is the index itself."""
    root = Path(root)
    return root if root.suffix == ".json" and not root.is_dir() else root / INDEX


def _read_index(path: Path) -> dict:
    data = _read_json(path, "library index")
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise LibraryError(f"{path} is not a gait library index ({FORMAT})")
    for key, kind in (("impact", str), ("robot_params", dict), ("robot_params_hash", str), ("entries", list)):
        if not isinstance(data.get(key), kind):
            raise LibraryError(f"{path}: `{key}` missing or not a {kind.__name__}")
    if data["impact"] not in ("rigid", "thesis"):
        raise LibraryError(f"{path}: impact must be 'rigid' or 'thesis', got {data['impact']!r}")
    if params_hash(data["robot_params"]) != data["robot_params_hash"]:
        raise LibraryError(f"{path}: `robot_params_hash` does not match `robot_params`")
    return data


def _entry_problem(root: Path, index: dict, rec) -> str | None:
    """Why an index entry cannot be used (None when its record and files look right)."""
    if not isinstance(rec, dict):
        return f"entry is not an object ({type(rec).__name__})"
    missing = [k for k in ENTRY_KEYS if k not in rec]
    if missing:
        return f"entry lacks {', '.join(missing)}"
    if rec["impact"] != index["impact"]:
        return f"impact mode {rec['impact']!r} differs from the library's {index['impact']!r}"
    if rec["robot_params_hash"] != index["robot_params_hash"]:
        return (
            f"robot parameters (hash {rec['robot_params_hash']}) differ from the library's "
            f"({index['robot_params_hash']})"
        )
    try:
        gait = _inside(root, rec["gait"])
        ctrl = _inside(root, rec["controller"])
    except LibraryError as err:
        return str(err)
    if not gait.is_file():
        return f"gait file missing: {gait}"
    if not (ctrl / "controller.json").is_file():
        return f"controller file missing: {ctrl / 'controller.json'}"
    try:
        float(rec["thetadot0"])
    except (KeyError, TypeError, ValueError):
        return "entry has no numeric `thetadot0`"
    return None


def load_library(path) -> Library:
    """The library in directory `path` (or its index file): the index checked, each entry's record
    and the presence of its files checked, the files themselves read on first use.

    Raises:
        LibraryError: the index is missing, not JSON, not a library index, or holds no entries
            (one line naming the file).  A bad entry does not raise: it is marked broken.
    """
    index_path = _index_path(path)
    if not index_path.exists():
        raise LibraryError(
            f"no library index {index_path} (create a library with `semiquad library add LIB GAIT --controller CTRL`)"
        )
    index = _read_index(index_path)
    if not index["entries"]:
        raise LibraryError(f"{index_path} holds no gaits (an empty library)")
    root = index_path.parent
    entries, seen = [], set()
    for i, rec in enumerate(index["entries"]):
        problem = _entry_problem(root, index, rec)
        if isinstance(rec, dict):
            gid = str(rec.get("id", f"#{i + 1}"))
            if problem is None and gid in seen:
                problem = f"duplicate id {gid!r}"
            seen.add(gid)
        else:
            rec = {"id": f"#{i + 1}"}
        entries.append(LibraryEntry(root, rec, problem))
    return Library(root, index, entries)


# ----------------------------------------------------------------------------- adding
def _robustness_block(gait_entry: dict, ctrl_data: dict, robustness_file, gait_name: str):
    """(basin, where) from --robustness FILE, else the gait's own block, else the controller's."""
    if robustness_file is not None:
        block = _read_json(Path(robustness_file), "robustness file")
        bid = block.get("id") if isinstance(block, dict) else None
        if bid is not None and str(bid) != gait_name:
            raise LibraryError(f"--robustness {robustness_file}: it measured gait {bid!r}, not {gait_name!r}")
        return basin_from_block(block, f"--robustness {robustness_file}"), "file"
    for where, holder in (
        ("gait", gait_entry),
        ("gait metadata", gait_entry.get("metadata") or {}),
        ("controller", ctrl_data),
        ("controller summary", ctrl_data.get("summary") or {}),
    ):
        if isinstance(holder, dict) and holder.get("robustness") is not None:
            return basin_from_block(holder["robustness"], f"{where}'s robustness block"), where
    return None, None


def _declared_params(holder: dict, what: str, default: dict) -> dict:
    rec = holder.get("robot_params") if isinstance(holder, dict) else None
    if rec is None:
        return default
    if not isinstance(rec, dict):
        raise LibraryError(f"{what}: `robot_params` is not an object")
    try:
        return {k: np.asarray(v, dtype=float).tolist() for k, v in rec.items()}
    except (TypeError, ValueError):
        raise LibraryError(f"{what}: `robot_params` holds non-numeric values") from None


def _gait_entry(path, gait_id):
    """(raw JSON entry, Gait) of one gait of a file."""
    from ..gait import _entry_id, _read_entries, load_gait

    try:
        entries = _read_entries(path)
        ids = [_entry_id(e, i) for i, e in enumerate(entries)]
        gait = load_gait(path, gait_id)
    except (ValueError, KeyError, TypeError) as err:
        raise LibraryError(f"GAIT {path}: {err}") from None
    raw = entries[ids.index(gait.name)] if gait.name in ids else entries[0]
    return raw, gait


def add_entry(
    library,
    gait_path,
    controller,
    entry_id: str | None = None,
    gait_id: str | None = None,
    robustness=None,
) -> dict:
    """Copy a gait and its controller into `library` (created if absent) and index them.

    Arguments:
        library: the library directory LIB.
        gait_path: the gait file (or ``bundled:NAME`` / ``thesis:ID``).
        controller: the controller directory (or controller.json) of that gait.
        entry_id: the entry's id (default the gait's id); letters, digits and ``_.+-``.
        gait_id: the gait inside a multi-gait file (default the controller's gait id if the file
            holds it, else the first).
        robustness: a robustness result (``semiquad robustness --save FILE``) whose basin
            half-widths go into the index; default the gait's or the controller's own block.

    Returns:
        The new index entry.

    Raises:
        LibraryError: naming the file or argument, when a file cannot be read, the gait is not the
            controller's, its impact mode or robot parameters differ from the library's, its
            cycle fails at the controller's θ̇0, the id is taken or malformed, or the existing
            index is corrupt (it is then left as it is).
    """
    import jax.numpy as jnp

    from ..control.controller import ControllerError, load_controller
    from ..gait import Gait, atomic_write_text
    from ..summary import simulate_summary

    root = Path(library)
    if root.exists() and not root.is_dir():
        raise LibraryError(f"LIB {root} exists and is not a directory")
    index_path = root / INDEX
    index = _read_index(index_path) if index_path.exists() else None
    ctrl_path = Path(controller)
    ctrl_dir = ctrl_path if ctrl_path.is_dir() else ctrl_path.parent
    try:
        data, tm, _ = load_controller(ctrl_path)
    except ControllerError as err:
        raise LibraryError(f"--controller {controller}: {err}") from None
    except (KeyError, TypeError, ValueError) as err:
        raise LibraryError(f"--controller {controller}: malformed controller file ({err})") from None
    if gait_id is None:
        from ..gait import _entry_id, _read_entries

        try:
            ids = [_entry_id(e, i) for i, e in enumerate(_read_entries(gait_path))]
        except ValueError as err:
            raise LibraryError(f"GAIT {gait_path}: {err}") from None
        gait_id = data.get("id") if data.get("id") in ids else None
    raw, gait = _gait_entry(gait_path, gait_id)
    try:
        ctrl_gait = Gait.from_dict(data["gait"])
    except (KeyError, TypeError, ValueError) as err:
        raise LibraryError(f"--controller {controller}: no readable `gait` ({err})") from None
    same = (
        gait.points.shape == ctrl_gait.points.shape
        and np.allclose(np.asarray(gait.points), np.asarray(ctrl_gait.points), rtol=0, atol=1e-12)
        and abs(float(gait.theta_e1) - float(ctrl_gait.theta_e1)) <= 1e-12
        and abs(float(gait.theta_e3) - float(ctrl_gait.theta_e3)) <= 1e-12
        and gait.rules == ctrl_gait.rules
    )
    if not same:
        raise LibraryError(
            f"GAIT {gait_path} (gait {gait.name!r}) is not the gait of --controller {controller} "
            f"({ctrl_gait.name!r}): their control points, interval ends or rules differ"
        )
    impact = data.get("impact")
    if impact not in ("rigid", "thesis"):
        raise LibraryError(f"--controller {controller}: impact mode {impact!r} is not 'rigid' or 'thesis'")
    default = params_record()
    gait_params = _declared_params(raw.get("metadata") or {}, f"GAIT {gait_path}", default)
    ctrl_params = _declared_params(data, f"--controller {controller}", default)
    if params_hash(gait_params) != params_hash(ctrl_params):
        raise LibraryError(
            f"GAIT {gait_path} and --controller {controller} were made for different robot parameters"
        )
    p_hash = params_hash(gait_params)
    if index is not None:
        if impact != index["impact"]:
            raise LibraryError(
                f"--controller {controller}: impact mode {impact!r} differs from the library's "
                f"{index['impact']!r} ({index_path})"
            )
        if p_hash != index["robot_params_hash"]:
            raise LibraryError(
                f"GAIT {gait_path}: its robot parameters (hash {p_hash}) differ from the library's "
                f"({index['robot_params_hash']}, {index_path})"
            )
    gid = str(entry_id if entry_id is not None else gait.name)
    if not ID_PATTERN.match(gid):
        raise LibraryError(
            f"--id {gid!r}: an id is 1-100 letters, digits and _.+- (not starting with one of _.+-)"
        )
    if index is not None and any(isinstance(e, dict) and e.get("id") == gid for e in index["entries"]):
        raise LibraryError(f"--id {gid}: the library {root} already has an entry {gid!r}")
    basin, basin_source = _robustness_block(raw, data, robustness, gait.name)
    nominal = dataclasses.replace(gait, thetadot0=jnp.asarray(float(data["thetadot0"])))
    summary = simulate_summary(nominal, impact)
    if summary.get("status") != "ok":
        raise LibraryError(
            f"GAIT {gait_path}: the cycle at the controller's θ̇0 {float(data['thetadot0']):.6g} rad/s "
            f"fails ({summary.get('message')})"
        )
    record = {
        "id": gid,
        "gait_id": gait.name,
        "step_length": summary["step_length"],
        "speed": summary["speed"],
        "T_tot": summary["T_tot"],
        "cost_of_transport": summary["cost_of_transport"],
        "thetadot0": float(data["thetadot0"]),
        "degree": int(gait.degree),
        "samples": int(tm.samples),
        "impact": impact,
        "robot_params_hash": p_hash,
        "realisable": bool(summary.get("realisable")),
        "basin": basin,
        "basin_source": basin_source,
        "gait": f"gaits/{gid}.json",
        "controller": f"controllers/{gid}",
    }
    # Files first, the index last: an interrupted add leaves files the index does not name.
    gait_dict = gait.to_dict()
    meta = raw.get("metadata") if isinstance(raw, dict) else None
    if meta:
        gait_dict["metadata"] = meta
    atomic_write_text(root / record["gait"], json.dumps(gait_dict, indent=1) + "\n")
    dest = root / record["controller"]
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(ctrl_dir / "controller.json", dest / "controller.json")
    if (ctrl_dir / "summary.txt").is_file():
        shutil.copyfile(ctrl_dir / "summary.txt", dest / "summary.txt")
    if index is None:
        index = {
            "format": FORMAT,
            "impact": impact,
            "robot_params": gait_params,
            "robot_params_hash": p_hash,
            "entries": [],
        }
    index["entries"].append(record)
    atomic_write_text(index_path, json.dumps(index, indent=1) + "\n")
    return record
