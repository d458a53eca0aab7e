"""Batched multi-start gait design: vmap-ed optax optimisation, polish, verification, ranking.

Pipeline of :func:`design` (DESIGN.md §1):

1. K random starts ``space.random_start`` (vmap over keys).
2. Adam on the smooth objective of :mod:`.objective`, all starts at once (``jit(vmap(...))``,
   run in chunks of `chunk` steps so progress can be printed); the best iterate of every member
   is kept (Adam is not monotone).  Optionally L-BFGS (optax, zoom line search) afterwards.
   Non-finite losses or gradients of a member are replaced (loss → large, gradient → 0), so one
   failing member never poisons the batch.
3. Polish of the `polish` best members: damped minimum-norm Gauss–Newton on the periodicity
   residual r = (θ_T − θ0, θ̇_T − θ̇0) at verification tolerances,
   Δz = −Jᵀ(JJᵀ + λI)⁻¹ r, until ‖r‖∞ < `polish_tol` (default 1e-11).
4. Verification of every member with ``simulate_reduced`` (rtol 1e-10, grid 48) and
   :func:`~semiquad_jax.metrics.gait_metrics`: `feasible` and `realisable` come from there.
5. De-duplication (same cost and cycle time to 1e-6 relative), ranking (feasible first, then by
   cost), a JSON-able result dict; optionally the best gaits are saved with ``gait.save_gait``.

With more than one JAX device, the batch axis is sharded over them (``jax.sharding``); K is then
rounded up to a multiple of the device count.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .. import metrics
from ..gait import save_gait
from ..hybrid import SimConfig, Status, simulate_reduced
from ..params import RobotParams
from .objective import ObjectiveWeights, design_sim_config, make_objective
from .space import DesignSpace

__all__ = ["design", "polish_periodicity", "verify", "DesignSettings"]

_BIG = 1e6


@dataclasses.dataclass(frozen=True)
class DesignSettings:
    """Optimiser settings of :func:`design`."""

    steps: int = 200  # Adam steps
    learning_rate: float = 0.05
    lbfgs_steps: int = 0
    chunk: int = 10
    polish: int = 8  # how many of the best members are polished
    polish_iterations: int = 12
    polish_tol: float = 1e-11
    rtol: float = 1e-8  # optimiser simulation tolerance
    grid: int = 16  # constraint samples per phase in the optimiser


def _log(verbose, t0, message):
    if verbose:
        print(f"[design {time.perf_counter() - t0:7.1f} s] {message}", file=sys.stderr, flush=True)


def _sanitise(loss, grad):
    bad = ~jnp.isfinite(loss)
    grad = jnp.where(jnp.isfinite(grad) & ~bad, grad, 0.0)
    return jnp.where(bad, _BIG, loss), grad


def _shard(x):
    """Shard the leading (batch) axis over all devices when there are several."""
    devices = jax.devices()
    if len(devices) < 2:
        return x
    mesh = jax.sharding.Mesh(np.array(devices), ("batch",))
    spec = jax.sharding.PartitionSpec("batch")
    return jax.device_put(x, jax.sharding.NamedSharding(mesh, spec))


def _adam_runner(loss_fn, learning_rate, chunk):
    opt = optax.adam(learning_rate)
    vg = jax.value_and_grad(loss_fn)

    def member(z, state, best_z, best_loss):
        def step(carry, _):
            z, state, best_z, best_loss = carry
            loss, grad = _sanitise(*vg(z))
            better = loss < best_loss
            best_z = jnp.where(better, z, best_z)
            best_loss = jnp.where(better, loss, best_loss)
            updates, state = opt.update(grad, state, z)
            z = jnp.clip(optax.apply_updates(z, updates), -12.0, 12.0)
            return (z, state, best_z, best_loss), loss

        (z, state, best_z, best_loss), losses = jax.lax.scan(step, (z, state, best_z, best_loss), None, chunk)
        return z, state, best_z, best_loss

    return opt, jax.jit(jax.vmap(member))


def _lbfgs_runner(loss_fn, steps):
    opt = optax.lbfgs()
    vg_state = optax.value_and_grad_from_state(loss_fn)

    def member(z):
        state = opt.init(z)

        def step(carry, _):
            z, state = carry
            loss, grad = vg_state(z, state=state)
            loss, grad = _sanitise(loss, grad)
            updates, state = opt.update(grad, state, z, value=loss, grad=grad, value_fn=loss_fn)
            z_new = optax.apply_updates(z, updates)
            z_new = jnp.where(jnp.all(jnp.isfinite(z_new)), jnp.clip(z_new, -12.0, 12.0), z)
            return (z_new, state), loss

        (z, _), losses = jax.lax.scan(step, (z, state), None, steps)
        return z, losses[-1]

    return jax.jit(jax.vmap(member))


def polish_periodicity(space: DesignSpace, zs, params=None, config=None, iterations=12, tol=1e-11,
                       damping=1e-12):
    """Damped minimum-norm Gauss–Newton on the periodicity residual, per member (vmap).

    Returns (z, residual ∞-norm, status) after `iterations` steps; a step that fails the cycle or
    increases the residual is halved (up to 4 times) and otherwise rejected.
    """
    params = RobotParams() if params is None else params
    config = SimConfig.for_impact(space.impact, grid=0) if config is None else config

    def residual(z):
        sol = simulate_reduced(space.to_gait(z), params, config)
        ok = sol.status == Status.OK
        return jnp.where(ok, sol.periodicity_residual, 0.0), ok

    def member(z):
        def body(carry, _):
            z, r, ok = carry
            jac = jax.jacrev(lambda z_: residual(z_)[0])(z)
            jac = jnp.where(jnp.isfinite(jac), jac, 0.0)
            gram = jac @ jac.T + damping * jnp.eye(2)
            dz = -jac.T @ jnp.linalg.solve(gram, r)
            dz = jnp.where(jnp.all(jnp.isfinite(dz)), dz, 0.0)
            norm = jnp.max(jnp.abs(r))

            def try_step(c, scale):
                z_best, r_best, n_best, done = c
                z_try = z + scale * dz
                r_try, ok_try = residual(z_try)
                n_try = jnp.max(jnp.abs(r_try))
                accept = (~done) & ok_try & (n_try < n_best)
                return (jnp.where(accept, z_try, z_best), jnp.where(accept, r_try, r_best),
                        jnp.where(accept, n_try, n_best), done | accept), None

            converged = norm < tol
            (z_new, r_new, _, _), _ = jax.lax.scan(
                try_step, (z, r, jnp.where(converged, -1.0, norm), converged), jnp.array([1.0, 0.5, 0.25, 0.125])
            )
            return (z_new, r_new, ok), None

        r0, ok0 = residual(z)
        (z, r, ok), _ = jax.lax.scan(body, (z, r0, ok0), None, iterations)
        return z, jnp.where(ok, jnp.max(jnp.abs(r)), jnp.inf)

    return jax.jit(jax.vmap(member))(zs)


def verify(space: DesignSpace, zs, params=None, config=None) -> dict:
    """``simulate_reduced`` (rtol 1e-10, grid 48 by default) and ``gait_metrics`` of every member."""
    params = RobotParams() if params is None else params
    config = SimConfig.for_impact(space.impact) if config is None else config

    def member(z):
        sol = simulate_reduced(space.to_gait(z), params, config)
        out = metrics.gait_metrics(sol, params)
        out["points"] = sol.phases.points
        return out

    return jax.jit(jax.vmap(member))(zs)


def design(
    space: DesignSpace,
    objective_kind="energy",
    starts: int = 64,
    seed: int = 0,
    steps: int | None = None,
    realisable: bool = False,
    settings: DesignSettings | None = None,
    weights: ObjectiveWeights | None = None,
    params: RobotParams | None = None,
    save_dir=None,
    save_best: int = 1,
    verbose: bool = True,
) -> dict:
    """Multi-start gait design (see the module docstring for the pipeline).

    Arguments:
        space: the :class:`DesignSpace`.
        objective_kind: cost name or dict of weights (:mod:`.objective`).
        starts: number K of random starts (≥ 1).
        seed: PRNG seed of the starts.
        steps: Adam steps (overrides `settings.steps`).
        realisable: add the realisability penalties.
        save_dir: if given, the `save_best` best feasible gaits (realisable first) are saved there.

    Returns:
        A JSON-able dict: settings, timings, counts (feasible, realisable, ok), evaluations/s and
        `results` (de-duplicated, ranked; each with metrics and the physical parameters).

    Raises:
        ValueError: `starts` < 1 or `steps` < 0.
    """
    settings = DesignSettings() if settings is None else settings
    if steps is not None:
        settings = dataclasses.replace(settings, steps=int(steps))
    if int(starts) < 1:
        raise ValueError(f"`starts` must be >= 1, got {starts}")
    if settings.steps < 0 or settings.lbfgs_steps < 0:
        raise ValueError(f"`steps` must be >= 0, got {settings.steps}")
    params = RobotParams() if params is None else params
    t0 = time.perf_counter()
    ndev = len(jax.devices())
    starts = int(math.ceil(int(starts) / ndev) * ndev)
    chunk = max(1, min(settings.chunk, settings.steps)) if settings.steps else 1
    n_chunks = math.ceil(settings.steps / chunk) if settings.steps else 0

    config = design_sim_config(space.impact, rtol=settings.rtol, grid=settings.grid)
    loss_fn, terms_fn = make_objective(space, objective_kind, realisable, params, config, weights)
    keys = jax.random.split(jax.random.PRNGKey(seed), starts)
    z = _shard(jax.vmap(space.random_start)(keys))
    timings, evals = {}, 0

    opt, adam_chunk = _adam_runner(loss_fn, settings.learning_rate, chunk)
    state = jax.vmap(opt.init)(z)
    best_z, best_loss = z, jnp.full((starts,), jnp.inf)
    t_opt = time.perf_counter()
    for i in range(n_chunks):
        t_c = time.perf_counter()
        z, state, best_z, best_loss = jax.block_until_ready(adam_chunk(z, state, best_z, best_loss))
        evals += starts * chunk
        if i == 0:
            timings["adam_first_chunk_s"] = time.perf_counter() - t_c
        bl = np.asarray(best_loss)
        _log(verbose, t0, f"adam {min((i + 1) * chunk, settings.steps)}/{settings.steps}: best {np.min(bl):.4g}, "
             f"median {np.median(bl):.4g}, members < 100: {int(np.sum(bl < 100))}/{starts}")
    if settings.lbfgs_steps:
        run_lbfgs = _lbfgs_runner(loss_fn, settings.lbfgs_steps)
        z_l, _ = jax.block_until_ready(run_lbfgs(best_z))
        loss_l = jax.jit(jax.vmap(loss_fn))(z_l)
        better = np.asarray(loss_l < best_loss)
        best_z = jnp.where(better[:, None], z_l, best_z)
        best_loss = jnp.where(better, loss_l, best_loss)
        evals += starts * settings.lbfgs_steps
        _log(verbose, t0, f"l-bfgs {settings.lbfgs_steps} steps: best {float(jnp.min(best_loss)):.4g}")
    timings["optimise_s"] = time.perf_counter() - t_opt

    # Polish the best members to periodicity at verification tolerances.
    t_pol = time.perf_counter()
    order = np.argsort(np.asarray(best_loss))
    n_pol = min(settings.polish, starts)
    if n_pol:
        idx = order[:n_pol]
        z_pol, res_pol = polish_periodicity(space, best_z[idx], params, iterations=settings.polish_iterations,
                                            tol=settings.polish_tol)
        best_z = best_z.at[idx].set(z_pol)
        _log(verbose, t0, f"polished {n_pol}: periodicity residuals {np.array2string(np.asarray(res_pol), precision=2)}")
    timings["polish_s"] = time.perf_counter() - t_pol

    t_ver = time.perf_counter()
    met = jax.device_get(verify(space, best_z, params))
    timings["verify_s"] = time.perf_counter() - t_ver
    timings["total_s"] = time.perf_counter() - t0
    _log(verbose, t0, f"verified: ok {int(np.sum(met['status'] == 0))}, feasible {int(np.sum(met['feasible']))}, "
         f"realisable {int(np.sum(met['realisable']))} of {starts}")

    cost_key = {"energy": "cost_of_transport", "speed": "T_tot", "torque": "torque_squared_per_distance",
                "periodicity": "T_tot"}.get(objective_kind if isinstance(objective_kind, str) else "", None)
    final_loss = np.asarray(best_loss)
    x_all = np.asarray(jax.vmap(space.to_physical)(best_z))
    records = []
    for i in range(starts):
        m = {k: met[k][i] for k in met if k != "points"}
        mj = metrics.metrics_to_json(m)
        rec = dict(start=i, loss=float(final_loss[i]) if np.isfinite(final_loss[i]) else None,
                   feasible=bool(m["feasible"]), realisable=bool(m["realisable"]),
                   cost=mj.get(cost_key) if cost_key else float(final_loss[i]), metrics=mj,
                   x=x_all[i].tolist(), z=np.asarray(best_z[i]).tolist())
        records.append(rec)

    def rank_key(r):
        return (not r["realisable"], not r["feasible"], r["metrics"]["status"] != "ok",
                r["cost"] if r["cost"] is not None and math.isfinite(r["cost"]) else math.inf)

    records.sort(key=rank_key)
    unique = []
    for r in records:
        dup = any(
            r["feasible"] == u["feasible"] and r["cost"] is not None and u["cost"] is not None
            and abs(r["cost"] - u["cost"]) <= 1e-6 * max(1.0, abs(u["cost"]))
            and abs(r["metrics"]["T_tot"] - u["metrics"]["T_tot"]) <= 1e-6 * max(1.0, u["metrics"]["T_tot"])
            for u in unique
        )
        if not dup:
            unique.append(r)

    saved = []
    if save_dir is not None:
        for r in [u for u in unique if u["feasible"]][:save_best]:
            gait = space.to_gait(jnp.asarray(r["z"]), name=f"{space.impact}_{space.step_name}_deg{space.degree}_{r['start']}")
            pts = met["points"][r["start"]]
            gait = dataclasses.replace(gait, points=jnp.asarray(pts))
            path = Path(save_dir) / f"{gait.name}.json"
            save_gait(gait, path, metadata=dict(space=space.describe(), objective=str(objective_kind),
                                                seed=seed, metrics=r["metrics"]))
            saved.append(str(path))

    total_evals_rate = evals / max(timings["optimise_s"], 1e-9)
    counts = dict(
        starts=starts,
        ok=int(np.sum(met["status"] == 0)),
        feasible=int(np.sum(met["feasible"])),
        realisable=int(np.sum(met["realisable"])),
        unique_feasible=sum(u["feasible"] for u in unique),
    )
    return dict(
        space=space.describe(),
        objective=objective_kind if isinstance(objective_kind, str | dict) else str(objective_kind),
        realisable_penalties=realisable,
        seed=seed,
        settings=dataclasses.asdict(settings),
        devices=[str(d) for d in jax.devices()],
        counts=counts,
        evaluations=evals,
        value_and_grad_per_s=total_evals_rate,
        timings=timings,
        results=unique,
        saved=saved,
    )
