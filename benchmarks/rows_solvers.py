"""Batched solvers of the search's rows phase against IPOPT, on the must-show problem.

The starts are those of the search (`starts.screened_starts`, then the 10 batched
Levenberg–Marquardt steps of `design/feasibility.py`); each method then tries to reach every row
(largest scaled violation ≤ 1e-8) from all of them:

* ``lm``: more Levenberg–Marquardt steps (`feasibility.batched_feasibility`);
* ``ip-merit`` / ``ip-filter``: a batched primal-dual interior-point method (below: slacks, the
  box as barrier terms, the condensed Newton system with a damped BFGS Hessian per member, several
  step lengths tried at once), its steps accepted by an ℓ1 merit function or by IPOPT's filter
  test;
* ``ipopt``: the search's own rows phase, IPOPT one start at a time with the give-up schedule.

    python benchmarks/rows_solvers.py --starts 64 --iterations 100 --out FILE.json

The report: per method the starts that reached the rows, the median largest violation at the
end, the wall time (compile apart for the batched methods). The interior-point method is a
study, not part of the package: none of the batched methods gets near IPOPT's count (README,
"Speed").
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import semiquad_jax  # noqa: E402, F401  (float64)
from semiquad_jax.design.batch import _pad_batch  # noqa: E402
from semiquad_jax.design.constrained import search, start_solver, starts  # noqa: E402
from semiquad_jax.design.constrained.feasibility import FeasibilitySettings, batched_feasibility, stacked_rows  # noqa: E402
from semiquad_jax.design.constrained.margins import tightened  # noqa: E402
from semiquad_jax.design.constrained.solvers.ipopt import ipopt_polisher  # noqa: E402
from semiquad_jax.design.problem.constraints import Margins, largest_violation, make_constraints  # noqa: E402
from semiquad_jax.design.space import DesignSpace  # noqa: E402

TOL = 1e-8
_BIG = 1e3
STEPS = (1.0, 0.5, 0.25, 0.1, 0.03, 0.01)  # trial step lengths, tried at once
FILTER_SIZE = 32


LM_STEPS = 10  # the starts: the screened ones after this many batched Levenberg–Marquardt steps


def interior_point(problem, acceptance: str, mu0: float = 0.1, mu_min: float = 1e-11):
    """(init, step) of one member: x0 (physical) → state; state → state (one iteration)."""
    lower, upper = jnp.asarray(problem.lower), jnp.asarray(problem.upper)
    lo, hi = lower[1:], upper[1:]
    width = jnp.maximum(hi - lo, 1e-12)
    nh, n = len(problem.h_names), lo.shape[0]
    steps = jnp.asarray(STEPS)
    raw_rows, rows_and_jacobian = stacked_rows(problem)

    def rows(y, fixed):  # non-finite rows count as _BIG, non-finite derivatives as 0
        c = raw_rows(y, fixed)
        return jnp.where(jnp.isfinite(c), c, _BIG)

    def jacobian(y, fixed):
        jac, c = rows_and_jacobian(y, fixed)
        return jnp.where(jnp.isfinite(jac), jac, 0.0), jnp.where(jnp.isfinite(c), c, _BIG)

    def theta(s, c):  # infeasibility of the slack form
        return jnp.sum(jnp.abs(c[:nh])) + jnp.sum(jnp.abs(c[nh:] + s))

    def barrier(y, s, mu):
        return -mu * (jnp.sum(jnp.log(s)) + jnp.sum(jnp.log(y - lo)) + jnp.sum(jnp.log(hi - y)))

    def violation(c):
        return largest_violation(c[:nh], c[nh:])

    def init(x0):
        x0 = jnp.clip(x0, lower, upper)
        fixed = x0[0]
        y = jnp.clip(x0[1:], lo + 1e-3 * width, hi - 1e-3 * width)
        jac, c = jacobian(y, fixed)
        mu = jnp.asarray(mu0)
        s = jnp.maximum(-c[nh:], 1e-2)
        return dict(
            y=y, fixed=fixed, s=s, z=mu / s, zl=mu / (y - lo), zu=mu / (hi - y), lam=jnp.zeros(nh),
            mu=mu, nu=jnp.asarray(1.0), B=jnp.diag(1e-2 / width**2), damp=jnp.asarray(0.0), c=c,
            jac=jac, v=violation(c),
            ft=jnp.full(FILTER_SIZE, jnp.inf).at[0].set(1e4 * jnp.maximum(1.0, theta(s, c))),
            fp=jnp.full(FILTER_SIZE, -jnp.inf), fi=jnp.asarray(1),
        )  # fmt: skip

    def ftb(v, dv, tau=0.995):  # fraction to the boundary
        r = jnp.where(dv < 0, -tau * v / jnp.where(dv < 0, dv, -1.0), jnp.inf)
        return jnp.minimum(1.0, jnp.min(r))

    def step(st):
        y, s, z, zl, zu, lam, mu = (st[k] for k in ("y", "s", "z", "zl", "zu", "lam", "mu"))
        c, jac, B, fixed = st["c"], st["jac"], st["B"], st["fixed"]
        h, g, jh, jg = c[:nh], c[nh:], jac[:nh], jac[nh:]
        dl, du = y - lo, hi - y
        sig = z / s
        K = (
            B
            + st["damp"] * jnp.diag(1.0 / width**2)
            + jg.T @ (sig[:, None] * jg)
            + jnp.diag(zl / dl + zu / du)
        )
        rhs = -jg.T @ (mu / s + sig * (g + s)) + mu / dl - mu / du
        sol = jnp.linalg.solve(jnp.block([[K, jh.T], [jh, jnp.zeros((nh, nh))]]), jnp.concatenate([rhs, -h]))
        ok = jnp.all(jnp.isfinite(sol))
        dy, lam_new = jnp.where(ok, sol[:n], 0.0), jnp.where(ok, sol[n:], lam)
        ds = -(g + s) - jg @ dy
        dz, dzl, dzu = mu / s - z - sig * ds, mu / dl - zl - (zl / dl) * dy, mu / du - zu + (zu / du) * dy
        a_p = jnp.minimum(jnp.minimum(ftb(s, ds), ftb(dl, dy)), ftb(du, -dy))
        a_d = jnp.minimum(jnp.minimum(ftb(z, dz), ftb(zl, dzl)), ftb(zu, dzu))

        def trial(a):
            yt = y + a * a_p * dy
            ct = rows(yt, fixed)
            stt = jnp.maximum(s + a * a_p * ds, jnp.maximum(-ct[nh:], 1e-14))  # slacks reset
            return yt, stt, theta(stt, ct), barrier(yt, stt, mu)

        ys, ss, ths, phs = jax.vmap(trial)(steps)
        th0, ph0 = theta(s, c), barrier(y, s, mu)
        nu = jnp.minimum(
            jnp.maximum(st["nu"], 1.1 * jnp.max(jnp.abs(jnp.concatenate([lam_new, z + a_d * dz])))), 1e6
        )
        ft, fp, fi = st["ft"], st["fp"], st["fi"]
        if acceptance == "merit":
            ms = jnp.where(jnp.isfinite(ths + phs), phs + nu * ths, jnp.inf)
            k = jnp.argmin(ms)
            better = ok & (ms[k] < ph0 + nu * th0)
        else:  # IPOPT's filter: not dominated by a filter entry, progress on θ or φ against now
            fin = jnp.isfinite(ths) & jnp.isfinite(phs)
            dominated = jnp.any(
                (ths[:, None] >= (1 - 1e-5) * ft[None]) & (phs[:, None] >= fp[None] - 1e-5 * ft[None]), axis=1
            )
            progress = (ths <= (1 - 1e-5) * th0) | (phs <= ph0 - 1e-5 * th0)
            acceptable = ok & fin & ~dominated & progress
            k = jnp.argmax(acceptable)  # the longest acceptable step
            better = acceptable[k]
            add = better & ~((phs[k] <= ph0 - 1e-4 * th0) & (th0 <= 1e-4))  # h-type steps enter the filter
            ft = jnp.where(add, ft.at[fi % FILTER_SIZE].set((1 - 1e-5) * th0), ft)
            fp = jnp.where(add, fp.at[fi % FILTER_SIZE].set(ph0 - 1e-5 * th0), fp)
            fi = jnp.where(add, fi + 1, fi)
        a = steps[k]
        y1, s1 = jnp.where(better, ys[k], y), jnp.where(better, ss[k], s)
        z1 = jnp.where(better, jnp.maximum(z + a * a_d * dz, 1e-20), z)
        zl1 = jnp.where(better, jnp.maximum(zl + a * a_d * dzl, 1e-20), zl)
        zu1 = jnp.where(better, jnp.maximum(zu + a * a_d * dzu, 1e-20), zu)
        lam1 = jnp.where(better, lam_new, lam)
        jac1, c1 = jacobian(y1, fixed)
        # damped BFGS on the Lagrangian's gradient with the new multipliers
        grad = lambda j: j[:nh].T @ lam1 + j[nh:].T @ z1  # noqa: E731
        sk, yk = y1 - y, grad(jac1) - grad(jac)
        bs = B @ sk
        sbs, sy = sk @ bs, sk @ yk
        tb = jnp.where(sy >= 0.2 * sbs, 1.0, 0.8 * sbs / jnp.where(sbs - sy != 0, sbs - sy, 1.0))
        r = tb * yk + (1 - tb) * bs
        upd = better & (sbs > 1e-300) & jnp.isfinite(sbs) & jnp.all(jnp.isfinite(r))
        B1 = jnp.where(
            upd,
            B - jnp.outer(bs, bs) / jnp.where(upd, sbs, 1.0) + jnp.outer(r, r) / jnp.where(upd, sk @ r, 1.0),
            B,
        )
        B1 = jnp.where(jnp.all(jnp.isfinite(B1)), B1, B)
        damp = jnp.where(better, st["damp"] * 0.1, jnp.maximum(st["damp"] * 10.0, 1e-4))
        damp = jnp.where(damp < 1e-8, 0.0, damp)
        # the barrier parameter falls where the barrier problem is nearly solved; a new filter then
        err = jnp.maximum(
            jnp.max(jnp.abs(s1 * z1 - mu)), jnp.max(jnp.abs(jnp.concatenate([c1[:nh], c1[nh:] + s1])))
        )
        mu1 = jnp.where(better & (err <= 10.0 * mu), jnp.maximum(mu_min, 0.2 * mu), mu)
        reset = mu1 < mu
        ft = jnp.where(reset, jnp.full(FILTER_SIZE, jnp.inf).at[0].set(ft[0]), ft)
        fp = jnp.where(reset, jnp.full(FILTER_SIZE, -jnp.inf), fp)
        fi = jnp.where(reset, 1, fi)
        new = dict(
            y=y1, fixed=fixed, s=s1, z=z1, zl=zl1, zu=zu1, lam=lam1, mu=mu1, nu=nu, B=B1, damp=damp, c=c1,
            jac=jac1, v=violation(c1), ft=ft, fp=fp, fi=fi,
        )  # fmt: skip
        return jax.tree_util.tree_map(lambda old, nw: jnp.where(st["v"] <= TOL, old, nw), st, new)

    return init, step


def run_interior(problem, xs, acceptance: str, iterations: int, chunk: int = 64) -> dict:
    init, step = interior_point(problem, acceptance)

    def member(x0):
        st, _ = jax.lax.scan(lambda s, _: (step(s), None), init(x0), None, length=iterations)
        return st["v"]

    fn = jax.jit(jax.vmap(member))
    t0 = time.perf_counter()
    compiled = fn.lower(_pad_batch(jnp.asarray(xs[:chunk]), chunk)).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    v = np.concatenate(
        [np.asarray(compiled(_pad_batch(jnp.asarray(xs[i : i + chunk]), chunk)))[: len(xs[i : i + chunk])] for i in range(0, len(xs), chunk)]
    )  # fmt: skip
    return dict(reached=int(np.sum(v <= TOL)), median_violation=float(np.median(v)), compile_s=compile_s,
                run_s=time.perf_counter() - t0)  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--starts", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--iterations", type=int, default=100, help="iterations of each batched method")
    ap.add_argument("--methods", nargs="+", default=["lm", "ip-merit", "ip-filter", "ipopt"],
                    choices=["lm", "ip-merit", "ip-filter", "ipopt"])  # fmt: skip
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    if a.starts < 1 or a.iterations < 1:
        ap.error("--starts and --iterations must be >= 1")
    space = DesignSpace(3, 0.0636, "rigid")
    margins = tightened(Margins(lift_off=0.01, friction=0.1, torque=0.05, normal_force=30))
    settings = search.SearchSettings()
    problem = make_constraints(space, "energy", True, margins, nodes=settings.ipopt_nodes)
    keys = jax.random.split(jax.random.PRNGKey(a.seed), a.starts)
    xs, _ = starts.screened_starts(space, problem, keys, settings.draws, settings.spread)
    xs, v0 = starts._feasibility_phase(problem, xs, LM_STEPS)
    report = dict(command=" ".join(sys.argv), starts=a.starts, seed=a.seed, iterations=a.iterations,
                  start_median_violation=float(np.median(v0)), methods={})  # fmt: skip
    for method in a.methods:
        print(f"{method} …", file=sys.stderr, flush=True)
        if method == "lm":
            t0 = time.perf_counter()
            _, v, _ = batched_feasibility(problem, xs, FeasibilitySettings(iterations=a.iterations))
            res = dict(reached=int(np.sum(v <= TOL)), median_violation=float(np.median(v)),
                       wall_s_with_compile=time.perf_counter() - t0)  # fmt: skip
        elif method == "ipopt":
            polisher = ipopt_polisher(
                problem, search.ROWS_TOL, settings.ipopt_iterations, start_solver.GIVE_UP
            )
            polisher.solve(xs[0], cost=False)  # compile
            t0 = time.perf_counter()
            recs = [polisher.solve(x, cost=False) for x in xs]
            res = dict(reached=sum(r["success"] for r in recs), median_violation=float(np.median([r["violation"] for r in recs])),
                       iterations=sum(r["iterations"] for r in recs), run_s=time.perf_counter() - t0)  # fmt: skip
        else:
            res = run_interior(problem, xs, method.split("-")[1], a.iterations)
        report["methods"][method] = res
        print(f"{method}: {json.dumps(res)}", file=sys.stderr, flush=True)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
