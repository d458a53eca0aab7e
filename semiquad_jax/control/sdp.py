"""SDP approximation of the hybrid periodic Riccati solution (thesis §9.3, Gusev; docs/model.md §9).

In phase k, H_k(t) = Σ_j φ_j(τ) S_{k,j} with τ = t/T_k ∈ [0, 1], S_{k,j} symmetric 9×9 and φ_j a
:class:`PhaseBasis` (one basis per phase, since H jumps at the switches):

* Legendre polynomials P_j(2τ − 1), j = 0..degree (the thesis's choice);
* clamped B-splines with breakpoints graded towards both phase ends by tanh stretching
  (:func:`graded_times`).  The reference H has boundary layers there: the end value H_k(T_k) =
  J_kᵀH_{k+1}(0)J_k (rank-deficient after an impact) is far from the interior solution, and the
  quadratic term HBR⁻¹BᵀH pulls H back to it within about a millisecond (on 2_velocity_small tr H
  falls from 712 to 420 over the last 1.2 ms of phase 4).  A polynomial of low degree cannot follow
  that; graded splines follow it much better: the raw gain's closed-loop spectral radius there is
  0.0086 (12 splines, 21 LMI times per phase) against the reference's 0.0092, where Legendre degree
  4 gives 0.134.  Rigid-impact gaits, whose H grows by two orders of magnitude within phases 2 and 4,
  are still far off (benchmarks/sdp_vs_sweep.py).

With the unknowns x = (vech S_{k,j}) stacked into one vector, each LMI is an affine map
svec(C + Σ_i x_i M_i) ∈ PSD, passed to Clarabel directly (PSDTriangleConeT data, no modelling layer):

    [[Ḣ + AᵀH + HA + Q, HB], [BᵀH, R]] ⪰ 0        at the sample times of each phase,
    J_kᵀ H_{k+1}(0) J_k + Q_J − H_k(T_k) ⪰ 0       at each switch (H_5 = H_1),

and Σ_k ∫ tr H_k dt is maximised (eq. 135 without its stray −H).  Any feasible H gives a gain
K = −R⁻¹BᵀH, but feasibility does not imply stability (H = 0 is feasible): the gain is checked by
the closed-loop monodromy and compared with the Riccati reference (riccati.periodic_riccati).  The
LMIs hold at the samples only; :func:`lmi_min_eigenvalues` measures them anywhere else.
"""

from __future__ import annotations

import dataclasses
import time
from typing import NamedTuple

import clarabel
import numpy as np
import scipy.interpolate
import scipy.sparse as sp

from . import riccati as ric
from .riccati import Weights, riccati_gain
from .transverse import N_PERP, TransverseModel

__all__ = [
    "SdpResult",
    "PhaseBasis",
    "legendre_basis",
    "spline_basis",
    "graded_times",
    "solve_sdp",
    "evaluate_h",
    "lmi_matrices",
    "lmi_min_eigenvalues",
    "jump_lmi_min_eigenvalues",
    "DenseCheck",
    "dense_check",
]

_N_LMI = N_PERP + 4
_ACCEPTED = ("Solved", "AlmostSolved")


def _units() -> np.ndarray:
    """The symmetric unit matrices E_e (45, 9, 9) of the coordinates vech S (lower triangle by columns)."""
    out = []
    for j in range(N_PERP):
        for i in range(j, N_PERP):
            e = np.zeros((N_PERP, N_PERP))
            e[i, j] = e[j, i] = 1.0
            out.append(e)
    return np.stack(out)


_UNITS = _units()
_N_SYM = _UNITS.shape[0]


def _svec_index(n: int):
    """Rows, columns and scales of Clarabel's svec: upper triangle by columns, off-diagonals × √2."""
    rows, cols = np.triu_indices(n)
    order = np.lexsort((rows, cols))
    rows, cols = rows[order], cols[order]
    return rows, cols, np.where(rows == cols, 1.0, np.sqrt(2.0))


def graded_times(n: int, grading: float = 0.0) -> np.ndarray:
    """n points on [0, 1] including both ends, clustered at both ends by tanh stretching
    τ(u) = ½ + ½ tanh(β(2u − 1))/tanh β (Vinokur), u uniform; β = `grading` ≥ 0 (0: uniform).  The
    spacing shrinks geometrically towards the ends: the first interval is about 2e^{−2β}·(2β/(n−1))
    for large β (β = 3: 0.42 % of the phase for n = 13)."""
    if n < 2:
        raise ValueError(f"`n` must be >= 2, got {n}")
    if not grading >= 0.0:
        raise ValueError(f"`grading` must be >= 0, got {grading}")
    u = np.linspace(0.0, 1.0, n)
    if grading == 0.0:
        return u
    tau = 0.5 + 0.5 * np.tanh(grading * (2.0 * u - 1.0)) / np.tanh(grading)
    tau[0], tau[-1] = 0.0, 1.0
    return tau


@dataclasses.dataclass(frozen=True)
class PhaseBasis:
    """Scalar basis functions φ_j(τ), τ ∈ [0, 1], of H in each phase.

    Attributes:
        kind: "legendre" (P_j(2τ − 1), j = 0..degree) or "bspline" (clamped B-splines).
        degree: polynomial degree (≥ 1).
        knots: full clamped knot vector on [0, 1] (bspline only; empty for legendre).
    """

    kind: str
    degree: int
    knots: tuple = ()

    def __post_init__(self):
        if self.kind not in ("legendre", "bspline"):
            raise ValueError(f"`kind` must be 'legendre' or 'bspline', got {self.kind!r}")
        if self.degree < 1:
            raise ValueError(f"`degree` must be >= 1, got {self.degree}")

    @property
    def size(self) -> int:
        """M, the number of basis functions."""
        return self.degree + 1 if self.kind == "legendre" else len(self.knots) - self.degree - 1

    def evaluate(self, tau):
        """(φ_j(τ), dφ_j/dτ), each (M, n), at the points `tau` (n,) in [0, 1]."""
        tau = np.atleast_1d(np.asarray(tau, dtype=float))
        if self.kind == "legendre":
            eye = np.eye(self.size)
            leg = np.polynomial.legendre
            vals = np.stack([leg.legval(2.0 * tau - 1.0, c) for c in eye])
            ders = np.stack([2.0 * leg.legval(2.0 * tau - 1.0, leg.legder(c)) for c in eye])
            return vals, ders
        spline = scipy.interpolate.BSpline(
            np.asarray(self.knots), np.eye(self.size), self.degree, extrapolate=False
        )
        tau = np.clip(tau, 0.0, 1.0)
        return np.nan_to_num(spline(tau)).T, np.nan_to_num(spline.derivative()(tau)).T

    def integrals(self) -> np.ndarray:
        """∫₀¹ φ_j dτ (M,)."""
        if self.kind == "legendre":
            return np.eye(self.size)[0]
        t = np.asarray(self.knots)
        return (t[self.degree + 1 :] - t[: self.size]) / (self.degree + 1)


def legendre_basis(degree: int = 4) -> PhaseBasis:
    """Legendre polynomials of degree 0..`degree` (the thesis's basis)."""
    return PhaseBasis("legendre", int(degree))


def spline_basis(functions: int = 12, degree: int = 3, grading: float = 3.0) -> PhaseBasis:
    """Clamped B-splines: `functions` (M ≥ degree + 1) of them, breakpoints graded_times(M − degree + 1,
    `grading`) (dense at both phase ends)."""
    if functions < degree + 1:
        raise ValueError(f"`functions` must be >= degree + 1 = {degree + 1}, got {functions}")
    breaks = graded_times(functions - degree + 1, grading)
    knots = np.concatenate([np.zeros(degree), breaks, np.ones(degree)])
    return PhaseBasis("bspline", int(degree), tuple(float(v) for v in knots))


class SdpResult(NamedTuple):
    """coefficients S_{k,j} (4, M, 9, 9) of `basis`; h, gain at the model's samples (4, N, 9, 9),
    (4, N, 4, 9); status (Clarabel's), objective, build and solve times [s], unknowns (4·M·45), PSD
    cones, Clarabel iterations and the LMI sample times per phase (4, N_s) [s]."""

    coefficients: np.ndarray
    h: np.ndarray
    gain: np.ndarray
    status: str
    objective: float
    build_time: float
    solve_time: float
    unknowns: int
    cones: int
    basis: PhaseBasis = legendre_basis()
    iterations: int = 0
    sample_times: np.ndarray | None = None


def evaluate_h(coefficients, durations, t, k, basis: PhaseBasis | None = None, derivative: bool = False):
    """H_k(t) (…, 9, 9) at the times `t` (…) of phase k, and Ḣ_k(t) too with `derivative`.

    Arguments:
        coefficients: S_{k,j} (4, M, 9, 9).
        durations: phase durations (4,) [s].
        t: times in phase k [s].
        k: phase index 0..3.
        basis: the basis of the coefficients (default Legendre of degree M − 1).
    """
    coefficients = np.asarray(coefficients)
    basis = legendre_basis(coefficients.shape[1] - 1) if basis is None else basis
    t = np.asarray(t, dtype=float)
    vals, ders = basis.evaluate(t.ravel() / float(durations[k]))
    h = np.tensordot(vals.T, coefficients[k], axes=(-1, 0)).reshape(t.shape + (N_PERP, N_PERP))
    if not derivative:
        return h
    hdot = np.tensordot(ders.T, coefficients[k], axes=(-1, 0)).reshape(t.shape + (N_PERP, N_PERP))
    return h, hdot / float(durations[k])


def _dynamic_lmi(basis_vals, basis_ders, a, b):
    """M_{j,e} (M, 45, 13, 13): the dynamic LMI's coefficient of x_{j,e} at one sample, where
    `basis_ders` are dφ_j/dt (already divided by T_k)."""
    at_h = np.einsum("ji,ejk->eik", a, _UNITS) + np.einsum("eij,jk->eik", _UNITS, a)
    hb = _UNITS @ b
    out = np.zeros((basis_vals.size, _N_SYM, _N_LMI, _N_LMI))
    out[:, :, :N_PERP, :N_PERP] = (
        basis_ders[:, None, None, None] * _UNITS + basis_vals[:, None, None, None] * at_h
    )
    out[:, :, :N_PERP, N_PERP:] = basis_vals[:, None, None, None] * hb
    out[:, :, N_PERP:, :N_PERP] = basis_vals[:, None, None, None] * np.swapaxes(hb, -1, -2)
    return out


def solve_sdp(
    tm: TransverseModel,
    weights: Weights = Weights(),
    degree: int = 4,
    samples: int | None = None,
    positive: bool | str = True,
    verbose: bool = False,
    *,
    basis: PhaseBasis | None = None,
    lmi_samples=None,
    tol: float = 1e-8,
    backend: str = "cvxpy",
) -> SdpResult:
    """Solve the SDP with Clarabel, modelled with cvxpy (default) or handed to Clarabel directly.

    Arguments:
        tm: transverse model; H and the gain are returned at its samples, and unless `lmi_samples`
            is given its first … all sample times per phase carry an LMI (default all of them,
            subsampled evenly when `samples` is smaller).
        weights: Q, R, Q_J of the Riccati problem.
        degree: Legendre degree of H in each phase (≥ 1) when `basis` is not given.
        samples: LMI sample times per phase taken from tm's (≥ basis size), when `lmi_samples` is
            not given.
        positive: also impose H ⪰ 0: True or "samples" at the sample times, "coefficients" on every
            S_{k,j} (B-splines only; sufficient for H(t) ⪰ 0 at all t since they are a non-negative
            partition of unity, and M cones per phase instead of N), False for neither.  Without it
            H came out indefinite near the phase ends (where the true H has a boundary layer) and its
            gain destabilised the I-loop.
        verbose: print Clarabel's log.
        basis: the basis of H per phase (default legendre_basis(degree)).
        lmi_samples: (t, a, b) with t (4, N) sample times per phase [s] and A, B there (4, N, 9, 9),
            (4, N, 9, 4), e.g. from riccati.sample_linearisation at graded_times.
        tol: Clarabel's gap and feasibility tolerances.
        backend: "cvxpy" (the problem is stated as cvxpy LMI constraints ``reshape(G x + c) >> 0``
            and solved by Clarabel through cvxpy, SCIPY canonicalisation; where cvxpy rejects an
            inexact Clarabel end — it did for the graded B-spline basis — the same problem is
            retried directly and `status` says so) or "clarabel" (the same cones assembled as
            Clarabel's PSD-triangle data: on the Legendre basis the same solution to rounding,
            without cvxpy's canonicalisation time).

    Returns:
        SdpResult.

    Raises:
        ValueError: on invalid arguments, or when Clarabel does not end Solved or AlmostSolved.
    """
    if backend not in ("cvxpy", "clarabel"):
        raise ValueError(f"`backend` must be 'cvxpy' or 'clarabel', got {backend!r}")
    basis = legendre_basis(degree) if basis is None else basis
    if positive is True:
        positive = "samples"
    if positive not in (False, None, "samples", "coefficients"):
        raise ValueError(f"`positive` must be True, False, 'samples' or 'coefficients', got {positive!r}")
    if positive == "coefficients" and basis.kind != "bspline":
        raise ValueError("`positive='coefficients'` needs a B-spline basis (non-negative functions)")
    t_start = time.perf_counter()
    durations = np.asarray(tm.duration)
    t_lmi, a_lmi, b_lmi = _lmi_samples(tm, basis.size, samples, lmi_samples)
    r = np.asarray(weights.r, dtype=float)
    cones = _assemble(basis, durations, np.asarray(tm.jumps), weights, positive, t_lmi, a_lmi, b_lmi)
    n = 4 * basis.size * _N_SYM
    # Maximise Σ_k ∫ tr H_k dt = Σ_k T_k Σ_j (∫φ_j dτ) tr S_{k,j}: Clarabel minimises, hence the sign.
    trace = np.trace(_UNITS, axis1=1, axis2=2)
    cost = -np.concatenate([durations[k] * np.kron(basis.integrals(), trace) for k in range(4)])
    note = ""
    if backend == "cvxpy":
        try:
            x_opt, objective, status, iterations, build, solve = _solve_cvxpy(
                cones.lmis, cost, n, tol, verbose, t_start
            )
        except Exception as err:  # noqa: BLE001 - cvxpy rejects Clarabel's inexact ends; retry directly
            note = f"cvxpy: {str(err).splitlines()[0]}; direct Clarabel: "
            backend = "clarabel"
    if backend == "clarabel":
        x_opt, objective, status, iterations, build, solve = _solve_clarabel(
            cones, cost, n, tol, verbose, t_start, note
        )
    coef = np.einsum("kje,eab->kjab", x_opt.reshape(4, basis.size, _N_SYM), _UNITS)
    h = np.stack([evaluate_h(coef, durations, np.asarray(tm.t)[k], k, basis) for k in range(4)])
    return SdpResult(
        coefficients=coef,
        h=h,
        gain=riccati_gain(np.asarray(tm.b), h, r),
        status=status,
        objective=objective,
        build_time=build,
        solve_time=solve,
        unknowns=n,
        cones=len(cones.cones),
        basis=basis,
        iterations=iterations,
        sample_times=t_lmi,
    )


def _lmi_samples(tm: TransverseModel, m_basis: int, samples, lmi_samples):
    """(t, A, B) at the LMI times: `lmi_samples` checked, or `samples` of tm's own (see solve_sdp)."""
    if lmi_samples is None:
        n_tm = tm.samples
        samples = n_tm if samples is None else int(samples)
        if not m_basis <= samples <= n_tm:
            raise ValueError(
                f"`samples` must be in [{m_basis}, {n_tm}] (basis size .. model samples), got {samples}"
            )
        idx = np.unique(np.round(np.linspace(0, n_tm - 1, samples)).astype(int))
        return tuple(np.asarray(v)[:, idx] for v in (tm.t, tm.a, tm.b))
    t_lmi, a_lmi, b_lmi = (np.asarray(v, dtype=float) for v in lmi_samples)
    if (
        t_lmi.ndim != 2
        or t_lmi.shape[0] != 4
        or a_lmi.shape != t_lmi.shape + (N_PERP, N_PERP)
        or b_lmi.shape != t_lmi.shape + (N_PERP, 4)
    ):
        raise ValueError("`lmi_samples` must be (t (4, N), a (4, N, 9, 9), b (4, N, 9, 4))")
    if t_lmi.shape[1] < m_basis:
        raise ValueError(f"`lmi_samples` needs at least {m_basis} times per phase (the basis size)")
    return t_lmi, a_lmi, b_lmi


class _Cones:
    """The SDP's PSD constraints as they are added: Clarabel's PSD-triangle data (A x + s = b, in
    `rows`, `cols`, `vals`, `rhs`, `cones`) and the (mats, var, const) triples cvxpy states them by."""

    def __init__(self, r):
        # The dynamic LMIs enter congruence-scaled by diag(I, diag(R)^{-1/2}) (same feasible set),
        # so that their input block is I whatever the scale of R.
        self.congruence = {
            N_PERP: np.ones(N_PERP),
            _N_LMI: np.concatenate([np.ones(N_PERP), 1.0 / np.sqrt(np.diag(r))]),
        }
        self.svec = {m: _svec_index(m) for m in (N_PERP, _N_LMI)}
        self.rows, self.cols, self.vals, self.rhs, self.cones, self.lmis = [], [], [], [], [], []
        self.offset = 0

    def add(self, mats, var, const) -> None:
        """svec(const + Σ x[var_i] mats_i) ∈ PSD, i.e. A x + s = b with A = −svec(mats), b = svec(const)."""
        d = self.congruence[const.shape[0]]
        mats, const = mats * np.outer(d, d), const * np.outer(d, d)
        self.lmis.append((mats, var, const))
        ri, ci, scale = self.svec[const.shape[0]]
        coeff = mats[:, ri, ci] * scale
        nz_var, nz_row = np.nonzero(coeff)
        self.rows.append(self.offset + nz_row)
        self.cols.append(var[nz_var])
        self.vals.append(-coeff[nz_var, nz_row])
        self.rhs.append(const[ri, ci] * scale)
        self.cones.append(clarabel.PSDTriangleConeT(const.shape[0]))
        self.offset += ri.size

    def matrix(self, n: int) -> sp.csc_matrix:
        """A of Clarabel's A x + s = b (rows: the svec entries of every cone; n columns)."""
        return sp.csc_matrix(
            (np.concatenate(self.vals), (np.concatenate(self.rows), np.concatenate(self.cols))),
            shape=(self.offset, n),
        )


def _assemble(basis: PhaseBasis, durations, jumps, weights: Weights, positive, t_lmi, a_lmi, b_lmi) -> _Cones:
    """Every cone of the SDP: the dynamic LMI (and H ⪰ 0 per `positive`) at each sample time of each
    phase, then the four jump LMIs."""
    q, r, qj = (np.asarray(w, dtype=float) for w in weights)
    m_basis, per_phase = basis.size, basis.size * _N_SYM
    cones = _Cones(r)
    const_dyn = np.zeros((_N_LMI, _N_LMI))
    const_dyn[:N_PERP, :N_PERP] = q
    const_dyn[N_PERP:, N_PERP:] = r
    zero = np.zeros((N_PERP, N_PERP))
    e_idx = np.arange(_N_SYM)
    for k in range(4):
        phi, dphi = basis.evaluate(t_lmi[k] / durations[k])
        dphi = dphi / durations[k]
        for i in range(t_lmi.shape[1]):
            active = np.nonzero((phi[:, i] != 0.0) | (dphi[:, i] != 0.0))[0]
            var = (k * per_phase + active[:, None] * _N_SYM + e_idx).ravel()
            mats = _dynamic_lmi(phi[active, i], dphi[active, i], a_lmi[k, i], b_lmi[k, i])
            cones.add(mats.reshape(-1, _N_LMI, _N_LMI), var, const_dyn)
            if positive == "samples":
                cones.add(
                    (phi[active, i][:, None, None, None] * _UNITS).reshape(-1, N_PERP, N_PERP), var, zero
                )
        if positive == "coefficients":
            for j in range(m_basis):
                cones.add(_UNITS, k * per_phase + j * _N_SYM + e_idx, zero)
    # Jump LMIs: J_kᵀ H_{k+1}(0) J_k + Q_J − H_k(T_k) ⪰ 0.
    phi_start, _ = basis.evaluate(0.0)
    phi_end, _ = basis.evaluate(1.0)
    for k in range(4):
        kn = (k + 1) % 4
        after = np.einsum("ji,ejk,kl->eil", jumps[k], _UNITS, jumps[k])
        mats, var = [], []
        for j in range(m_basis):
            if phi_start[j, 0] != 0.0:
                mats.append(phi_start[j, 0] * after)
                var.append(kn * per_phase + j * _N_SYM + e_idx)
            if phi_end[j, 0] != 0.0:
                mats.append(-phi_end[j, 0] * _UNITS)
                var.append(k * per_phase + j * _N_SYM + e_idx)
        cones.add(np.concatenate(mats), np.concatenate(var), qj)
    return cones


def _solve_clarabel(cones: _Cones, cost, n: int, tol: float, verbose: bool, t_start: float, note: str = ""):
    """The assembled cones handed to Clarabel directly (`note` prefixes the status).  Returns (x,
    objective (maximised), status, iterations, build seconds, solve seconds)."""
    settings = clarabel.DefaultSettings()
    settings.verbose = verbose
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = tol
    solver = clarabel.DefaultSolver(
        sp.csc_matrix((n, n)), cost, cones.matrix(n), np.concatenate(cones.rhs), cones.cones, settings
    )
    build = time.perf_counter() - t_start
    t_solve = time.perf_counter()
    sol = solver.solve()
    solve = time.perf_counter() - t_solve
    status, iterations = note + str(sol.status), int(sol.iterations)
    if str(sol.status) not in _ACCEPTED:
        raise ValueError(f"SDP solve failed: Clarabel status {status} after {iterations} iterations")
    return np.asarray(sol.x), -float(sol.obj_val), status, iterations, build, solve


def _solve_cvxpy(lmis, cost, n: int, tol: float, verbose: bool, t_start: float):
    """The SDP as cvxpy constraints reshape(G x + c, (m, m)) >> 0, solved by Clarabel.
    Returns (x, objective (maximised), status, iterations, build seconds, solve seconds)."""
    import cvxpy as cp

    x = cp.Variable(n)
    constraints = []
    for mats, var, const in lmis:
        m = const.shape[0]
        g = sp.csr_matrix(
            (
                mats.reshape(len(var), m * m).T.ravel(order="C"),
                (np.repeat(np.arange(m * m), len(var)), np.tile(var, m * m)),
            ),
            shape=(m * m, n),
        )
        expr = cp.reshape(g @ x + const.ravel(order="F"), (m, m), order="F")
        # Symmetric by construction; cvxpy's >> needs the expression to be symmetric.
        constraints.append(0.5 * (expr + expr.T) >> 0)
    problem = cp.Problem(cp.Minimize(cost @ x), constraints)
    build = time.perf_counter() - t_start
    t_solve = time.perf_counter()
    # accept_unknown: Clarabel's "InsufficientProgress" with a solution present counts as
    # inaccurate-optimal (as its "AlmostSolved" does); every gain is verified by its spectral radius.
    problem.solve(
        solver=cp.CLARABEL,
        canon_backend=cp.SCIPY_CANON_BACKEND,
        verbose=verbose,
        tol_gap_abs=tol,
        tol_gap_rel=tol,
        tol_feas=tol,
        accept_unknown=True,
    )
    solve = time.perf_counter() - t_solve
    if problem.status not in ("optimal", "optimal_inaccurate") or x.value is None:
        raise ValueError(f"SDP solve failed: cvxpy/Clarabel status {problem.status}")
    stats = problem.solver_stats
    status = "Solved" if problem.status == "optimal" else "AlmostSolved"
    return (np.asarray(x.value), -float(problem.value), status, int(stats.num_iters or 0), build, solve)


def lmi_matrices(result: SdpResult, durations, times, a, b, weights: Weights = Weights()) -> np.ndarray:
    """The dynamic LMI matrices [[Ḣ + AᵀH + HA + Q, HB], [BᵀH, R]] (4, N, 13, 13) of an SDP solution
    at the times `times` (4, N) [s] per phase, with A, B there ((4, N, 9, 9), (4, N, 9, 4))."""
    q, r = np.asarray(weights.q, dtype=float), np.asarray(weights.r, dtype=float)
    times, a, b = (np.asarray(v, dtype=float) for v in (times, a, b))
    h, hdot = zip(
        *(
            evaluate_h(result.coefficients, durations, times[k], k, result.basis, derivative=True)
            for k in range(4)
        ),
        strict=True,
    )
    h, hdot = np.stack(h), np.stack(hdot)
    hb = h @ b
    top = hdot + np.swapaxes(a, -1, -2) @ h + h @ a + q
    bottom = np.concatenate([np.swapaxes(hb, -1, -2), np.broadcast_to(r, hb.shape[:-2] + r.shape)], axis=-1)
    return np.concatenate([np.concatenate([top, hb], axis=-1), bottom], axis=-2)


def lmi_min_eigenvalues(result: SdpResult, durations, times, a, b, weights: Weights = Weights()):
    """Smallest eigenvalue of each dynamic LMI (negative: violated) at the times `times` (4, N).

    Returns:
        (λ_min, λ_min / ‖L‖₂), each (4, N): the eigenvalue and the same relative to the LMI matrix's
        spectral norm (its scale changes by orders of magnitude over a phase)."""
    ev = np.linalg.eigvalsh(lmi_matrices(result, durations, times, a, b, weights))
    return ev[..., 0], ev[..., 0] / np.max(np.abs(ev), axis=-1)


def jump_lmi_min_eigenvalues(
    result: SdpResult, tm: TransverseModel, weights: Weights = Weights()
) -> np.ndarray:
    """Smallest eigenvalue of each jump LMI J_kᵀH_{k+1}(0)J_k + Q_J − H_k(T_k) (4,) (negative: violated)."""
    durations, jumps = np.asarray(tm.duration), np.asarray(tm.jumps)
    out = []
    for k in range(4):
        kn = (k + 1) % 4
        h_end = evaluate_h(result.coefficients, durations, durations[k], k, result.basis)
        h_next = evaluate_h(result.coefficients, durations, 0.0, kn, result.basis)
        out.append(np.linalg.eigvalsh(jumps[k].T @ h_next @ jumps[k] + np.asarray(weights.q_jump) - h_end)[0])
    return np.array(out)


class DenseCheck(NamedTuple):
    """The Riccati solutions between the SDP's samples (see :func:`dense_check`).

    Attributes:
        times: the dense grid (4, n) [s] per phase, containing the SDP's sample times.
        residual_reference, residual_sdp: relative Riccati residual (riccati.riccati_residual) of
            the reference and of the SDP's H on the grid (4, n).
        lmi_min_eigenvalue, lmi_min_eigenvalue_relative: λ_min of the dynamic LMI on the grid (4, n),
            absolute and relative to the LMI matrix's norm (negative: violated).
        lmi_min_eigenvalue_samples, lmi_min_eigenvalue_samples_relative: the same at the SDP's
            sample times (4, N_s), where the solver imposed them.
        jump_lmi_min_eigenvalue: λ_min of the four jump LMIs (4,).
        a, b: A(t), B(t) on the grid (4, n, 9, 9), (4, n, 9, 4).
        h_reference, hdot_reference, h_sdp, hdot_sdp: H and Ḣ of both on the grid (4, n, 9, 9).
    """

    times: np.ndarray
    residual_reference: np.ndarray
    residual_sdp: np.ndarray
    lmi_min_eigenvalue: np.ndarray
    lmi_min_eigenvalue_relative: np.ndarray
    lmi_min_eigenvalue_samples: np.ndarray
    lmi_min_eigenvalue_samples_relative: np.ndarray
    jump_lmi_min_eigenvalue: np.ndarray
    a: np.ndarray
    b: np.ndarray
    h_reference: np.ndarray
    hdot_reference: np.ndarray
    h_sdp: np.ndarray
    hdot_sdp: np.ndarray


def dense_check(
    params,
    tm: TransverseModel,
    theta_end,
    thetadot_end,
    reference: ric.RiccatiSolution,
    result: SdpResult,
    factor: int = 10,
    weights: Weights = Weights(),
    linearisation=None,
) -> DenseCheck:
    """Riccati residuals of the reference and the SDP, and the SDP's LMI eigenvalues, on a grid
    `factor` times denser than the SDP's LMI sample times (each interval between consecutive sample
    times cut into `factor` equal parts), with A(t), B(t) linearised afresh at the grid times.

    Arguments:
        params, tm, theta_end, thetadot_end: as for riccati.periodic_riccati.
        reference: the converged periodic Riccati solution (re-integrated on the grid).
        result: an SDP solution (its `sample_times` define the grid).
        factor: grid points per sample interval (≥ 1).
        weights: the weights of both solutions.
        linearisation: (A, B) on the grid if already computed (riccati.sample_linearisation at
            riccati.dense_times(result.sample_times, factor)).

    Returns:
        DenseCheck.

    Raises:
        ValueError: if `result` has no sample times or `factor` < 1.
    """
    if result.sample_times is None:
        raise ValueError("`result` carries no sample times (an SdpResult from solve_sdp has them)")
    durations = np.asarray(tm.duration)
    times = ric.dense_times(result.sample_times, factor)
    a, b = ric.sample_linearisation(params, tm, times) if linearisation is None else linearisation
    if a.shape != times.shape + (N_PERP, N_PERP) or b.shape != times.shape + (N_PERP, 4):
        raise ValueError(f"`linearisation` must be A, B on the {times.shape} grid")
    h_ref, hdot_ref = ric.reference_on_grid(params, tm, theta_end, thetadot_end, reference, times, weights)
    h_sdp, hdot_sdp = (
        np.stack(v)
        for v in zip(
            *(
                evaluate_h(result.coefficients, durations, times[k], k, result.basis, derivative=True)
                for k in range(4)
            ),
            strict=True,
        )
    )
    lmin, lrel = lmi_min_eigenvalues(result, durations, times, a, b, weights)
    return DenseCheck(
        times=times,
        residual_reference=ric.riccati_residual(a, b, h_ref, hdot_ref, weights),
        residual_sdp=ric.riccati_residual(a, b, h_sdp, hdot_sdp, weights),
        lmi_min_eigenvalue=lmin,
        lmi_min_eigenvalue_relative=lrel,
        lmi_min_eigenvalue_samples=lmin[:, ::factor],
        lmi_min_eigenvalue_samples_relative=lrel[:, ::factor],
        jump_lmi_min_eigenvalue=jump_lmi_min_eigenvalues(result, tm, weights),
        a=a,
        b=b,
        h_reference=h_ref,
        hdot_reference=hdot_ref,
        h_sdp=h_sdp,
        hdot_sdp=hdot_sdp,
    )
