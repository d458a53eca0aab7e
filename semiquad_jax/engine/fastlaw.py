"""The toolkit's torque laws evaluated in numpy, for the MuJoCo loop's one call per control period.

A walk evaluates its law ~4000 times a gait cycle (every 0.25 ms).  On a CPU one call of the
jitted JAX law costs 170–300 µs, nearly all of it XLA's per-operation dispatch of some 300 tiny
kernels (the 5×5 dynamics, three interpolations, two LU solves), which made the law four fifths of
a walk's time.  The same arithmetic on small numpy arrays costs a few tens of µs.  This module
evaluates the laws whose form the toolkit defines (:class:`semiquad_jax.full.NominalTorque`,
:class:`semiquad_jax.full.ConstraintPD`,
:class:`semiquad_jax.control.closed_loop.TransverseFeedback`, plain and contact-aware) from the same
formulas:

* the dynamics terms from the link Jacobians in closed form: with a = cumsum(q), S the
  lower-triangular ones (ȧ = S q̇), C[i, j] the lever of link i's centre of mass on angle a_j (l_j
  for j < i, the centre offset for j = i) and W = Cᵀ diag(m) C,
  M = Sᵀ (W ∘ cos(a_j − a_j′) + diag(I)) S + N I_m diag(0, 1, 1, 1, 1),
  C q̇ = Sᵀ (W ∘ sin(a_j − a_j′)) ȧ², G = g Sᵀ (Cᵀm ∘ cos a) — what
  :func:`semiquad_jax.model.dynamics_terms` gets by automatic differentiation;
* the Bezier constraint, the Hermite table of Y*, the interpolated gain and the computed torque
  as in :mod:`semiquad_jax.control.transverse`;
* for the contact-aware law the stance reaction m_tot (p̈_c + g e_y) in closed form and the same
  line search for the feedback's scale.

``tests/test_engine_fastlaw.py`` holds them against the JAX laws at random states in every phase.
:func:`numpy_law` returns None for any other law; :class:`.law.CompiledLaw` then jits it.
"""

from __future__ import annotations

import bisect
import math
from itertools import accumulate

import numpy as np

from ..gait import PHASE_DIRECTION
from ..hybrid import HybridSolution
from ..params import RobotParams

__all__ = ["NumpyDynamics", "NumpyCurves", "numpy_law"]

_R4, _R5, _DOWN5 = range(4), range(5), (4, 3, 2, 1, 0)
_S = np.tril(np.ones((5, 5)))
_ST = np.ascontiguousarray(_S.T)


class NumpyDynamics:
    """M(q), C(q, q̇) q̇ and G(q) of the single-support model for one parameter set."""

    def __init__(self, params: RobotParams):
        mass = np.asarray(params.mass, dtype=float)
        length = np.asarray(params.length, dtype=float)
        com = np.asarray(params.com, dtype=float)
        offset = np.concatenate([length[:3] - com[:3], com[3:]])
        lever = np.tril(np.broadcast_to(length, (5, 5)), -1) + np.diag(offset)  # C[i, j]
        self.w = lever.T @ (mass[:, None] * lever)
        self.com_lever = lever.T @ mass  # m_tot p_c = Σ_j com_lever_j (cos a_j, sin a_j)
        self.gravity = float(params.gravity)
        self.total_mass = float(mass.sum())
        self.gm = self.gravity * self.com_lever
        self.inertia = np.diag(np.asarray(params.inertia, dtype=float))
        rotor = float(params.gear_ratio) * float(params.rotor_inertia)
        self.rotor = rotor * np.diag([0.0, 1, 1, 1, 1]) if rotor else None

    def _parts(self, q, qdot):
        """(M, the a-space Coriolis vector (W ∘ sin(a_j − a_j′)) ȧ², cos a)."""
        a = _S @ q
        adot = _S @ qdot
        da = np.subtract.outer(a, a)
        mass = _ST @ (self.w * np.cos(da) + self.inertia) @ _S
        if self.rotor is not None:
            mass = mass + self.rotor
        return mass, (self.w * np.sin(da)) @ (adot * adot), np.cos(a)

    def terms(self, q, qdot):
        """(M (5, 5), C q̇ (5,), G (5,))."""
        mass, coriolis, cos_a = self._parts(q, qdot)
        return mass, _ST @ coriolis, _ST @ (self.gm * cos_a)

    def mass_and_h(self, q, qdot):
        """(M, h = C q̇ + G), with one product fewer than :meth:`terms`."""
        mass, coriolis, cos_a = self._parts(q, qdot)
        return mass, _ST @ (coriolis + self.gm * cos_a)

    def stance_force(self, q, qdot, qddot):
        """(F_t, F_n) [N] on the stance foot, m_tot (p̈_c + g e_y)
        (:func:`semiquad_jax.model.stance_foot_force`): with a = S q, m_tot p_c = Σ_j c_j (cos a_j,
        sin a_j) for c = Cᵀm, so m_tot p̈_c = Σ_j c_j (−sin a_j ä_j − cos a_j ȧ_j², cos a_j ä_j −
        sin a_j ȧ_j²) — affine in q̈, the form the contact-aware law evaluates in floats."""
        a, adot, addot = _S @ q, _S @ qdot, _S @ qddot
        cos_a, sin_a, sq = np.cos(a), np.sin(a), adot * adot
        c = self.com_lever
        f_t = -c @ (sin_a * addot + cos_a * sq)
        f_n = c @ (cos_a * addot - sin_a * sq) + self.total_mass * self.gravity
        return float(f_t), float(f_n)


class NumpyCurves:
    """The phases' constraints Φ_k(θ), Φ′_k, Φ″_k (the Bezier curves of :mod:`semiquad_jax.bezier`).

    Each phase's curve and its two derivatives are one (12, n + 1) matrix of coefficients of the
    powers of s = (θ − θa)/(θb − θa), so that an evaluation is one vector of powers and one
    product (the Bernstein form converted once: binomial sums, exact in exact arithmetic)."""

    def __init__(self, sol: HybridSolution):
        ph = sol.phases
        points = np.asarray(ph.points, dtype=float)  # (4 phases, 4 joints, n + 1)
        n = points.shape[-1] - 1
        self.theta_a = np.asarray(ph.theta_a, dtype=float).tolist()
        width = np.asarray(ph.theta_b, dtype=float) - np.asarray(ph.theta_a, dtype=float)
        self.width = width.tolist()
        # Bernstein → power basis: b_i(s) = Σ_{j ≥ i} C(n, j) C(j, i) (−1)^(j−i) s^j.
        to_power = np.array(
            [
                [
                    math.comb(n, j) * math.comb(j, i) * (-1.0) ** (j - i) if j >= i else 0.0
                    for j in range(n + 1)
                ]
                for i in range(n + 1)
            ]
        )
        value = points @ to_power  # (4, 4, n + 1): coefficients of s^j
        powers = np.arange(n + 1, dtype=float)
        first = np.zeros_like(value)
        first[..., :-1] = value[..., 1:] * powers[1:]
        second = np.zeros_like(value)
        second[..., :-1] = first[..., 1:] * powers[1:]
        scale = np.stack([np.ones_like(width), 1.0 / width, 1.0 / width**2], axis=1)  # (4, 3)
        self.coefficients = (np.stack([value, first, second], axis=1) * scale[:, :, None, None]).reshape(
            4, 12, n + 1
        )
        self.powers = powers

    def __call__(self, k: int, theta: float):
        s = (theta - self.theta_a[k]) / self.width[k]
        out = self.coefficients[k] @ (s**self.powers)
        return out[:4], out[4:8], out[8:]


def _computed_torque(dyn, q, qdot, dphi, ddphi, ydd):
    """u with ÿ = `ydd` for y = q_{2..5} − Φ(θ)
    (:func:`semiquad_jax.control.transverse.feedback_linearising_torque`).

    u = N⁻¹(ÿ + Φ″θ̇² + L M⁻¹ h) with N = L M⁻¹ B is the u of M q̈ + h = B u with L q̈ = w,
    w = ÿ + Φ″θ̇², L = [−Φ′, I4]: then q̈_{2..5} = w + Φ′ q̈1, the passive first row gives
    q̈1 = −(h1 + M_1,2..5 · w) / (M11 + M_1,2..5 · Φ′), and u = M_2..5 q̈ + h_2..5."""
    mass, h = dyn.mass_and_h(q, qdot)
    w = ydd + ddphi * (qdot[0] * qdot[0])
    row = mass[0, 1:]
    qdd0 = -(h[0] + row @ w) / (mass[0, 0] + row @ dphi)
    qdd = np.empty(5)
    qdd[0], qdd[1:] = qdd0, w + dphi * qdd0
    return mass[1:] @ qdd + h[1:]


def _segment(xs: list, x: float) -> int:
    """i with xs[i] ≤ x < xs[i + 1] for x inside the increasing nodes `xs`, clipped to [0, N − 2]."""
    return min(max(bisect.bisect_right(xs, x) - 1, 0), len(xs) - 2)


class _Table:
    """Per-phase node tables of a TransverseFeedback as Python lists (scalar lookups in µs)."""

    def __init__(self, t, theta, thetadot, slope, gain, direction):
        self.direction = direction
        self.t = t.tolist()
        self.key = (direction * theta).tolist()  # d θ*, increasing along the phase
        self.gain = gain
        flip = theta[-1] < theta[0]
        order = slice(None, None, -1) if flip else slice(None)
        self.xs, self.ys, self.ds = (v[order].tolist() for v in (theta, thetadot**2, slope))

    def projection(self, theta: float) -> float:
        """τ(θ), the nominal time at which the orbit has θ, clamped (jnp.interp)."""
        x, xp, fp = self.direction * theta, self.key, self.t
        if x <= xp[0]:
            return fp[0]
        if x >= xp[-1]:
            return fp[-1]
        i = _segment(xp, x)
        return fp[i] + (x - xp[i]) / (xp[i + 1] - xp[i]) * (fp[i + 1] - fp[i])

    def gain_times(self, tau: float, x_perp):
        """K(τ) x⊥, K linearly interpolated in time and clamped (control.transverse.interpolate_gain)."""
        t = self.t
        if tau <= t[0]:
            return self.gain[0] @ x_perp
        if tau >= t[-1]:
            return self.gain[-1] @ x_perp
        i = _segment(t, tau)
        a, b = self.gain[i] @ x_perp, self.gain[i + 1] @ x_perp
        return a + (tau - t[i]) / (t[i + 1] - t[i]) * (b - a)

    def speed(self, theta: float) -> float:
        """Y*(θ) (control.transverse.hermite_speed: cubic Hermite, linear beyond the nodes)."""
        xs, ys, ds = self.xs, self.ys, self.ds
        if theta < xs[0]:
            return ys[0] + ds[0] * (theta - xs[0])
        if theta > xs[-1]:
            return ys[-1] + ds[-1] * (theta - xs[-1])
        i = min(max(bisect.bisect_left(xs, theta) - 1, 0), len(xs) - 2)
        h = xs[i + 1] - xs[i]
        s = (theta - xs[i]) / h
        s2 = s * s
        s3 = s2 * s
        return (
            (2 * s3 - 3 * s2 + 1) * ys[i]
            + (s3 - 2 * s2 + s) * h * ds[i]
            + (-2 * s3 + 3 * s2) * ys[i + 1]
            + (s3 - s2) * h * ds[i + 1]
        )


class _Transverse:
    """TransverseFeedback: v = K(τ(θ)) x⊥, u = N⁻¹(v − ℛ)."""

    uses_z = False

    def __init__(self, law, dyn, curves, torque_limit):
        self.dyn, self.curves = dyn, curves
        self.stance_limits = law.stance_limits
        if law.stance_limits is not None:  # the contact-aware law's constants as Python floats
            self._mu, self._n_min = (float(v) for v in law.stance_limits)
            self._scalar = (
                dyn.w.tolist(),
                np.diag(dyn.inertia).tolist(),
                0.0 if dyn.rotor is None else float(dyn.rotor[1, 1]),
                dyn.gm.tolist(),
                dyn.com_lever.tolist(),
                dyn.total_mass * dyn.gravity,
            )
        self.torque_limit = float(torque_limit)
        arrays = [np.asarray(v, dtype=float) for v in (law.t, law.theta, law.thetadot, law.y_slope, law.gain)]
        self.tables = [_Table(*(v[k] for v in arrays), float(PHASE_DIRECTION[k])) for k in range(4)]
        self.x_perp = np.empty(9)

    def __call__(self, k, t, q, qdot, z):
        table, theta, x_perp = self.tables[k], float(q[0]), self.x_perp
        phi, dphi, ddphi = self.curves(k, theta)
        x_perp[0] = qdot[0] * qdot[0] - table.speed(theta)
        x_perp[1:5] = q[1:] - phi
        x_perp[5:] = qdot[1:] - dphi * qdot[0]
        v = table.gain_times(table.projection(theta), x_perp)
        if self.stance_limits is None:
            return _computed_torque(self.dyn, q, qdot, dphi, ddphi, v)
        return self._contact_aware(q, qdot, dphi, ddphi, v)

    def _contact_aware(self, q, qdot, dphi, ddphi, v):
        """TransverseFeedback._contact_aware: v scaled by the largest s ∈ [0, 1] that keeps the
        stance reaction in the cone |F_t| ≤ μ' F_n, F_n ≥ N_min and the torques within the limit
        (a constraint violated at s = 0 is left out).

        In Python floats, not numpy: the arithmetic is that of :class:`NumpyDynamics` and
        :func:`_computed_torque` (M = Sᵀ X S as suffix sums, X = W ∘ cos(a_i − a_j) +
        diag(I) by the angle-difference identities; the computed torque is linear in ÿ, so u, q̈
        and F are affine in s: row 0 below is the motion at s = 0, ÿ = 0, row 1 its change per unit
        s, ÿ = v), at half the cost of some sixty numpy calls on 5-vectors (31 against 67 µs)."""
        w, inertia, rotor, gm, com, mg = self._scalar
        cos, sin = math.cos, math.sin
        ql, qdl = q.tolist(), qdot.tolist()
        a, ad = list(accumulate(ql)), list(accumulate(qdl))
        c, s, sq = [cos(x) for x in a], [sin(x) for x in a], [x * x for x in ad]
        suffix_rows, coriolis = [], []
        for i in _R5:  # row suffix sums of X; the a-space Coriolis vector (W ∘ sin(a_i − a_j)) ȧ²
            ci, si, wi = c[i], s[i], w[i]
            row = [wi[j] * (ci * c[j] + si * s[j]) for j in _R5]
            row[i] = wi[i] + inertia[i]
            coriolis.append(sum([wi[j] * (si * c[j] - ci * s[j]) * sq[j] for j in _R5]))
            acc, suf = 0.0, [0.0] * 5
            for j in _DOWN5:
                acc += row[j]
                suf[j] = acc
            suffix_rows.append(suf)
        mass, acc = [None] * 5, [0.0] * 5
        for i in _DOWN5:  # M[i][j] = Σ_{p ≥ i} suffix_rows[p][j], plus the rotors on q2..q5
            acc = [acc[j] + suffix_rows[i][j] for j in _R5]
            mass[i] = [acc[j] + (rotor if i == j and i > 0 else 0.0) for j in _R5]
        h, jt, jn, total, st, sn = [0.0] * 5, [0.0] * 5, [0.0] * 5, 0.0, 0.0, 0.0
        for i in _DOWN5:  # h = Sᵀ(Coriolis + G); the reaction's rows J = [−c∘sin a; c∘cos a] S
            total += coriolis[i] + gm[i] * c[i]
            st -= com[i] * s[i]
            sn += com[i] * c[i]
            h[i], jt[i], jn[i] = total, st, sn
        bt = -sum([com[i] * c[i] * sq[i] for i in _R5])
        bn = mg - sum([com[i] * s[i] * sq[i] for i in _R5])
        d1, vv = dphi.tolist(), v.tolist()
        w0 = (ddphi * (qdl[0] * qdl[0])).tolist()
        m0 = mass[0]
        den = m0[0] + sum([m0[j + 1] * d1[j] for j in _R4])
        f0 = -(h[0] + sum([m0[j + 1] * w0[j] for j in _R4])) / den
        f1 = -sum([m0[j + 1] * vv[j] for j in _R4]) / den
        qa = [f0] + [w0[j] + d1[j] * f0 for j in _R4]
        qb = [f1] + [vv[j] + d1[j] * f1 for j in _R4]
        u0 = [sum([mass[i][j] * qa[j] for j in _R5]) + h[i] for i in (1, 2, 3, 4)]
        du = [sum([mass[i][j] * qb[j] for j in _R5]) for i in (1, 2, 3, 4)]
        ft0 = sum([jt[j] * qa[j] for j in _R5]) + bt
        fn0 = sum([jn[j] * qa[j] for j in _R5]) + bn
        ft1 = sum([jt[j] * qb[j] for j in _R5])
        fn1 = sum([jn[j] * qb[j] for j in _R5])
        mu, n_min, lim = self._mu, self._n_min, self.torque_limit
        c0 = [fn0 - n_min, mu * fn0 - ft0, mu * fn0 + ft0] + [lim - x for x in u0] + [lim + x for x in u0]
        dc = [fn1, mu * fn1 - ft1, mu * fn1 + ft1] + [-x for x in du] + du
        scale = 1.0
        for m, dm in zip(c0, dc, strict=True):
            if m >= 0.0 and m + dm < 0.0:
                scale = min(scale, m / -dm)
        scale = max(scale, 0.0)
        return np.array([u0[i] + scale * du[i] for i in _R4])


class _ConstraintPD:
    """ConstraintPD: ÿ = −kp y − kd ẏ."""

    uses_z = False

    def __init__(self, law, dyn, curves, torque_limit):
        self.dyn, self.curves = dyn, curves
        self.kp, self.kd = float(law.kp), float(law.kd)

    def __call__(self, k, t, q, qdot, z):
        phi, dphi, ddphi = self.curves(k, float(q[0]))
        ydd = -self.kp * (q[1:] - phi) - self.kd * (qdot[1:] - dphi * qdot[0])
        return _computed_torque(self.dyn, q, qdot, dphi, ddphi, ydd)


class _Nominal:
    """NominalTorque: the torques of the nominal reduced motion at z = (θ, θ̇)."""

    uses_z = True

    def __init__(self, law, dyn, curves, torque_limit):
        self.dyn, self.curves = dyn, curves

    def __call__(self, k, t, q, qdot, z):
        return reduced_field(self.dyn, self.curves, k, z[0], z[1])[1]


def reduced_field(dyn, curves, k, theta, thetadot):
    """(θ̈, torques) along the constraint of phase k (:func:`semiquad_jax.hybrid._reduced_field`)."""
    phi, d1, d2 = curves(k, theta)
    q = np.concatenate([[theta], phi])
    dq = np.concatenate([[1.0], d1])
    ddq = np.concatenate([[0.0], d2])
    mass, bias, grav = dyn.terms(q, dq)  # bias = C(q̄, q̄′) q̄′, scales with θ̇²
    alpha = mass[0] @ dq
    beta = mass[0] @ ddq + bias[0]
    thetaddot = -(beta * thetadot**2 + grav[0]) / alpha
    generalized = mass @ (dq * thetaddot + ddq * thetadot**2) + bias * thetadot**2 + grav
    return thetaddot, generalized[1:]


def numpy_law(law, sol: HybridSolution, params: RobotParams):
    """The numpy form of `law` (a callable (k, t, q, q̇, z) → u, unsaturated, with `uses_z`), or
    None when `law` is not one of the toolkit's laws named in the module docstring."""
    from ..control.closed_loop import TransverseFeedback
    from ..full import ConstraintPD, NominalTorque

    kinds = {TransverseFeedback: _Transverse, ConstraintPD: _ConstraintPD, NominalTorque: _Nominal}
    kind = kinds.get(type(law))
    if kind is None:
        return None
    return kind(law, NumpyDynamics(params), NumpyCurves(sol), params.torque_limit)
