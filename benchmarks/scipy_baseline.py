"""Independent numpy/scipy reference of the SemiQuad hybrid zero dynamics (the speed baseline).

This module deliberately does **not** import `semiquad_jax`: it is the plain implementation a user
would otherwise write, used as an independent reference by `tests/test_scipy_reference.py` and as
the baseline of `benchmarks/speed.py`.  It follows the conventions of docs/model.md §2–6 and of
`semiquad_jax.hybrid` (same phase intervals, guards, column rules, impact maps and status codes).

Model (closed form, no autodiff).  With absolute angles a = S q (S the lower-triangular matrix of
ones), the centre of mass of link i is c_i = Σ_j r_ij e(a_j), e(a) = (cos a, sin a), with the lever
matrix r_ij = l_j for j < i, r_ii = l_i − s_i for links 1–3 and s_i for links 4–5.  Then

    T = ½ ȧᵀ D(a) ȧ,   D_jk = A_jk cos(a_j − a_k) + δ_jk I_j,   A = rᵀ diag(m) r,
    V = Σ_j w_j sin a_j,   w = g rᵀ m,

so that M = Sᵀ D S (+ rotor inertia N I_m on q̇2..q̇5), the Christoffel Coriolis matrix is
C = Sᵀ C_a S with (C_a)_jk = A_jk sin(a_j − a_k) ȧ_k, and G = Sᵀ (w ∘ cos a).  Row 1 of Sᵀ is all
ones, so the passive row needed by the reduced dynamics is a plain sum over links:

    α = 1ᵀ D a′,   β = 1ᵀ D a″ + 1ᵀ (A ∘ sin(a_j − a_k)) (a′)²,   γ = 1ᵀ (w ∘ cos a),

with a′ = S q̄′, a″ = S q̄″ along the constraint q̄ = [θ; Φ(θ)].

Typical use::

    import json
    from benchmarks.scipy_baseline import Robot, gait_from_mapping, simulate_cycle
    entry = json.load(open("semiquad_jax/data/thesis_gaits.json"))["gaits"][0]
    result = simulate_cycle(gait_from_mapping(entry), impact="thesis", rtol=1e-10, atol=1e-10)
    print(result.status, result.durations, result.total_time)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

__all__ = [
    "Robot",
    "BaselineGait",
    "CycleResult",
    "STATUS_NAMES",
    "absolute_angles",
    "mass_matrix",
    "coriolis_matrix",
    "bias_forces",
    "gravity_vector",
    "swing_foot",
    "swing_foot_jacobian",
    "rigid_impact",
    "thesis_impact",
    "relabel",
    "bezier",
    "double_support_angle",
    "alpha_beta_gamma",
    "gait_from_mapping",
    "simulate_cycle",
    "evaluate_batch",
]

# Same numbering as semiquad_jax.hybrid.Status, so results can be compared code for code.
STATUS_NAMES = (
    "OK",
    "NO_STOP",
    "NO_IMPACT",
    "FELL",
    "FOOT_THROUGH_FLOOR",
    "SINGULAR",
    "STEP_LIMIT",
    "SOLVER_FAILURE",
    "INVALID_INPUT",
)
(OK, NO_STOP, NO_IMPACT, FELL, FOOT_THROUGH_FLOOR, SINGULAR, STEP_LIMIT, SOLVER_FAILURE, INVALID_INPUT) = (
    range(9)
)

PHASE_DIRECTION = (1.0, -1.0, -1.0, 1.0)  # sign of θ̇ in phases 1..4
LIFT_PHASES = (True, False, True, False)  # phases ending at θ̇ = 0
RELABEL_SIGN = (0.0, 1.0, 0.0, -1.0)  # +π after phase 2 (F²⁻³), −π after phase 4 (F⁴⁻¹)


# ----------------------------------------------------------------------------- robot


class Robot:
    """SemiQuad parameters (thesis Table 1, SI units) and the constant matrices of the closed form."""

    def __init__(
        self,
        mass=(0.40, 3.21, 6.618, 3.21, 0.40),
        length=(0.15, 0.15, 0.375, 0.15, 0.15),
        com=(0.083, 0.139, 0.1875, 0.139, 0.083),
        inertia=(0.0034, 0.0043, 0.3157, 0.0043, 0.0034),
        gravity=9.81,
        rotor_inertia=0.0,
        gear_ratio=1.0,
    ):
        self.mass = np.asarray(mass, dtype=float)
        self.length = np.asarray(length, dtype=float)
        self.com = np.asarray(com, dtype=float)
        self.inertia = np.asarray(inertia, dtype=float)
        self.gravity = float(gravity)
        self.rotor = float(gear_ratio) * float(rotor_inertia)
        # Distance of each link's centre of mass from its proximal joint (Appendix C).
        offset = np.concatenate([self.length[:3] - self.com[:3], self.com[3:]])
        lever = np.tril(np.broadcast_to(self.length, (5, 5)), k=-1) + np.diag(offset)
        self.lever = lever  # c_i = Σ_j lever[i, j] e(a_j)
        self.coupling = lever.T @ np.diag(self.mass) @ lever  # A
        self.gravity_weights = self.gravity * lever.T @ self.mass  # w
        self.total_mass = float(np.sum(self.mass))


_S = np.tril(np.ones((5, 5)))  # a = S q


def absolute_angles(q):
    """a_i = q1 + … + qi."""
    return np.cumsum(q)


def _abs_inertia(robot: Robot, a):
    c, s = np.cos(a), np.sin(a)
    cos_diff = np.outer(c, c) + np.outer(s, s)
    sin_diff = np.outer(s, c) - np.outer(c, s)  # sin(a_j − a_k)
    return robot.coupling * cos_diff + np.diag(robot.inertia), robot.coupling * sin_diff


def mass_matrix(robot: Robot, q):
    """M(q) = Sᵀ D(a) S (+ N I_m on the actuated joints)."""
    d, _ = _abs_inertia(robot, absolute_angles(q))
    m = _S.T @ d @ _S
    m[1:, 1:] += robot.rotor * np.eye(4)
    return m


def coriolis_matrix(robot: Robot, q, qdot):
    """Christoffel-symbol Coriolis matrix C(q, q̇) = Sᵀ C_a S, (C_a)_jk = A_jk sin(a_j − a_k) ȧ_k."""
    _, a_sin = _abs_inertia(robot, absolute_angles(q))
    return _S.T @ (a_sin * (_S @ qdot)[None, :]) @ _S


def bias_forces(robot: Robot, q, qdot):
    """C(q, q̇) q̇."""
    _, a_sin = _abs_inertia(robot, absolute_angles(q))
    adot = _S @ qdot
    return _S.T @ (a_sin @ adot**2)


def gravity_vector(robot: Robot, q):
    """G(q) = ∂V/∂q."""
    return _S.T @ (robot.gravity_weights * np.cos(absolute_angles(q)))


def swing_foot(robot: Robot, q):
    """Swing-foot tip (x, y) relative to the stance foot."""
    a = absolute_angles(q)
    return np.array([robot.length @ np.cos(a), robot.length @ np.sin(a)])


def swing_foot_jacobian(robot: Robot, q):
    """∂p_swing/∂q (2 × 5)."""
    a = absolute_angles(q)
    return np.stack([-robot.length * np.sin(a), robot.length * np.cos(a)]) @ _S


def _com_jacobian_weighted(robot: Robot, q):
    """Σ_i m_i ∂c_i/∂q = m_tot ∂p_com/∂q (2 × 5)."""
    a = absolute_angles(q)
    weights = robot.lever.T @ robot.mass
    return np.stack([-weights * np.sin(a), weights * np.cos(a)]) @ _S


def rigid_impact(robot: Robot, q, qdot):
    """Rigid inelastic no-slip impact with the base (old stance foot) as two extra coordinates.

    Returns (q̇⁺, trailing-foot velocity, impulse (tangential, normal))."""
    m = mass_matrix(robot, q)
    jm = _com_jacobian_weighted(robot, q)
    m_e = np.block([[m, jm.T], [jm, robot.total_mass * np.eye(2)]])
    jac = np.hstack([swing_foot_jacobian(robot, q), np.eye(2)])
    kkt = np.block([[m_e, -jac.T], [jac, np.zeros((2, 2))]])
    rhs = np.concatenate([m_e @ np.concatenate([qdot, np.zeros(2)]), np.zeros(2)])
    sol = np.linalg.solve(kkt, rhs)
    return sol[:5], sol[5:7], sol[7:]


def thesis_impact(robot: Robot, q, qdot):
    """Velocity-preserving impact of the thesis (compatibility only, not physical)."""
    return np.asarray(qdot, dtype=float), -(swing_foot_jacobian(robot, q) @ qdot), np.zeros(2)


_RELABEL = np.zeros((5, 5))
_RELABEL[0, :] = 1.0
_RELABEL[1:, 1:] = -np.eye(4)[::-1]


def relabel(q, qdot, sign):
    """F²⁻³ (sign +1) / F⁴⁻¹ (sign −1): θ⁺ = Σq ± π, q2..5⁺ = −(q5, q4, q3, q2), same map on rates."""
    q_new = _RELABEL @ q
    q_new[0] += sign * math.pi
    return q_new, _RELABEL @ qdot


# ----------------------------------------------------------------------------- Bezier constraints


class _Curve:
    """q2..5 = Φ(θ): Bezier curve in the Bernstein basis over s = (θ − θa)/(θb − θa)."""

    def __init__(self, points, theta_a, theta_b):
        self.points = np.asarray(points, dtype=float)
        self.theta_a = float(theta_a)
        self.theta_b = float(theta_b)
        n = self.points.shape[1] - 1
        self.width = self.theta_b - self.theta_a
        self.d1 = n * np.diff(self.points, axis=1)
        self.d2 = (n - 1) * np.diff(self.d1, axis=1)
        self._basis = [
            (np.array([math.comb(k, i) for i in range(k + 1)], dtype=float), np.arange(k + 1))
            for k in (n, n - 1, n - 2)
        ]
        self.n = n

    def _bern(self, k, s):
        binom, i = self._basis[self.n - k]
        return binom * (1.0 - s) ** (k - i) * s**i

    def __call__(self, theta):
        s = (theta - self.theta_a) / self.width
        n = self.n
        return (
            self.points @ self._bern(n, s),
            (self.d1 @ self._bern(n - 1, s)) / self.width,
            (self.d2 @ self._bern(n - 2, s)) / self.width**2,
        )

    def full(self, theta):
        phi, d1, d2 = self(theta)
        return np.concatenate([[theta], phi]), np.concatenate([[1.0], d1]), np.concatenate([[0.0], d2])


def bezier(points, theta_a, theta_b, theta):
    """(Φ(θ), Φ′(θ), Φ″(θ)) of a Bezier curve (one row of `points` per joint)."""
    return _Curve(points, theta_a, theta_b)(theta)


def double_support_angle(robot: Robot, joints):
    """θ ∈ [0, π) that puts the swing foot on the floor for fixed q2..q5 = `joints`."""
    c = np.concatenate([[0.0], np.cumsum(joints)])
    vx = robot.length @ np.cos(c)
    vy = robot.length @ np.sin(c)
    return float(np.mod(-math.atan2(vy, vx), math.pi))


def alpha_beta_gamma(robot: Robot, curve: _Curve, theta):
    """α, β, γ of α θ̈ + β θ̇² + γ = 0 (passive row of the dynamics along the constraint)."""
    q, dq, ddq = curve.full(theta)
    a = np.cumsum(q)
    a1 = np.cumsum(dq)
    a2 = np.cumsum(ddq)
    d, a_sin = _abs_inertia(robot, a)
    alpha = np.sum(d @ a1)
    beta = np.sum(d @ a2) + np.sum(a_sin @ a1**2)
    gamma = robot.gravity_weights @ np.cos(a)
    return alpha, beta, gamma


# ----------------------------------------------------------------------------- gaits and results


@dataclass
class BaselineGait:
    """Four-phase gait: control points (4 phases, 4 joints, n+1), θ̇0, θe¹, θe³ and the column rules."""

    points: np.ndarray
    thetadot0: float
    theta_e1: float
    theta_e3: float
    continuity: bool = True
    c1_at_stop: bool = False
    hzd_invariance: bool = False
    name: str = "gait"


def gait_from_mapping(entry) -> BaselineGait:
    """A gait from a thesis-format JSON entry (keys P1..P4, thetadot0, theta_e1, theta_e3), from our
    own JSON format (key `phases`), or from any object with attributes `points`, `thetadot0`,
    `theta_e1`, `theta_e3` and optionally `rules` (e.g. a semiquad_jax Gait, duck-typed)."""
    if isinstance(entry, BaselineGait):
        return entry
    if isinstance(entry, dict):
        if "phases" in entry:
            pts = [ph["control_points"] for ph in sorted(entry["phases"], key=lambda p: p["phase"])]
            rules = entry.get("rules", {})
        else:
            pts = [entry[f"P{k}"] for k in range(1, 5)]
            rules = {}
        return BaselineGait(
            np.asarray(pts, dtype=float),
            float(entry["thetadot0"]),
            float(entry["theta_e1"]),
            float(entry["theta_e3"]),
            bool(rules.get("continuity", True)),
            bool(rules.get("c1_at_stop", False)),
            bool(rules.get("hzd_invariance", False)),
            str(entry.get("id", "gait")),
        )
    rules = getattr(entry, "rules", None)
    return BaselineGait(
        np.asarray(entry.points, dtype=float),
        float(entry.thetadot0),
        float(entry.theta_e1),
        float(entry.theta_e3),
        bool(getattr(rules, "continuity", True)),
        bool(getattr(rules, "c1_at_stop", False)),
        bool(getattr(rules, "hzd_invariance", False)),
        str(getattr(entry, "name", "gait")),
    )


@dataclass
class CycleResult:
    """One simulated cycle.  Per-phase arrays have 4 entries; phases after a failure hold NaN.

    Attributes:
        status, failed_phase: first failure (codes as STATUS_NAMES; phase 0 = none, else 1..4).
        durations: phase times [s]; for the failing phase, the time of the failure.
        theta_start, thetadot_start, theta_end, thetadot_end: reduced states at the phase ends
            (θ̇_end before the impact map).
        impact_qdot_plus: relabelled post-impact joint rates after phases 2 and 4, (2, 5).
        impulse: impulse on the landing foot (tangential, normal) [N s], (2, 2).
        total_time: Σ durations if the cycle completed, else NaN.
        theta_final, thetadot_final: reduced state after F⁴⁻¹ (NaN unless completed).
    """

    status: int
    failed_phase: int
    theta0: float
    thetadot0: float
    durations: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    theta_start: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    thetadot_start: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    theta_end: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    thetadot_end: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    phase_status: np.ndarray = field(default_factory=lambda: np.full(4, -1, dtype=int))
    points: np.ndarray | None = None
    impact_qdot_plus: np.ndarray = field(default_factory=lambda: np.full((2, 5), np.nan))
    impulse: np.ndarray = field(default_factory=lambda: np.full((2, 2), np.nan))
    theta_final: float = np.nan
    thetadot_final: float = np.nan
    nfev: int = 0

    @property
    def ok(self) -> bool:
        return self.status == OK

    @property
    def status_name(self) -> str:
        return STATUS_NAMES[self.status]

    @property
    def total_time(self) -> float:
        return float(np.sum(self.durations)) if self.ok else float("nan")

    @property
    def periodicity_residual(self) -> np.ndarray:
        return np.array([self.theta_final - self.theta0, self.thetadot_final - self.thetadot0])


# ----------------------------------------------------------------------------- hybrid simulation


def _event(fn):
    fn.terminal = True
    fn.direction = -1.0  # positive to negative, as direction=False in diffrax
    return fn


def _phase_code(finished, lift, at_rest, touched, near_end, fell, singular):
    """Status of one phase; same precedence as semiquad_jax.hybrid."""
    success = finished and (at_rest if lift else (touched and near_end)) and not (fell or singular)
    if success:
        return OK
    if not finished:
        return SOLVER_FAILURE
    if fell:
        return FELL
    if singular:
        return SINGULAR
    if touched:
        return FOOT_THROUGH_FLOOR
    return NO_STOP if lift else NO_IMPACT


def simulate_cycle(
    gait,
    robot: Robot | None = None,
    impact: str = "rigid",
    rtol: float = 1e-10,
    atol: float = 1e-10,
    method: str = "DOP853",
    max_phase_time: float = 2.0,
    theta_bounds: tuple[float, float] | None = None,
    touchdown_tol: float = 1e-6,
    floor_tolerance: float | None = None,
) -> CycleResult:
    """Simulate one cycle of the four-phase hybrid zero dynamics with `solve_ivp` and events.

    Arguments:
        gait: a BaselineGait, or anything `gait_from_mapping` reads.
        robot: parameters (default Table 1).
        impact: "rigid" (swing-foot height guard, KKT impact) or "thesis" (θ reaches θ_end,
            velocity-preserving impact).
        rtol, atol, method: solve_ivp settings.
        max_phase_time: time limit of each phase [s] (the maximal step is 5 % of it); the
            default follows semiquad_jax.hybrid.SimConfig.
        theta_bounds: (θmin, θmax); default (0, π) in rigid mode and (0, 3.5) in thesis mode.
        touchdown_tol: rigid mode: the impact must happen within this distance [rad] of θ_end.
        floor_tolerance: None: the guards above (rigid: the swing-foot height's root).  A value
            ε [m]: semiquad_jax.hybrid's rule since its floor tolerance: every swing phase ends
            where θ reaches θ_end (both modes), and the swing foot going below −ε fails the
            phase as FOOT_THROUGH_FLOOR (every phase, both modes).
    """
    if impact not in ("rigid", "thesis"):
        raise ValueError(f"`impact` must be 'rigid' or 'thesis', got {impact!r}")
    gait = gait_from_mapping(gait)
    robot = Robot() if robot is None else robot
    rigid = impact == "rigid"
    lo, hi = theta_bounds if theta_bounds is not None else ((0.0, math.pi) if rigid else (0.0, 3.5))
    impact_fn = rigid_impact if rigid else thesis_impact

    points_in = np.array(gait.points, dtype=float)
    degree = points_in.shape[2] - 1
    theta0 = double_support_angle(robot, points_in[0, :, 0])
    theta_b = [
        gait.theta_e1,
        double_support_angle(robot, points_in[1, :, -1]),
        gait.theta_e3,
        double_support_angle(robot, points_in[3, :, -1]),
    ]
    result = CycleResult(status=OK, failed_phase=0, theta0=theta0, thetadot0=gait.thetadot0)
    result.points = points_in.copy()
    valid = (
        np.all(np.isfinite(points_in))
        and np.isfinite(gait.thetadot0)
        and gait.thetadot0 > 0
        and lo < theta0 < hi
        and np.all(np.isfinite(theta_b))
    )
    if not valid:
        result.status, result.failed_phase = INVALID_INPUT, 1
        return result

    theta_s, thetadot_s = theta0, float(gait.thetadot0)
    q_start, slope = points_in[0, :, 0].copy(), np.zeros(4)
    for k in range(4):
        lift, d, tb = LIFT_PHASES[k], PHASE_DIRECTION[k], theta_b[k]
        width = tb - theta_s
        pts = points_in[k].copy()
        if k > 0 and gait.continuity:
            pts[:, 0] = q_start
        if (k in (1, 3) and gait.c1_at_stop) or (k == 2 and gait.hzd_invariance):
            pts[:, 1] = pts[:, 0] + slope * width / degree
        result.points[k] = pts
        result.theta_start[k], result.thetadot_start[k] = theta_s, thetadot_s

        code = None
        if width * d <= 0:
            code = NO_STOP if lift else NO_IMPACT
        else:
            curve = _Curve(pts, theta_s, tb)

            def rhs(t, y, curve=curve):
                alpha, beta, gamma = alpha_beta_gamma(robot, curve, y[0])
                return [y[1], -(beta * y[1] ** 2 + gamma) / alpha]

            alpha0, beta0, gamma0 = alpha_beta_gamma(robot, curve, theta_s)
            thetaddot0 = -(beta0 * thetadot_s**2 + gamma0) / alpha0
            if (not lift) and d * thetaddot0 <= 0:
                code = NO_IMPACT  # a swing phase starts at rest and must accelerate its own way

        if code is not None:
            result.phase_status[k] = code
            result.status, result.failed_phase = code, k + 1
            return result

        def height(t, y, curve=curve):
            phi = curve(y[0])[0]
            return robot.length @ np.sin(np.cumsum(np.concatenate([[y[0]], phi])))

        if floor_tolerance is None and (rigid or lift):
            guard = height
        elif floor_tolerance is not None and lift:

            def guard(t, y):
                return 1.0  # no impact in a lift phase

        else:

            def guard(t, y, d=d, tb=tb):
                return d * (tb - y[0])

        sign_alpha0 = float(np.sign(alpha0))
        eps = floor_tolerance
        events = [
            _event(lambda t, y, d=d: d * y[1]),  # rest: success of a lift, failure of a swing
            _event(guard),
            _event(lambda t, y: y[0] - lo),
            _event(lambda t, y: hi - y[0]),
            _event(lambda t, y, curve=curve, sg=sign_alpha0: alpha_beta_gamma(robot, curve, y[0])[0] * sg),
        ]
        if eps is not None:
            events.append(_event(lambda t, y, height=height, eps=eps: height(t, y) + eps))
        sol = solve_ivp(
            rhs,
            (0.0, max_phase_time),
            [theta_s, thetadot_s],
            method=method,
            rtol=rtol,
            atol=atol,
            max_step=0.05 * max_phase_time,
            events=events,
        )
        result.nfev += sol.nfev
        fired = [len(te) > 0 for te in sol.t_events]
        at_rest, touched, low, high, singular = fired[:5]
        sunk = eps is not None and fired[5]
        theta_e, thetadot_e = float(sol.y[0, -1]), float(sol.y[1, -1])
        near_end = abs(theta_e - tb) <= touchdown_tol if (rigid and eps is None) else True
        code = _phase_code(sol.status >= 0, lift, at_rest, touched, near_end, low or high, singular)
        if sunk and code in (OK, NO_STOP, NO_IMPACT):
            code = FOOT_THROUGH_FLOOR
        result.durations[k] = sol.t[-1]
        result.theta_end[k], result.thetadot_end[k] = theta_e, thetadot_e
        result.phase_status[k] = code
        if code != OK:
            result.status, result.failed_phase = code, k + 1
            return result

        q_minus, dq_minus, _ = curve.full(theta_e)
        if lift:
            theta_s, thetadot_s = theta_e, 0.0
            q_start, slope = q_minus[1:].copy(), dq_minus[1:].copy()
        else:
            qdot_plus, _, impulse = impact_fn(robot, q_minus, dq_minus * thetadot_e)
            q_new, qdot_new = relabel(q_minus, qdot_plus, RELABEL_SIGN[k])
            j = (k - 1) // 2
            result.impact_qdot_plus[j], result.impulse[j] = qdot_new, impulse
            theta_s, thetadot_s = float(q_new[0]), float(qdot_new[0])
            rate = qdot_new[0] if qdot_new[0] != 0 else 1.0
            q_start, slope = q_new[1:].copy(), qdot_new[1:] / rate
            if not np.all(np.isfinite(np.concatenate([q_new, qdot_new]))):
                result.status, result.failed_phase = SOLVER_FAILURE, k + 1
                return result

    result.theta_final, result.thetadot_final = theta_s, thetadot_s
    return result


def evaluate_batch(gaits, robot: Robot | None = None, **kwargs) -> list[CycleResult]:
    """`simulate_cycle` for each gait of a list (a plain loop: the baseline of the benchmark)."""
    robot = Robot() if robot is None else robot
    return [simulate_cycle(g, robot, **kwargs) for g in gaits]
