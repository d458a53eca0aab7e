"""SDP approximation of the hybrid periodic Riccati solution (thesis §9.3, Gusev; DESIGN.md §9).

In phase k, H_k(t) = Σ_j P_j(s) S_{k,j} with P_j the Legendre polynomials of s = 2t/T_k − 1 and
S_{k,j} symmetric 9×9 (one basis per phase, since H jumps at the switches).  With the unknowns
x = (vech S_{k,j}) stacked into one vector, each LMI is a single affine map reshape(G x + c):

    [[Ḣ + AᵀH + HA + Q, HB], [BᵀH, R]] ⪰ 0        at the sample times of each phase,
    J_kᵀ H_{k+1}(0) J_k + Q_J − H_k(T_k) ⪰ 0       at each switch (H_5 = H_1),

and Σ_k ∫ tr H_k dt is maximised (eq. 135 without its stray −H).  Any feasible H gives a gain
K = −R⁻¹BᵀH, but feasibility does not imply stability (H = 0 is feasible): the gain is checked by
the closed-loop monodromy and compared with the Riccati reference (riccati.periodic_riccati).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from .riccati import Weights, riccati_gain
from .transverse import N_PERP, TransverseModel

__all__ = ["SdpResult", "solve_sdp", "evaluate_h"]

_N_SYM = N_PERP * (N_PERP + 1) // 2


class SdpResult(NamedTuple):
    """coefficients (4, degree+1, 9, 9); h, gain at the model's samples (4, N, 9, 9), (4, N, 4, 9);
    status (Clarabel's), objective, build and solve times [s], unknowns, PSD cones."""

    coefficients: np.ndarray
    h: np.ndarray
    gain: np.ndarray
    status: str
    objective: float
    build_time: float
    solve_time: float
    unknowns: int
    cones: int


def _sym_basis() -> np.ndarray:
    """E (81 × 45): vec(S) = E vech(S), column-major vec, lower-triangle vech."""
    cols = []
    for j in range(N_PERP):
        for i in range(j, N_PERP):
            e = np.zeros((N_PERP, N_PERP))
            e[i, j] = e[j, i] = 1.0
            cols.append(e.ravel(order="F"))
    return np.stack(cols, axis=1)


def _legendre(degree: int, s):
    """P_j(s) and dP_j/ds for j = 0..degree."""
    vals, ders = [], []
    for j in range(degree + 1):
        c = np.zeros(degree + 1)
        c[j] = 1.0
        vals.append(np.polynomial.legendre.legval(s, c))
        ders.append(np.polynomial.legendre.legval(s, np.polynomial.legendre.legder(c)))
    return np.array(vals), np.array(ders)


def evaluate_h(coefficients, durations, t, k):
    """H_k(t) from the coefficients (4, degree+1, 9, 9)."""
    s = 2.0 * np.asarray(t) / float(durations[k]) - 1.0
    vals, _ = _legendre(coefficients.shape[1] - 1, s)
    return np.tensordot(vals.T, coefficients[k], axes=(-1, 0))


def solve_sdp(tm: TransverseModel, weights: Weights = Weights(), degree: int = 4, samples: int | None = None,
              positive: bool = True, verbose: bool = False) -> SdpResult:
    """Solve the SDP with cvxpy + Clarabel.

    Arguments:
        tm: transverse model; its first `samples` … all sample times per phase carry an LMI
            (default all of them, subsampled evenly when `samples` is smaller).
        weights: Q, R, Q_J of the Riccati problem.
        degree: polynomial degree of H in each phase (≥ 1).
        samples: LMI sample times per phase (≥ degree + 1), a subset of tm's.
        positive: also impose H_k(t) ⪰ 0 at the sample times.  Without it the polynomial H came out
            indefinite near the phase ends (where the true H has a boundary layer) and its gain
            destabilised the I-loop.
    """
    if degree < 1:
        raise ValueError(f"`degree` must be >= 1, got {degree}")
    n_tm = tm.samples
    samples = n_tm if samples is None else int(samples)
    if not degree + 1 <= samples <= n_tm:
        raise ValueError(f"`samples` must be in [{degree + 1}, {n_tm}], got {samples}")
    t_start = time.perf_counter()
    a_all, b_all, t_all = np.asarray(tm.a), np.asarray(tm.b), np.asarray(tm.t)
    durations = np.asarray(tm.duration)
    jumps = np.asarray(tm.jumps)
    q, r, qj = (np.asarray(w, dtype=float) for w in weights)
    sym = _sym_basis()
    per_phase = (degree + 1) * _N_SYM
    n = 4 * per_phase
    m_size = N_PERP + 4
    # Unit symmetric matrices of the basis, (45, 9, 9).
    units = sym.T.reshape(_N_SYM, N_PERP, N_PERP).transpose(0, 2, 1)

    def block_columns(k, vals, ders, a, b):
        """G (169 × per_phase) of the dynamic LMI at one sample of phase k."""
        cols = np.zeros((m_size, m_size, degree + 1, _N_SYM))
        for j in range(degree + 1):
            top = ders[j] * 2.0 / durations[k] * units + vals[j] * (
                np.einsum("ji,ejk->eik", a, units) + np.einsum("eij,jk->eik", units, a))
            hb = vals[j] * units @ b
            blk = np.zeros((_N_SYM, m_size, m_size))
            blk[:, :N_PERP, :N_PERP] = top
            blk[:, :N_PERP, N_PERP:] = hb
            blk[:, N_PERP:, :N_PERP] = np.swapaxes(hb, 1, 2)
            cols[:, :, j, :] = np.transpose(blk, (1, 2, 0))
        return cols.transpose(1, 0, 2, 3).reshape(m_size * m_size, per_phase)

    x = cp.Variable(n)
    constraints = []
    const_dyn = np.zeros((m_size, m_size))
    const_dyn[:N_PERP, :N_PERP] = q
    const_dyn[N_PERP:, N_PERP:] = r
    c_dyn = const_dyn.ravel(order="F")
    for k in range(4):
        idx = np.unique(np.round(np.linspace(0, n_tm - 1, samples)).astype(int))
        for i in idx:
            s = 2.0 * t_all[k, i] / durations[k] - 1.0
            vals, ders = _legendre(degree, s)
            g_local = block_columns(k, vals, ders, a_all[k, i], b_all[k, i])
            g = sp.lil_matrix((m_size * m_size, n))
            g[:, k * per_phase:(k + 1) * per_phase] = g_local
            constraints.append(cp.reshape(sp.csr_matrix(g) @ x + c_dyn, (m_size, m_size), order="F") >> 0)
            if positive:
                gh = sp.lil_matrix((N_PERP * N_PERP, n))
                gh[:, k * per_phase:(k + 1) * per_phase] = np.kron(vals, sym)
                constraints.append(cp.reshape(sp.csr_matrix(gh) @ x, (N_PERP, N_PERP), order="F") >> 0)
    # Jump LMIs: J_kᵀ H_{k+1}(0) J_k + Q_J − H_k(T_k) ⪰ 0.
    v_start, _ = _legendre(degree, -1.0)
    v_end, _ = _legendre(degree, 1.0)
    for k in range(4):
        kn = (k + 1) % 4
        g = np.zeros((N_PERP * N_PERP, n))
        jk = jumps[k]
        for j in range(degree + 1):
            after = np.einsum("ji,ejk,kl->eil", jk, units, jk) * v_start[j]
            before = units * v_end[j]
            g[:, kn * per_phase + j * _N_SYM:kn * per_phase + (j + 1) * _N_SYM] += after.transpose(2, 1, 0).reshape(
                N_PERP * N_PERP, _N_SYM)
            g[:, k * per_phase + j * _N_SYM:k * per_phase + (j + 1) * _N_SYM] -= before.transpose(2, 1, 0).reshape(
                N_PERP * N_PERP, _N_SYM)
        constraints.append(cp.reshape(sp.csr_matrix(g) @ x + qj.ravel(order="F"), (N_PERP, N_PERP), order="F") >> 0)
    # ∫ tr H_k dt = T_k tr S_{k,0} (only P_0 has a non-zero integral).
    trace_vech = np.array([1.0 if i == j else 0.0 for j in range(N_PERP) for i in range(j, N_PERP)])
    obj = np.zeros(n)
    for k in range(4):
        obj[k * per_phase:k * per_phase + _N_SYM] = durations[k] * trace_vech
    problem = cp.Problem(cp.Maximize(obj @ x), constraints)
    build = time.perf_counter() - t_start
    t_solve = time.perf_counter()
    problem.solve(solver=cp.CLARABEL, canon_backend=cp.SCIPY_CANON_BACKEND, verbose=verbose)
    solve = time.perf_counter() - t_solve
    status = problem.solver_stats.extra_stats.get("status") if problem.solver_stats.extra_stats else None
    status = str(status) if status is not None else problem.status
    if x.value is None:
        raise ValueError(f"SDP solve failed: status {problem.status}")
    coef = (sym @ x.value.reshape(4, degree + 1, _N_SYM)[..., None]).reshape(4, degree + 1, N_PERP, N_PERP)
    coef = np.swapaxes(coef, -1, -2)  # vec is column-major
    h = np.stack([evaluate_h(coef, durations, t_all[k], k) for k in range(4)])
    return SdpResult(coefficients=coef, h=h, gain=riccati_gain(b_all, h, r), status=status,
                     objective=float(problem.value), build_time=build, solve_time=solve, unknowns=n,
                     cones=len(constraints))
