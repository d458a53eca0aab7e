"""Gaits as data: four phases of Bezier virtual holonomic constraints (docs/model.md §3).

Phase 1: hind leg in stance, front leg lifts, ends at θ̇ = 0.  Phase 2: front leg swings down,
ends at the front-foot impact, then F²⁻³.  Phase 3: front leg in stance, hind leg lifts, ends
at θ̇ = 0.  Phase 4: ends at the hind-foot impact, then F⁴⁻¹.  In phase k the actuated joints
follow q_{2..5} = Φ_k(θ), a Bezier curve (bezier.py) over the interval [θa_k, θb_k]:

* phase 1: [θ0, θe¹], θ0 the double-support angle of P1's first column;
* phase 2: [θ*₁, θ_end2], θ*₁ the actual stop of phase 1, θ_end2 the double-support angle of
  P2's last column;
* phases 3 and 4 likewise with θ⁺ (after the impact), θe³, θ*₃ and P4's last column.

θe¹ and θe³ are shape parameters only; the lift phases end where θ̇ = 0, before or beyond them.

Rules applied by the simulator at each switch (:class:`ColumnRules`): position continuity sets
the first column of phases 2–4 to the configuration where the previous phase ended; C¹ at the
θ̇ = 0 switches sets the second column of phases 2 and 4 so that Φ′ is continuous (accelerations
and torques are then continuous, since all rates vanish there); HZD impact invariance sets the
second column of phase 3 so that the post-impact joint rates lie on the phase-3 constraint
(Westervelt–Grizzle).  The thesis's own C² claim is not reproduced (docs/model.md §3).
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .bezier import bezier, elevate

__all__ = [
    "ColumnRules",
    "Gait",
    "PhaseCurve",
    "double_support_angle",
    "load_entries",
    "load_gaits",
    "load_gait",
    "thesis_gait",
    "thesis_gaits",
    "bundled_gait_files",
    "DATA_DIR",
    "THESIS_GAITS_FILE",
    "THETA_E_RANGE",
    "save_gait",
    "PHASE_DIRECTION",
    "LIFT_PHASES",
    "GAIT_FORMAT",
]

GAIT_FORMAT = "semiquad_jax.gait/1"
# Sign of θ̇ in each phase: θ rises while the front leg lifts, falls while it swings down, etc.
PHASE_DIRECTION = (1.0, -1.0, -1.0, 1.0)
LIFT_PHASES = (True, False, True, False)
# Interval ends θe¹, θe³ accepted by :meth:`Gait.create` [rad]: anywhere the curve is finite.  A
# lift phase stops where θ̇ = 0, usually before its interval end, so a curve may be written over a
# wider interval than its motion uses; that θ stays physical is checked at run time
# (`SimConfig.theta_bounds`, status FELL naming the phase).
THETA_E_RANGE = (-2.0 * np.pi, 3.0 * np.pi)

# The gait files that ship with the package: the thesis's published gaits (its Appendix A, see
# data/README.md) and gaits designed with this toolkit.  A gait-file argument may name them
# short (:func:`_resolve`): ``thesis:ID`` is one published gait, ``bundled:NAME`` the file
# data/NAME.json.
DATA_DIR = Path(__file__).resolve().parent / "data"
THESIS_GAITS_FILE = DATA_DIR / "thesis_gaits.json"
THESIS_PREFIX = "thesis:"
BUNDLED_PREFIX = "bundled:"


class ColumnRules(NamedTuple):
    """Which control-point columns the simulator derives at run time (see module docstring)."""

    continuity: bool = True
    c1_at_stop: bool = False
    hzd_invariance: bool = False


class PhaseCurve(NamedTuple):
    """One phase's constraint q_{2..5} = Φ(θ) over [theta_a, theta_b]."""

    points: Float[Array, "4 n+1"]
    theta_a: Float[Array, ""]
    theta_b: Float[Array, ""]

    def __call__(self, theta):
        """(Φ(θ), Φ′(θ), Φ″(θ))."""
        return bezier(self.points, self.theta_a, self.theta_b, theta)

    def full(self, theta):
        """(q̄, q̄′, q̄″) with q̄ = [θ; Φ(θ)] the full configuration along the constraint."""
        phi, d1, d2 = self(theta)
        one = jnp.ones((1,))
        return (
            jnp.concatenate([jnp.reshape(theta, (1,)), phi]),
            jnp.concatenate([one, d1]),
            jnp.concatenate([0.0 * one, d2]),
        )


def double_support_angle(params, joints: Float[Array, 4]) -> Float[Array, ""]:
    """The stance-ankle angle θ ∈ [0, π) that puts the swing foot on the floor for fixed
    actuated joint angles q_{2..5} = `joints` (the chord from foot to foot is then level)."""
    c = jnp.concatenate([jnp.zeros(1), jnp.cumsum(joints)])
    vx = jnp.sum(params.length * jnp.cos(c))
    vy = jnp.sum(params.length * jnp.sin(c))
    return jnp.mod(-jnp.arctan2(vy, vx), jnp.pi)


def _check_points(points) -> np.ndarray:
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[0] != 4 or arr.shape[1] != 4:
        raise ValueError(f"`points` must have shape (4 phases, 4 joints, degree + 1), got {arr.shape}")
    if arr.shape[2] < 3:
        raise ValueError(
            f"`points` must have Bezier degree >= 2 (>= 3 columns per phase), got degree {arr.shape[2] - 1}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError("`points` contains non-finite values")
    return arr


class Gait(eqx.Module):
    """A four-phase gait (immutable pytree).

    Arguments:
        points: control points, shape (4 phases, 4 joints q2..q5, degree + 1) [rad].
        thetadot0: initial stance-ankle rate θ̇0 > 0 [rad/s] at the start of phase 1.
        theta_e1, theta_e3: interval ends of the phase-1 and phase-3 curves [rad], in
            THETA_E_RANGE = (−2π, 3π) (shape parameters: the motion itself must keep θ within
            `SimConfig.theta_bounds`, which the simulator checks).
        rules: which columns are derived at run time (static).
        name: an identifier (static, not traced).
    """

    points: Float[Array, "4 4 n+1"] = eqx.field(converter=jnp.asarray)
    thetadot0: Float[Array, ""] = eqx.field(converter=jnp.asarray)
    theta_e1: Float[Array, ""] = eqx.field(converter=jnp.asarray)
    theta_e3: Float[Array, ""] = eqx.field(converter=jnp.asarray)
    rules: ColumnRules = eqx.field(static=True, default=ColumnRules())
    name: str = eqx.field(static=True, default="gait")

    @property
    def degree(self) -> int:
        return self.points.shape[-1] - 1

    def elevated(self, degree: int) -> Gait:
        """The same gait with every phase curve written with Bezier degree `degree` ≥ its own
        (exact degree elevation, :func:`~semiquad_jax.bezier.elevate`): every joint curve, its
        derivatives, and so the whole reduced orbit are unchanged.  The stored points should be
        the effective ones (as :func:`save_gait` writes a designed gait): a column the rules
        derive at run time is re-derived from the elevated points, which for the C¹ and HZD
        rules gives the same curve only if the stored column already satisfied the rule.

        Raises:
            ValueError: `degree` below the gait's degree.
        """
        if int(degree) < self.degree:
            raise ValueError(f"`degree` must be >= the gait's degree {self.degree}, got {degree}")
        return Gait(
            elevate(self.points, int(degree)),
            self.thetadot0,
            self.theta_e1,
            self.theta_e3,
            self.rules,
            self.name,
        )

    @classmethod
    def create(cls, points, thetadot0, theta_e1, theta_e3, rules=ColumnRules(), name="gait") -> Gait:
        """Build a gait from user data, validating it (a ValueError names the bad argument)."""
        arr = _check_points(points)
        for label, value, lo, hi in (
            ("thetadot0", thetadot0, 0.0, 50.0),
            ("theta_e1", theta_e1, *THETA_E_RANGE),
            ("theta_e3", theta_e3, *THETA_E_RANGE),
        ):
            try:
                v = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"`{label}` must be a number, got {value!r}") from None
            if not (np.isfinite(v) and lo < v < hi):
                raise ValueError(f"`{label}` must be in ({lo:.6g}, {hi:.6g}), got {v}")
        # device_put, not the fields' jnp.asarray: the same arrays (float64, the scalars weakly
        # typed), but jnp.asarray of host data compiles a copy per shape (0.1-0.3 s of a warm
        # `semiquad simulate`).
        arrays = jax.device_put((arr, float(thetadot0), float(theta_e1), float(theta_e3)))
        return cls(*arrays, ColumnRules(*rules), name)

    # ---------------------------------------------------------------- file formats
    def to_dict(self) -> dict:
        pts = np.asarray(self.points)
        return {
            "format": GAIT_FORMAT,
            "id": self.name,
            "degree": self.degree,
            "thetadot0": float(self.thetadot0),
            "theta_e1": float(self.theta_e1),
            "theta_e3": float(self.theta_e3),
            "rules": self.rules._asdict(),
            "phases": [{"phase": k + 1, "control_points": pts[k].tolist()} for k in range(4)],
        }

    @classmethod
    def from_dict(cls, data: dict) -> Gait:
        """Read our own format or one entry of the thesis format (keys P1..P4)."""
        if "phases" in data:
            points = [ph["control_points"] for ph in sorted(data["phases"], key=lambda p: p["phase"])]
            rules = ColumnRules(**data.get("rules", {}))
        elif all(f"P{k}" in data for k in range(1, 5)):
            points = [data[f"P{k}"] for k in range(1, 5)]
            # The published columns are used as given, except that position continuity
            # replaces their rounded first columns by the exact switch configurations.
            rules = ColumnRules(continuity=True, c1_at_stop=False, hzd_invariance=False)
        else:
            raise ValueError("gait entry has neither `phases` nor `P1`..`P4`")
        for key in ("thetadot0", "theta_e1", "theta_e3"):
            if key not in data:
                raise ValueError(f"gait entry lacks `{key}`")
        return cls.create(
            points, data["thetadot0"], data["theta_e1"], data["theta_e3"], rules, str(data.get("id", "gait"))
        )


def bundled_gait_files() -> dict[str, Path]:
    """The gait files that ship with the package (``semiquad_jax/data/*.json``), by name (the
    file's stem, as ``bundled:NAME`` names it); ``thesis_gaits`` is the published gaits."""
    return {path.stem: path for path in sorted(DATA_DIR.glob("*.json"))}


def _resolve(path) -> tuple[Path, str | None]:
    """A gait-file argument as (file, the one id it selects or None).  ``thesis:ID`` selects the
    published gait ID of :data:`THESIS_GAITS_FILE`; ``bundled:NAME`` is the file
    ``data/NAME.json`` (:func:`bundled_gait_files`); anything else is a path.

    Raises:
        ValueError: a ``bundled:`` name that is not a bundled file (the names are listed).
    """
    text = str(path)
    if text.startswith(THESIS_PREFIX):
        return THESIS_GAITS_FILE, text[len(THESIS_PREFIX) :]
    if text.startswith(BUNDLED_PREFIX):
        name = text[len(BUNDLED_PREFIX) :]
        files = bundled_gait_files()
        if name not in files:
            raise ValueError(f"no bundled gait file {name!r}; names: {sorted(files)}")
        return files[name], None
    return Path(path), None


def _read_entries(path) -> list:
    """The raw entries of a gait file: our format (one gait, or {"gaits": [...]}) or the thesis's;
    for ``thesis:ID`` (:func:`_resolve`) that published entry alone."""
    path, only = _resolve(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"gait file not found: {path}") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"gait file {path} is not valid JSON: {err}") from None
    entries = data["gaits"] if isinstance(data, dict) and "gaits" in data else [data]
    if not isinstance(entries, list) or not entries:
        raise ValueError(f"gait file {path} holds no gaits")
    if only is not None:
        ids = [_entry_id(e, i) for i, e in enumerate(entries)]
        if only not in ids:
            raise ValueError(f"no thesis gait with id {only!r}; ids: {ids}")
        entries = [entries[ids.index(only)]]
    return entries


def _entry_id(entry, index: int) -> str:
    """An entry's id (as :meth:`Gait.from_dict` names it; its position #1.. if not an object)."""
    if isinstance(entry, dict):
        return str(entry.get("id", "gait"))
    return f"#{index + 1}"


def _parse(entry) -> Gait:
    if not isinstance(entry, dict):
        raise ValueError(f"gait entry must be a JSON object, got {type(entry).__name__}")
    try:
        return Gait.from_dict(entry)
    except (KeyError, TypeError) as err:
        raise ValueError(f"malformed gait entry ({type(err).__name__}: {err})") from None


def load_entries(path) -> list[tuple[str, Gait | ValueError]]:
    """Every entry of a file as (id, Gait) or, for an entry that does not parse or validate,
    (id, the ValueError saying why): one bad entry blocks none of the others.

    Raises:
        ValueError: the file itself cannot be read or holds no entries.
    """
    out = []
    for i, entry in enumerate(_read_entries(path)):
        gid = _entry_id(entry, i)
        try:
            out.append((gid, _parse(entry)))
        except ValueError as err:
            out.append((gid, err))
    return out


def load_gaits(path) -> list[Gait]:
    """All gaits of a file: our format (one gait, or {"gaits": [...]}) or the thesis format.

    Raises:
        ValueError: the file cannot be read, or some entries are invalid (every bad entry is
            named by id with its reason).
    """
    entries = load_entries(path)
    bad = [(gid, g) for gid, g in entries if isinstance(g, Exception)]
    if bad:
        lines = "; ".join(f"{gid!r}: {err}" for gid, err in bad)
        raise ValueError(f"{len(bad)} of {len(entries)} gait entries of {path} are invalid: {lines}")
    return [g for _, g in entries]


def load_gait(path, gait_id: str | None = None) -> Gait:
    """One gait of a file, by `gait_id` (default: the first).  Only that entry is parsed and
    validated: a malformed other entry does not matter.  `path` may be a short name of a
    shipped gait: ``thesis:ID`` (then `gait_id` is ID or None) or ``bundled:NAME``."""
    entries = _read_entries(path)
    ids = [_entry_id(e, i) for i, e in enumerate(entries)]
    if gait_id is None:
        index = 0
    elif str(gait_id) in ids:
        index = ids.index(str(gait_id))
    else:
        raise ValueError(f"no gait with id {gait_id!r} in {path}; ids: {ids}")
    try:
        return _parse(entries[index])
    except ValueError as err:
        raise ValueError(f"gait {ids[index]!r} of {path}: {err}") from None


def thesis_gaits() -> dict[str, Gait]:
    """The thesis's published gaits (Appendix A; :data:`THESIS_GAITS_FILE`), by id, as
    :func:`load_gaits` reads them."""
    return {gait.name: gait for gait in load_gaits(THESIS_GAITS_FILE)}


def thesis_gait(gait_id: str) -> Gait:
    """One published gait of the thesis by its id (``2_velocity_small`` …), as :func:`load_gait`
    reads it.

    Raises:
        ValueError: `gait_id` is not a published gait's id (the ids are listed).
    """
    return load_gait(THESIS_PREFIX + str(gait_id))


def atomic_write_text(path, text: str) -> None:
    """Write a file atomically (temporary file in the same folder, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.replace(tmp, path)


def save_gait(gait: Gait, path, metadata: dict | None = None) -> None:
    """Save a gait in our readable JSON format (round trip is exact)."""
    data = gait.to_dict()
    if metadata:
        data["metadata"] = metadata
    atomic_write_text(path, json.dumps(data, indent=2) + "\n")
