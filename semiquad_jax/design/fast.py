"""The θ-domain fast path: one gait cycle by spectral quadrature, no ODE solver, no events.

With Y = θ̇², the reduced dynamics dY/dθ = −2(βY + γ)/α is linear in Y (docs/model.md §5), so each
phase is solved in closed form up to quadrature.  Here the stop points of the lift phases are
*design variables*: phase 1 is the curve over [θ0, θ*₁] with θ*₁ = θe¹ and phase 3 over
[θ⁺, θ*₃] with θ*₃ = θe³, so every interval is known before integrating, and

* phase 1 stops at θ*₁ exactly when θ̇0² = S₁(θ*₁)  — θ̇0 is *derived*, not a variable;
* phases 2 and 4 start at rest, Y = −ψ S; they must keep Y > 0 until their impact;
* phase 3 stops at θ*₃ when r₃ = θ̇⁺² − S₃(θ*₃) = 0 — an equality constraint; its speed
  profile is taken from the rest end (Y(θ*₃) = 0), so r₃ shows at the phase start only;
* periodicity: θ̇ after the closing impact equals θ̇0.

Each phase is mapped to w ∈ [0, 1] with θ(w) = e + (o − e) w², e the phase's rest end and o the
other end, so that near a stop Y ∝ w² and the time integrand dt/dw = 2|o − e| w / √Y is smooth;
all integrals are Chebyshev–Lobatto spectral quadratures in w (cumulative integration matrix,
Clenshaw–Curtis weights), with the time integrand's limit at the stop in closed form.  The
column rules (continuity, C¹ at the stops, HZD impact invariance) are applied in closed form.
The event-based :func:`~semiquad_jax.hybrid.simulate_reduced` remains the simulator of record:
every designed gait is verified with it.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero
from jax.flatten_util import ravel_pytree
from numpy.polynomial import chebyshev as cheb

from .. import model
from ..gait import PHASE_DIRECTION, Gait, PhaseCurve, double_support_angle
from ..impact import impact_map, relabel
from ..params import RobotParams

__all__ = ["fast_cycle", "chebyshev_operators", "closing_impact_direction", "chunked_vmap"]


def _bernstein(degree: int, s):
    """Bernstein basis with Python-int powers: `bezier.bernstein` uses s**i with an integer
    *array* i, whose derivative at s = 0 or 1 is 0·∞ = NaN; the fast path evaluates exactly there."""
    binom = [math.comb(degree, k) for k in range(degree + 1)]
    return jnp.stack([binom[k] * (1.0 - s) ** (degree - k) * s**k for k in range(degree + 1)])


class _Curve(PhaseCurve):
    """A :class:`PhaseCurve` whose evaluation has finite derivatives at the interval ends."""

    __slots__ = ()

    def __call__(self, theta):
        p = self.points
        n = p.shape[-1] - 1
        width = self.theta_b - self.theta_a
        s = (theta - self.theta_a) / width
        d1 = n * (p[:, 1:] - p[:, :-1])
        d2 = (n - 1) * (d1[:, 1:] - d1[:, :-1])
        return (
            p @ _bernstein(n, s),
            (d1 @ _bernstein(n - 1, s)) / width,
            (d2 @ _bernstein(n - 2, s)) / width**2,
        )


@functools.lru_cache(maxsize=32)
def _chebyshev_numpy(nodes: int):
    n = nodes - 1
    x = -np.cos(np.pi * np.arange(nodes) / n)  # ascending, −1..1
    vinv = np.linalg.inv(cheb.chebvander(x, n))
    q = np.empty((nodes, nodes))
    for j in range(nodes):
        q[:, j] = cheb.chebval(x, cheb.chebint(vinv[:, j], lbnd=-1.0))
    w = 0.5 * (x + 1.0)
    q = 0.5 * q  # dw = dx / 2
    return w, q


def chebyshev_operators(nodes: int):
    """Chebyshev–Lobatto nodes on [0, 1], the cumulative integration matrix Q with
    (Q f)_j ≈ ∫_0^{w_j} f dw, and the Clenshaw–Curtis weights (last row of Q)."""
    w, q = _chebyshev_numpy(nodes)
    return jnp.asarray(w), jnp.asarray(q), jnp.asarray(q[-1])


def _chain_constants(params):
    """Constants of the closed-form chain algebra.  Link i's centre of mass is
    p_ci = Σ_j W_ij u(a_j), u(a) = (cos a, sin a), a = S q the absolute angles (S lower-triangular
    ones), W_ij = l_j for j < i and the centre offset for j = i.  Then (docs/model.md §2, the energies
    of model.py written out) M = Sᵀ (K ∘ cos(a_j − a_l) + diag I) S + N I_m diag(0, 1, 1, 1, 1),
    C(q, q̇) q̇ = Sᵀ (K ∘ sin(a_j − a_l)) ȧ², G = g Sᵀ (w ∘ cos a), with K = Wᵀ diag(m) W and
    w = Wᵀ m; the stance-foot force is Σ_j w_j (u′(a_j) ä_j − u(a_j) ȧ_j²) + m_tot g e_y.

    With concrete parameters (the usual case: closed over, not traced) K and w are numpy arrays,
    so that their entries enter the compiled cycle as literals."""
    traced = any(isinstance(v, jax.core.Tracer) for v in (params.length, params.com, params.mass))
    xp = jnp if traced else np
    length, com, mass = (xp.asarray(v) for v in (params.length, params.com, params.mass))
    offset = xp.concatenate([length[:3] - com[:3], com[3:]])
    weights = xp.tril(xp.ones((5, 5)), -1) * length[None, :] + xp.diag(offset)
    k = weights.T @ (mass[:, None] * weights)
    return k, weights.T @ mass


def _partial_sums(x):
    """Cumulative sums along the first (short) axis, unrolled: `jnp.cumsum` lowers to a
    reduce-window on CPU, which XLA does not fuse with its neighbours."""
    out = [x[0]]
    for row in x[1:]:
        out.append(out[-1] + row)
    return jnp.stack(out)


# cos and sin by Cody–Waite reduction to |r| ≤ π/4 and Taylor polynomials (truncation below
# |r|^17/17! ≈ 5e-17): XLA's float64 cos and sin on CPU are scalar library calls, 10–17 ns each,
# half of a value-only cycle; these take 5.4 ns a (cos, sin) pair against 19.9 (2e6 values), and
# stay within 2.5e-16 of numpy's (tests/test_fast_terms.py; 1.1e-16 measured on [−20, 20]).
_PIO2_HI, _PIO2_LO = 1.57079632673412561417e00, 6.07710050650619224932e-11
_SIN_TAYLOR = tuple((-1) ** i / math.factorial(2 * i + 1) for i in range(8))  # r, r³, …, r¹⁵
_COS_TAYLOR = tuple((-1) ** i / math.factorial(2 * i) for i in range(9))  # 1, r², …, r¹⁶


def _horner(coefficients, z):
    out = coefficients[-1]
    for c in coefficients[-2::-1]:
        out = out * z + c
    return out


@jax.custom_jvp
def cos_sin(x):
    """(cos x, sin x) for float64 x of moderate size (|x| < 1e6), within 2.5e-16 of numpy's: one
    range reduction and two short polynomials, vectorised by XLA; the derivative reuses the values."""
    k = jnp.round(x * (2.0 / math.pi))
    r = (x - k * _PIO2_HI) - k * _PIO2_LO
    z = r * r
    s, c = r * _horner(_SIN_TAYLOR, z), _horner(_COS_TAYLOR, z)
    quadrant = jnp.bitwise_and(k.astype(jnp.int32), 3)
    sin = jnp.where(quadrant == 0, s, jnp.where(quadrant == 1, c, jnp.where(quadrant == 2, -s, -c)))
    cos = jnp.where(quadrant == 0, c, jnp.where(quadrant == 1, -s, jnp.where(quadrant == 2, -c, s)))
    return cos, sin


@cos_sin.defjvp
def _cos_sin_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    c, s = cos_sin(x)
    return (c, s), (-s * dx, c * dx)


def node_terms(params, curve: PhaseCurve, theta, basis=None) -> dict:
    """The model's terms at the nodes `theta` (N,) of one phase, in one pass: α, β, γ of the
    passive row (what the quadrature needs) and the pieces :func:`node_samples` turns into
    torques and forces once Y is known (no second evaluation of M, C, G).

    The curve is evaluated by `basis` (the Bernstein matrices of :func:`node_basis` at the
    phase's fixed node parameters) where given, else at `theta`.  Returned arrays are (…, N), the
    node axis last; inside, per-segment arrays are (N, 5), the segment axis minor, so that every
    product with a (5, 5) constant (S, K) is one matrix product on contiguous rows."""
    p = curve.points
    width = curve.theta_b - curve.theta_a
    if basis is None:
        s = (theta - curve.theta_a) / width
        n = p.shape[-1] - 1
        basis = (_bernstein(n, s), _bernstein(n - 1, s), _bernstein(n - 2, s))
    b0, b1, b2 = basis
    n = p.shape[-1] - 1
    d1 = n * (p[:, 1:] - p[:, :-1])
    d2 = (n - 1) * (d1[:, 1:] - d1[:, :-1])
    phi, dphi, ddphi = p @ b0, (d1 @ b1) / width, (d2 @ b2) / width**2  # (4, N)
    lower = np.tril(np.ones((5, 5)))  # S: a = S q
    zero = jnp.zeros_like(theta)[:, None]
    a = jnp.concatenate([theta[:, None], phi.T], axis=1) @ lower.T  # absolute angles (N, 5)
    rate = 1.0 + jnp.concatenate([zero, dphi.T], axis=1) @ lower.T  # ȧ/θ̇
    curv = jnp.concatenate([zero, ddphi.T], axis=1) @ lower.T  # S q̄″
    k, wm = _chain_constants(params)
    c, sn = cos_sin(a)
    sq = rate**2
    # K ∘ cos(a_j − a_l) = diag(c) K diag(c) + diag(s) K diag(s) and K ∘ sin(a_j − a_l) =
    # diag(s) K diag(c) − diag(c) K diag(s).  The passive row (α, β: sums over the segments)
    # needs only Kc and Ks (K is symmetric): α = Σ_j ȧ_j (c_j (Kc)_j + s_j (Ks)_j + I_j), and
    # likewise β; the per-segment vectors the torques need take six products of K with node
    # vectors, which a caller that needs no torques never computes (XLA drops them).
    inertia = params.inertia
    kc, ks = c @ k.T, sn @ k.T
    diagonal = c * kc + sn * ks + inertia  # the diagonal of X = K ∘ cos + diag I
    cross = c * ks - sn * kc  # Σ_j ȧ_j² cross_j: the passive row of C q̄′ q̄′
    kx = [v @ k.T for v in (c * rate, sn * rate, c * curv, sn * curv, c * sq, sn * sq)]  # (N, 5) each
    v_rate = c * kx[0] + sn * kx[1] + inertia * rate  # X S q̄′ (segment space), X = K ∘ cos + diag I
    v_second = c * kx[2] + sn * kx[3] + inertia * curv + sn * kx[4] - c * kx[5]  # + C q̄′ q̄′
    v_grav = params.gravity * wm * c
    ws, wc = wm * sn, wm * c
    heights = (params.length * sn) @ lower.T  # joints 1..5 (5 = swing foot)
    return dict(
        theta=theta,
        dphi=dphi,
        ddphi=ddphi,
        # Row 1 of Sᵀ(·) is the sum over segments.
        alpha=jnp.sum(rate * diagonal, axis=1),
        beta=jnp.sum(curv * diagonal + sq * cross, axis=1),
        gamma=jnp.sum(v_grav, axis=1),
        v_rate=v_rate.T,
        v_second=v_second.T,
        v_grav=v_grav.T,
        # Force pieces: F = θ̈ f_acc + Y f_vel + m_tot g e_y.
        f_acc=jnp.stack([-jnp.sum(ws * rate, axis=1), jnp.sum(wc * rate, axis=1)]),
        f_vel=jnp.stack(
            [
                -jnp.sum(ws * curv + wc * sq, axis=1),
                jnp.sum(wc * curv - ws * sq, axis=1),
            ]
        ),
        foot_height=heights[:, 4],
        joint_height=jnp.min(heights[:, :4], axis=1),
    )


def node_basis(degree: int, nodes: int) -> dict:
    """Bernstein matrices (b_n, b_{n−1}, b_{n−2}), each (n+1−k, N), at the fixed node parameters
    of the phases: s = w² for a swing phase (rest end at the curve's start) and s = 1 − w² for a
    lift phase (rest end at the curve's end)."""
    w = _chebyshev_numpy(nodes)[0]

    def mats(s):
        return tuple(
            jnp.asarray(np.stack([math.comb(m, i) * (1.0 - s) ** (m - i) * s**i for i in range(m + 1)]))
            for m in (degree, degree - 1, degree - 2)
        )

    return {"swing": mats(w**2), "lift": mats(1.0 - w**2)}


def phase_quadrature(a, b, g, delta, lift: bool, ops, y_start=0.0) -> dict:
    """The spectral integrals of one phase on the w grid from α, β, γ at its nodes; `delta` is
    o − e (other end minus rest end).  Returns ψ, the source S, Y and dθ/dw at the nodes."""
    w, q, cc = ops
    dtheta_dw = 2.0 * delta * w
    f_beta = (b / a) * dtheta_dw
    # Integrals from the phase start: w = 1 for a lift phase (starts at o), w = 0 for a swing.
    cum = q @ f_beta
    from_start = cum - cum[-1] if lift else cum
    # Clipped exponent: only reached near a singular α (|∫β/α| is O(1) on sensible curves);
    # keeps far-off batch members finite.
    psi = jnp.exp(jnp.clip(-2.0 * from_start, -60.0, 60.0))
    f_src = (2.0 * g / a) / psi * dtheta_dw
    cum_s = q @ f_src
    source = cum_s - cum_s[-1] if lift else cum_s
    y = psi * (y_start - source)
    return dict(psi=psi, source=source, y=y, dtheta_dw=dtheta_dw)


def _phase(params, curve: PhaseCurve, rest_end, other_end, y_start, lift: bool, ops, basis=None):
    """Solve one phase on the w grid. Returns a dict of node values and integrals."""
    w = ops[0]
    theta = rest_end + (other_end - rest_end) * w**2
    terms = node_terms(params, curve, theta, basis)
    quad = phase_quadrature(
        terms["alpha"], terms["beta"], terms["gamma"], other_end - rest_end, lift, ops, y_start
    )
    return dict(terms, **quad)


def node_samples(params, terms: dict, y, direction) -> tuple:
    """Torques (N, 4), swing-foot height, lowest joint height, stance-foot force (N, 2) and Φ′
    (N, 4) at the nodes of one phase, from its node terms and Y = θ̇² (Y = 0 at the rest node):
    M q̈ + C q̇ + G with q̈ = q̄′θ̈ + q̄″Y and C q̇ = Y C(q̄′) q̄′, θ̈ = −(βY + γ)/α."""
    del direction  # the torques and forces depend on θ̇² only
    acc = -(terms["beta"] * y + terms["gamma"]) / terms["alpha"]
    seg = terms["v_rate"] * acc + terms["v_second"] * y + terms["v_grav"]
    generalized = _partial_sums(seg[::-1])[::-1]  # Sᵀ: sums over the segments j ≥ k
    qdd = terms["dphi"] * acc + terms["ddphi"] * y
    tau = generalized[1:] + params.gear_ratio * params.rotor_inertia * qdd
    mass = jnp.sum(params.mass)
    force = terms["f_acc"] * acc + terms["f_vel"] * y + jnp.stack([0.0, mass * params.gravity])[:, None]
    return tau.T, terms["foot_height"], terms["joint_height"], force.T, terms["dphi"].T


def _phase_block(params, points, rest_end, other_end, lift: bool, direction, ops, basis) -> dict:
    """Everything of one phase that depends on its own curve alone (`points` over its interval,
    rest end and other end): the node terms and the quadrature, Y from the rest end, the phase
    time, the samples and the phase's parts of the energy integrals.  Only ``source0`` (S at the
    rest end, the stop condition of a lift phase) and ``y_last`` (Y at w = 1, the impact rate of a
    swing phase) couple it to the other phases."""
    w, _, cc = ops
    ends = (other_end, rest_end) if lift else (rest_end, other_end)
    curve = _Curve(points, *ends)
    ph = _phase(params, curve, rest_end, other_end, 0.0, lift, ops, basis)
    if lift:  # Y from the rest end: Y(rest) = 0, the start rate √S(rest) (phases 1 and 3)
        ph["y"] = ph["psi"] * (ph["source"][0] - ph["source"])
    eps = 1e-12
    y = jnp.maximum(ph["y"], 0.0)
    span = jnp.abs(other_end - rest_end)
    # Limit of 2|o − e| w / √Y at the stop (w → 0): Y ≈ (−2γ(e)/α(e)) (o − e) w².
    slope0 = -2.0 * ph["gamma"][0] / ph["alpha"][0] * (other_end - rest_end)
    h0 = 2.0 * span / jnp.sqrt(jnp.maximum(slope0, eps))
    h = jnp.where(w > 0, 2.0 * span * w / jnp.sqrt(jnp.maximum(y, eps)), h0)
    # θ̇ = 0 at the rest node w = 0 by construction; a safe square root elsewhere (√ at 0 has an
    # infinite derivative).
    y = y.at[0].set(0.0)
    tau, foot, joint, force, dphi = node_samples(params, dict(ph, curve=curve), y, direction)
    # Positive work: max(τ_i Φ_i′ d_k, 0) |dθ|; ∫‖τ‖² dt = ∫‖τ‖² |dθ| / √Y.
    abs_dtheta = jnp.abs(ph["dtheta_dw"])
    return dict(
        source0=ph["source"][0],
        y_last=ph["y"][-1],
        time=cc @ h,
        y_min_interior=jnp.min(ph["y"][1:-1]),
        work_positive=cc @ (jnp.sum(jnp.maximum(tau * dphi * direction, 0.0), axis=1) * abs_dtheta),
        torque_squared=cc @ (jnp.sum(tau**2, axis=1) * h),
        samples=dict(
            torque=tau,
            foot_height=foot,
            joint_height=joint,
            normal_force=force[:, 1],
            tangential_force=force[:, 0],
            friction_ratio=jnp.abs(force[:, 0]) / jnp.maximum(force[:, 1], 1e-9),
            theta=ph["theta"],
            y=ph["y"],
            # Φ′ = dq2..5/dθ (N, 4): q̇_i = Φ′_i θ̇, so the joint speeds are |Φ′_i| √Y.
            joint_slope=dphi,
        ),
    )


def _by_own_jacobian(fn):
    """`fn(consts, params, points, rest_end, other_end)` with a JVP rule that differentiates it
    by its own inputs: the Jacobian of fn by forward mode in points, rest_end and other_end
    (4(n+1) + 2 entries), then applied to the incoming tangents.  Under ``jax.jacfwd`` of a cycle
    in the 35 parameters of a free-configuration space, a phase's node computations then carry
    18 tangents instead of 35 (the parameters reach a phase only through its curve and its
    interval).  Where `consts` (the node operators) or the robot parameters have tangents too
    (derivatives by the parameters), the plain JVP.  Everything fn uses comes in as an argument:
    a custom JVP must not close over arrays of an enclosing trace."""

    @jax.custom_jvp
    def wrapped(consts, params, points, rest_end, other_end):
        return fn(consts, params, points, rest_end, other_end)

    def _jvp(primals, tangents):
        zero = lambda t: isinstance(t, SymbolicZero)  # noqa: E731

        def dense(ps, ts):  # symbolic zeros made arrays
            return jax.tree_util.tree_map(lambda p, t: jnp.zeros_like(p) if zero(t) else t, ps, ts)

        if not all(zero(t) for t in jax.tree_util.tree_leaves(tangents[:2], is_leaf=zero)):
            return jax.jvp(fn, primals, dense(primals, tangents))
        consts, params, *own = primals
        flat, unravel = ravel_pytree(own)

        def twice(v):
            out = fn(consts, params, *unravel(v))
            return out, out

        jac, out = jax.jacfwd(twice, has_aux=True)(flat)
        t_flat = ravel_pytree(dense(own, list(tangents[2:])))[0].astype(flat.dtype)
        return out, jax.tree_util.tree_map(lambda j: j @ t_flat, jac)

    wrapped.defjvp(_jvp, symbolic_zeros=True)
    return wrapped


def closing_impact_direction(params, p4, stop3, impact: str = "rigid"):
    """Post-impact rate direction of the closing (hind-foot) impact, from geometry alone.

    The reduced pre-impact rates are q̇⁻ = Φ4′(θ_end4) θ̇⁻ and both impact maps are linear in
    q̇⁻, so the post-impact direction q̇⁺_{2..5}/θ̇⁺ depends only on the impact configuration
    P4[:, n] and on Φ4′(θ_end4) = n (P4[:, n] − P4[:, n−1]) / (θ_end4 − θ*₃), not on the speed.
    Phase 1 starts on the constraint (HZD invariance of the closing impact) when
    Φ1′(θ0) = n (P1[:, 1] − P1[:, 0]) / (θ*₁ − θ0) equals it: closed form in P1[:, 1].  For
    degree ≥ 3, P4's last two columns do not depend on P1 (P4's second column is the C¹ image of
    P3's end), so the rule is explicit; for degree 2 they do (a cycle of rules) and the residual
    is left to the optimiser as a penalty.

    Arguments:
        p4: phase-4 control points (4, n+1) (the last two columns are used); stop3: θ*₃.

    Returns:
        (direction q̇⁺_{2..5}/θ̇⁺ (4,), rate ratio θ̇⁺/θ̇⁻).
    """
    n = p4.shape[-1] - 1
    end4 = double_support_angle(params, p4[:, -1])
    slope4 = n * (p4[:, -1] - p4[:, -2]) / (end4 - stop3)
    q_minus = jnp.concatenate([jnp.reshape(end4, (1,)), p4[:, -1]])
    dq_minus = jnp.concatenate([jnp.ones(1), slope4])
    hit = impact_map(impact)(params, q_minus, dq_minus)
    _, qd_plus = relabel(q_minus, hit.qdot, -1.0)
    rate = jnp.where(jnp.abs(qd_plus[0]) > 1e-12, qd_plus[0], 1e-12)
    return qd_plus[1:] / rate, qd_plus[0]


def chunked_vmap(fn, chunk: int = 64, devices=None):
    """`jax.vmap(fn)` over the leading axis, evaluated `chunk` members at a time (`jax.lax.map`
    with `batch_size`): a cycle's temporaries are tens of kB per member, so a plain vmap over
    1024 members works far outside the caches and its throughput falls with the batch
    (docs/performance.md, "The fast path").
    `chunk` ≤ 0 gives the plain vmap.

    With `devices` (two or more JAX devices; on CPU e.g. the host devices of
    ``XLA_FLAGS=--xla_force_host_platform_device_count=N``) the batch is split evenly across them
    (`jax.shard_map` over a one-axis mesh), each device running its chunks on its own: XLA runs a
    chunk's small operations on one thread, so one device uses one core.  A batch that does not
    divide by the number of devices runs on the default device."""
    if chunk <= 0:
        local = jax.vmap(fn)
    else:

        def local(*args):
            size = jax.tree_util.tree_leaves(args)[0].shape[0]
            if size <= chunk:
                return jax.vmap(fn)(*args)
            return jax.lax.map(lambda xs: fn(*xs), args, batch_size=chunk)

    from .batch import _batch_sharding

    sharding = _batch_sharding(list(devices or ()))
    if sharding is None:
        return local
    mesh, spec, parts = sharding.mesh, sharding.spec, sharding.mesh.size

    def mapped(*args):
        size = jax.tree_util.tree_leaves(args)[0].shape[0]
        if size % parts:
            return local(*args)
        # check_vma off: a member's map has no collectives, and loops inside it (diffrax's) start
        # from unvarying constants that the check would reject.
        shard = jax.shard_map(local, mesh=mesh, in_specs=(spec,) * len(args), out_specs=spec, check_vma=False)
        return shard(*args)

    return mapped


def fast_cycle(
    gait: Gait,
    params: RobotParams | None = None,
    impact: str = "rigid",
    nodes: int = 33,
    hzd: bool = True,
    c1: bool = True,
    hzd_closing: bool = False,
    local_jacobians: bool = False,
) -> dict:
    """One cycle of the hybrid zero dynamics in the θ domain (jit- and vmap-able).

    Arguments:
        gait: control points and the stop points θ*₁ = `theta_e1`, θ*₃ = `theta_e3`
            (`gait.thetadot0` is ignored: it is derived).
        impact: "rigid" or "thesis".
        nodes: Chebyshev nodes per phase.
        hzd, c1: the column rules (as in :class:`~semiquad_jax.gait.ColumnRules`).
        hzd_closing: also make the closing impact invariant by setting P1's second column
            (:func:`closing_impact_direction`; degree ≥ 3 only).  The simulator does not
            derive this column: the gait stores it (`points` of the result).
        local_jacobians: differentiate each phase by its own curve and interval
            (:func:`_by_own_jacobian`): the same values and derivatives, forward mode cheaper
            in many parameters (the constraint rows' Jacobians), reverse mode dearer (leave it
            off for gradients of a scalar).

    Returns:
        A dict: thetadot0 (derived), stop_residual_3 (r₃ / θ̇⁺²), periodicity (θ̇_final − θ̇0),
        phase_times, T_tot, y_min_interior (per phase, min of θ̇² inside the phase), samples
        per phase and node (torque (4, N, 4), foot_height, joint_height, normal_force,
        tangential_force, friction ratio, theta, y = θ̇², joint_slope Φ′ = dq2..5/dθ (4, N, 4);
        node w = 0 is the phase's rest end),
        nodes_w (N,), theta0, work_positive, torque_squared, step_length, impulse (2, 2),
        trailing_vy (2,), invariance_residual (closing impact, 4), points (effective, (4, 4, n+1)),
        theta_plus (after the front impact), thetadot_plus (2,: the rates after the two impacts;
        off the stop equality, r₃ ≠ 0, phase 3's own start rate is √S₃(θ*₃) = θ̇⁺ √(1 − r₃)).
    """
    params = RobotParams() if params is None else params
    ops = chebyshev_operators(nodes)
    w = ops[0]
    impact_fn = impact_map(impact)
    n = gait.degree
    basis = node_basis(n, nodes)
    pts = gait.points
    theta0 = double_support_angle(params, pts[0, :, 0])
    stop1, stop3 = gait.theta_e1, gait.theta_e3
    end2 = double_support_angle(params, pts[1, :, -1])
    end4 = double_support_angle(params, pts[3, :, -1])
    eps = 1e-12

    def slope_end(p, ta, tb):  # Φ′ at the curve's end θb
        return n * (p[:, -1] - p[:, -2]) / (tb - ta)

    def block(k, points, rest_end, other_end):
        lift = k in (0, 2)

        def fn(consts, params, points, rest_end, other_end):
            return _phase_block(params, points, rest_end, other_end, lift, PHASE_DIRECTION[k], *consts)

        consts = (ops, basis["lift" if lift else "swing"])
        return (_by_own_jacobian(fn) if local_jacobians else fn)(consts, params, points, rest_end, other_end)

    # Phase 1: [θ0, θ*₁]; rest end θ*₁.
    p1 = pts[0]
    if hzd_closing:
        if n < 3:
            raise ValueError(f"`hzd_closing` needs degree >= 3 (degree 2 couples P1 and P4), got degree {n}")
        direction, _ = closing_impact_direction(params, pts[3], stop3, impact)
        p1 = p1.at[:, 1].set(p1[:, 0] + direction * (stop1 - theta0) / n)
    c1_curve = _Curve(p1, theta0, stop1)
    ph1 = block(0, p1, stop1, theta0)
    # With y_start = 0 the solution is −ψ S; the stop condition gives Y0 = S(θ*₁) (at w = 0).
    y0 = ph1["source0"]
    thetadot0 = jnp.sqrt(jnp.maximum(y0, eps))

    # Phase 2: [θ*₁, θ_end2], starts at rest; continuity and C¹ with phase 1's end.
    p2 = pts[1].at[:, 0].set(p1[:, -1])
    if c1:
        p2 = p2.at[:, 1].set(p2[:, 0] + slope_end(p1, theta0, stop1) * (end2 - stop1) / n)
    c2 = _Curve(p2, stop1, end2)
    ph2 = block(1, p2, stop1, end2)

    # Front-foot impact at θ_end2.
    qm, dqm, _ = c2.full(end2)
    rate_m = -jnp.sqrt(jnp.maximum(ph2["y_last"], eps))
    hit1 = impact_fn(params, qm, dqm * rate_m)
    q_new, qd_new = relabel(qm, hit1.qdot, 1.0)
    theta_p, rate_p = q_new[0], qd_new[0]
    safe_rate_p = jnp.where(jnp.abs(rate_p) > eps, rate_p, eps)

    # Phase 3: [θ⁺, θ*₃]; continuity; HZD invariance sets its second column.
    p3 = pts[2].at[:, 0].set(q_new[1:])
    if hzd:
        p3 = p3.at[:, 1].set(p3[:, 0] + (qd_new[1:] / safe_rate_p) * (stop3 - theta_p) / n)
    ph3 = block(2, p3, stop3, theta_p)
    src3 = ph3["source0"]  # S₃(θ*₃), integral from θ⁺
    stop_residual_3 = (rate_p**2 - src3) / jnp.maximum(rate_p**2, eps)
    # Y of phase 3 is taken from its rest end (Y(θ*₃) = 0 exactly, as phase 1 from θ*₁;
    # _phase_block): the start rate is then √S₃(θ*₃) instead of the impact's θ̇⁺, and r₃ (a
    # penalty) measures the mismatch.  Integrated forward from θ⁺ instead, an r₃ ≠ 0 would sit
    # at the stop, where Y ≈ c w² + ψ(θ*₃) r₃ θ̇⁺² makes T and ∫‖τ‖² dt hypersensitive to it
    # (gradients of 10³ at a feasible point).

    # Phase 4: [θ*₃, θ_end4], starts at rest; continuity and C¹ with phase 3's end.
    p4 = pts[3].at[:, 0].set(p3[:, -1])
    if c1:
        p4 = p4.at[:, 1].set(p4[:, 0] + slope_end(p3, theta_p, stop3) * (end4 - stop3) / n)
    c4 = _Curve(p4, stop3, end4)
    ph4 = block(3, p4, stop3, end4)
    qm2, dqm2, _ = c4.full(end4)
    rate_m2 = jnp.sqrt(jnp.maximum(ph4["y_last"], eps))
    hit2 = impact_fn(params, qm2, dqm2 * rate_m2)
    q_fin, qd_fin = relabel(qm2, hit2.qdot, -1.0)
    rate_final = qd_fin[0]
    curve1_at_start = c1_curve(q_fin[0])[1]
    invariance = qd_fin[1:] - curve1_at_start * rate_final

    phases = (ph1, ph2, ph3, ph4)
    times = [ph["time"] for ph in phases]
    y_int_min = [ph["y_min_interior"] for ph in phases]
    samples = [ph["samples"] for ph in phases]
    work_pos, tau_sq = 0.0, 0.0
    for ph in phases:
        work_pos = work_pos + ph["work_positive"]
        tau_sq = tau_sq + ph["torque_squared"]
    stacked = {key: jnp.stack([s[key] for s in samples]) for key in samples[0]}
    step = model.swing_foot(params, qm)[0] + model.swing_foot(params, qm2)[0]
    t_tot = sum(times)
    return dict(
        thetadot0=thetadot0,
        y0=y0,
        stop_residual_3=stop_residual_3,
        periodicity=rate_final - thetadot0,
        theta_closure=q_fin[0] - theta0,
        phase_times=jnp.stack(times),
        T_tot=t_tot,
        y_min_interior=jnp.stack(y_int_min),
        samples=stacked,
        work_positive=work_pos,
        torque_squared=tau_sq,
        step_length=step,
        impulse=jnp.stack([hit1.impulse, hit2.impulse]),
        trailing_vy=jnp.stack([hit1.trailing_foot_velocity[1], hit2.trailing_foot_velocity[1]]),
        invariance_residual=invariance,
        points=jnp.stack([p1, p2, p3, p4]),
        theta_plus=theta_p,
        theta0=theta0,
        nodes_w=w,
        thetadot_plus=jnp.stack([rate_p, rate_final]),
    )
