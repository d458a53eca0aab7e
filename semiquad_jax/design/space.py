"""The design space: a flat, unconstrained parameter vector ↔ a :class:`~semiquad_jax.gait.Gait`.

Free parameters (in this order), for Bezier degree n and the column rules of docs/model.md §3
(position continuity always; C¹ at θ̇ = 0, ``c1``; HZD impact invariance, ``hzd``):

====================  ===========================================  =====================
block                 control points                               count
====================  ===========================================  =====================
θ̇0, θe¹, θe³          scalars (θ̇0 unused by the fast path: derived)  3
P1                    columns 1..n, or 2..n with ``hzd_closing``    4n / 4(n−1)
                      (column 0 = start configuration)
P2                    columns 1..n−1, or 2..n−1 with ``c1``         4(n−1) / 4(n−2)
                      (column n = front-impact configuration)
P3                    columns 1..n, or 2..n with ``hzd``            4n / 4(n−1)
P4                    columns 1..n−1, or 2..n−1 with ``c1``         4(n−1) / 4(n−2)
                      (column n = hind-impact configuration)
start, front config   only with a free configuration (`step` given 8
                      as a length): P1 col 0, P2 col n; P4 col n
                      is the relabelled start so the cycle closes
====================  ===========================================  =====================

So with the defaults (``c1`` on; ``hzd`` on in rigid mode, off in thesis mode; ``hzd_closing``
on in rigid mode for n ≥ 3): rigid 16n − 21 for n ≥ 3 (3: 27, 4: 43, 5: 59, 6: 75) and 15 for
n = 2, thesis 16n − 13 (n = 3: 35), plus 8 with a free configuration.  The first columns of P2–P4,
the second columns of P2/P4 (``c1``) and of P3 (``hzd``) are derived by the simulator at run time;
here they hold placeholders.  P1's second column (``hzd_closing``: the closing hind-foot impact
lands on the phase-1 constraint, :func:`~semiquad_jax.design.fast.closing_impact_direction`)
depends on θ*₃, which the simulator only knows at the end of phase 3, so it is derived by the
fast path and *stored* in the gait.  With both impacts invariant, the reduced orbit is an exact
orbit of the full model under constraint-enforcing control.

Each physical parameter x lies in a box [lo, hi] and is reached from an unconstrained z by
x = lo + (hi − lo)·σ(z) (σ the logistic function), so any real vector is a valid gait: random
starts and optimiser steps can never leave the bounds or produce NaN.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ..gait import ColumnRules, Gait, double_support_angle
from ..impact import IMPACT_MODES
from ..params import RobotParams

__all__ = [
    "DesignSpace",
    "STEP_CONFIGURATIONS",
    "START_CONFIGURATION",
    "STEP_LENGTHS",
]

# Thesis design choices (docs/model.md §7): start configuration (first column of P1) and the
# front-foot impact configuration (last column of P2) that sets the step.
START_CONFIGURATION = (-1.3, -0.9, -0.9, -1.3)
STEP_CONFIGURATIONS = {
    "small": (-1.5, -0.75, -0.75, -1.5),
    "medium": (-1.55, -0.5, -0.7, -1.634),
    "long": (-1.55, -0.45, -0.6, -1.648),
}
# Step lengths d [m] the thesis reports for its small / medium / long gaits.
STEP_LENGTHS = {"small": 0.0211, "medium": 0.0636, "long": 0.0925}

# Joint boxes [rad] for control points of phases 1–2 (hind leg in stance, q2..q5); phases 3–4
# use the relabelled box (q ↦ −reverse(q)).  Wide enough to hold every published gait.
_JOINT_BOX_12 = np.array([[-2.8, -0.3], [-1.8, 0.6], [-1.8, 0.6], [-2.8, 0.2]])
_CONFIG_HALF_WIDTH = 0.7  # box half-width [rad] of a free start / front-impact configuration (0.35 held no gait with lift-off 0.01 m/s)
_THETADOT0_BOX = (0.5, 6.0)
_THETA_E1_BOX = (2.3, 3.1)
_THETA_E3_BOX = (0.05, 0.95)


def _step_length(start, front) -> float:
    """Step length d [m] of a cycle with these fixed configurations: the swing foot's horizontal
    displacement at the front impact plus that at the hind impact (whose configuration is the
    relabelled start), as the fast path and ``metrics`` measure it."""
    from .. import model

    params = RobotParams()

    def foot_x(joints):
        joints = jnp.asarray(joints)
        q = jnp.concatenate([double_support_angle(params, joints)[None], joints])
        return float(model.swing_foot(params, q)[0])

    return foot_x(front) + foot_x(_relabel_joints(np.asarray(start)))


def _relabel_joints(q):
    """q2..q5 in the other leg's coordinates (the joint part of F²⁻³ / F⁴⁻¹)."""
    return -q[..., ::-1]


def _double_support_angle(joints) -> float:
    return float(double_support_angle(RobotParams(), jnp.asarray(joints)))


class _Block(NamedTuple):
    phase: int
    column: int
    joint: int


class DesignSpace:
    """Packing of a gait design problem into one unconstrained vector z ∈ R^count().

    Arguments:
        degree: Bezier degree n ≥ 2 of every phase.
        step: "small" | "medium" | "long" (the thesis's fixed configurations), or a step length
            d > 0 [m]: the start and front-impact configurations are then free and d is a
            constraint of the objective.
        impact: "rigid" (default) or "thesis".
        hzd: HZD impact invariance of phase 3 (default: on in rigid mode, off in thesis mode).
        hzd_closing: HZD invariance of the closing impact through P1's second column (default:
            on with ``hzd`` for degree ≥ 3; degree 2 cannot have it as a rule).
        c1: C¹ continuity at the θ̇ = 0 switches (default on).
        front: a fixed front-impact configuration (q2..q5 [rad]) in place of the thesis's one
            for `step` (which must then be a name); the space is named "custom" and its
            `step_length` is that of the geometry.  Used by the step-length continuation
            (:mod:`.homotopy`).

    Raises:
        ValueError: a bad degree, step or impact mode.
    """

    def __init__(
        self,
        degree: int = 3,
        step="medium",
        impact: str = "rigid",
        hzd: bool | None = None,
        c1: bool = True,
        hzd_closing: bool | None = None,
        front=None,
    ):
        if not isinstance(degree, int | np.integer) or degree < 2:
            raise ValueError(f"`degree` must be an integer >= 2, got {degree!r}")
        if impact not in IMPACT_MODES:
            raise ValueError(f"`impact` must be one of {IMPACT_MODES}, got {impact!r}")
        if isinstance(step, str):
            if step not in STEP_CONFIGURATIONS:
                raise ValueError(
                    f"`step` must be one of {tuple(STEP_CONFIGURATIONS)} or a length > 0 m, got {step!r}"
                )
            self.step_name, self.step_length, self.free_configuration = step, STEP_LENGTHS[step], False
            if front is None:
                front = np.array(STEP_CONFIGURATIONS[step])
            else:
                front = np.asarray(front, dtype=float)
                if front.shape != (4,) or not np.all(np.isfinite(front)):
                    raise ValueError(f"`front` must be 4 finite joint angles q2..q5 [rad], got {front!r}")
                self.step_name = "custom"
                self.step_length = float(_step_length(start=np.array(START_CONFIGURATION), front=front))
        else:
            if front is not None:
                raise ValueError("`front` needs a named `step` (a free configuration has its own front)")
            d = float(step)
            if not (np.isfinite(d) and 0 < d < 0.5):
                raise ValueError(f"`step` length must be in (0, 0.5) m, got {step!r}")
            self.step_name, self.step_length, self.free_configuration = f"{d:g}m", d, True
            front = np.array(STEP_CONFIGURATIONS["medium"])
        self.degree = int(degree)
        self.impact = impact
        self.rules = ColumnRules(
            continuity=True,
            c1_at_stop=bool(c1),
            hzd_invariance=(impact == "rigid") if hzd is None else bool(hzd),
        )
        n = self.degree
        if hzd_closing is None:
            hzd_closing = self.rules.hzd_invariance and n >= 3
        if hzd_closing and n < 3:
            raise ValueError(f"`hzd_closing` needs degree >= 3, got degree {n}")
        self.hzd_closing = bool(hzd_closing)
        start = np.array(START_CONFIGURATION)
        template = np.zeros((4, 4, n + 1))
        template[0, :, 0] = start
        template[1, :, n] = front
        template[3, :, n] = _relabel_joints(start)
        # Placeholders of derived columns: a straight line between the phase's end columns.
        self._template = template

        first_free = {
            0: 2 if self.hzd_closing else 1,
            1: 2 if self.rules.c1_at_stop else 1,
            2: 2 if self.rules.hzd_invariance else 1,
            3: 2 if self.rules.c1_at_stop else 1,
        }
        last_free = {0: n, 1: n - 1, 2: n, 3: n - 1}
        blocks = [
            _Block(k, c, j)
            for k in range(4)
            for c in range(first_free[k], last_free[k] + 1)
            for j in range(4)
        ]
        self._blocks = blocks
        box12 = _JOINT_BOX_12
        box34 = np.stack([-box12[::-1, 1], -box12[::-1, 0]], axis=1)
        # Stop points (design variables of the fast path, docs/model.md §5): phase 1 rises from θ0
        # (double support at the start configuration) to θ*₁ < π − 0.1; phase 3 falls from θ⁺
        # (double support at the relabelled front-impact configuration) to θ*₃ > 0.1.  With a free
        # configuration the boxes widen by the configuration box and the objective penalises
        # θ*₁ ≤ θ0, θ*₃ ≥ θ⁺.
        theta0 = _double_support_angle(start)
        theta_plus = _double_support_angle(_relabel_joints(front))
        widen = 0.3 if self.free_configuration else 0.0
        e1_hi = (math.pi - 0.1) if impact == "rigid" else 3.4
        e1_lo = min(theta0 + 0.02 - widen, e1_hi - 0.1)
        e3_lo = 0.1
        e3_hi = max(theta_plus - 0.02 + widen, e3_lo + 0.1)
        self.theta0, self.theta_plus = theta0, theta_plus
        lo = [_THETADOT0_BOX[0], e1_lo, e3_lo]
        hi = [_THETADOT0_BOX[1], e1_hi, e3_hi]
        names = ["thetadot0", "theta_e1", "theta_e3"]
        for b in blocks:
            box = box12 if b.phase < 2 else box34
            lo.append(box[b.joint, 0])
            hi.append(box[b.joint, 1])
            names.append(f"P{b.phase + 1}[q{b.joint + 2},{b.column}]")
        if self.free_configuration:
            for label, centre in (("start", start), ("front", front)):
                lo.extend(centre - _CONFIG_HALF_WIDTH)
                hi.extend(centre + _CONFIG_HALF_WIDTH)
                names.extend(f"{label}[q{j + 2}]" for j in range(4))
        self.lower = np.array(lo)
        self.upper = np.array(hi)
        self.names = tuple(names)
        idx = np.array([(b.phase, b.joint, b.column) for b in blocks], dtype=int).reshape(-1, 3)
        self._free_index = (idx[:, 0], idx[:, 1], idx[:, 2])

    # ------------------------------------------------------------------ sizes and bounds
    def count(self) -> int:
        """Number of free parameters (see the module docstring for the formula)."""
        return len(self.names)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) bounds of the physical parameters x."""
        return self.lower.copy(), self.upper.copy()

    def describe(self) -> dict:
        """A JSON-able summary of the space."""
        return dict(
            degree=self.degree,
            step=self.step_name,
            step_length=self.step_length,
            front=np.asarray(self._template[1, :, self.degree]).tolist(),
            free_configuration=self.free_configuration,
            impact=self.impact,
            rules=self.rules._asdict(),
            hzd_closing=self.hzd_closing,
            count=self.count(),
        )

    def cycle(
        self, gait: Gait, params: RobotParams | None = None, nodes: int = 33, local_jacobians: bool = False
    ) -> dict:
        """:func:`~semiquad_jax.design.fast.fast_cycle` of a gait of this space, with its rules
        (`local_jacobians` as there)."""
        from .fast import fast_cycle

        return fast_cycle(
            gait,
            params,
            self.impact,
            nodes,
            self.rules.hzd_invariance,
            self.rules.c1_at_stop,
            self.hzd_closing,
            local_jacobians,
        )

    # ------------------------------------------------------------------ transforms
    def to_physical(self, z: Array) -> Array:
        """x = lo + (hi − lo)·σ(z): the box transform (finite for every finite z)."""
        return self.lower + (self.upper - self.lower) * jax.nn.sigmoid(z)

    def from_physical(self, x, margin: float = 1e-9) -> Array:
        """The inverse box transform (x is clipped into the open box first)."""
        x = jnp.asarray(x)
        u = (x - self.lower) / (self.upper - self.lower)
        u = jnp.clip(u, margin, 1 - margin)
        return jnp.log(u) - jnp.log1p(-u)

    def physical_to_gait(self, x: Array, name: str = "") -> Gait:
        """The gait of physical parameters x (traceable; derived columns are placeholders)."""
        n = self.degree
        npts = len(self._blocks)
        points = jnp.asarray(self._template).at[self._free_index].set(x[3 : 3 + npts])
        if self.free_configuration:
            start, front = x[3 + npts : 7 + npts], x[7 + npts : 11 + npts]
            points = (
                points.at[0, :, 0].set(start).at[1, :, n].set(front).at[3, :, n].set(_relabel_joints(start))
            )
        # Placeholders for the columns the simulator derives (never used by it).
        for k in (1, 2, 3):
            points = points.at[k, :, 0].set(
                points[k - 1, :, -1] if k != 2 else _relabel_joints(points[1, :, -1])
            )
        return Gait(points, x[0], x[1], x[2], self.rules, name)

    def to_gait(self, z: Array, name: str = "") -> Gait:
        """The gait of an unconstrained vector z (traceable, vmap-able)."""
        return self.physical_to_gait(self.to_physical(z), name)

    def gait_to_physical(self, gait: Gait) -> np.ndarray:
        """Physical parameters x of a gait of this space's degree (derived columns are ignored)."""
        if gait.degree != self.degree:
            raise ValueError(f"`gait` has degree {gait.degree}, this space has degree {self.degree}")
        pts = np.asarray(gait.points)
        x = [float(gait.thetadot0), float(gait.theta_e1), float(gait.theta_e3)]
        x.extend(pts[self._free_index].tolist())
        if self.free_configuration:
            x.extend(pts[0, :, 0].tolist())
            x.extend(pts[1, :, -1].tolist())
        return np.array(x)

    def from_gait(self, gait: Gait) -> Array:
        """Unconstrained z of a gait (values outside the box are clipped into it)."""
        return self.from_physical(self.gait_to_physical(gait))

    # ------------------------------------------------------------------ random starts
    def random_start(self, key, spread: float = 0.1) -> Array:
        """A random z: each phase a straight line between its end configurations plus Gaussian
        noise (std `spread` rad) on the interior columns; the unknown stop configurations are
        the front-impact configuration (phase 1) or its relabelled image (phase 3) plus noise;
        θ̇0 uniform in the 10–40 % part of its box, θe¹, θe³ in the middle of theirs.  Traceable (vmap over keys)."""
        n = self.degree
        k_scal, k_stop, k_noise, k_cfg = jax.random.split(key, 4)
        start = jnp.asarray(self._template[0, :, 0])
        front = jnp.asarray(self._template[1, :, n])
        if self.free_configuration:
            start = start + 0.5 * _CONFIG_HALF_WIDTH * jax.random.uniform(k_cfg, (4,), minval=-1, maxval=1)
            front = front + 0.5 * _CONFIG_HALF_WIDTH * jax.random.uniform(
                jax.random.fold_in(k_cfg, 1), (4,), minval=-1, maxval=1
            )
        stops = front + spread * jax.random.normal(k_stop, (2, 4))
        ends = [
            (start, stops[0]),
            (stops[0], front),
            (_relabel_joints(front), _relabel_joints(stops[1])),
            (_relabel_joints(stops[1]), _relabel_joints(start)),
        ]
        s = jnp.linspace(0.0, 1.0, n + 1)
        lines = jnp.stack([a[:, None] * (1 - s) + b[:, None] * s for a, b in ends])
        interior = jnp.zeros(n + 1).at[1:n].set(1.0)
        points = lines + spread * interior * jax.random.normal(k_noise, lines.shape)
        lo, hi = np.asarray(self.lower[:3]), np.asarray(self.upper[:3])
        # θ̇0 from the lower part of its box: fast starts mostly fall over in phase 1.
        # θ*₁, θ*₃ uniform over (most of) their boxes.
        u = jax.random.uniform(
            k_scal, (3,), minval=jnp.array([0.1, 0.05, 0.05]), maxval=jnp.array([0.4, 0.95, 0.95])
        )
        scalars = lo + (hi - lo) * u
        x = jnp.concatenate([scalars, points[self._free_index]])
        if self.free_configuration:
            x = jnp.concatenate([x, start, front])
        return self.from_physical(x, margin=1e-3)
