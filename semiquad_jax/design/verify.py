"""Verification with the simulator of record: the settings (rtol = atol = 1e-12), the batched
verification of designed members (:func:`verify`: the fast path's effective gait simulated by
``simulate_reduced`` and scored by ``metrics.gait_metrics``, with secant steps on θ̇0 for nearly
periodic members), and :func:`stops_at_interval_ends` (a gait re-written to stop at its interval
ends, verified to be the same cycle)."""

from __future__ import annotations

import functools
import json

import jax
import jax.numpy as jnp
import numpy as np

from .. import metrics
from ..bezier import reparametrise
from ..gait import Gait
from ..hybrid import SimConfig, Status, simulate_reduced, status_message
from ..params import RobotParams
from .problem.objective import fast_gait
from .space import DesignSpace

__all__ = ["verify", "verify_config", "stops_at_interval_ends"]


def verify_config(impact: str, **kwargs) -> SimConfig:
    """The simulator settings of the verification (rtol = atol = 1e-12)."""
    kwargs.setdefault("rtol", 1e-12)
    kwargs.setdefault("atol", 1e-12)
    kwargs.setdefault("max_steps", 8192)
    return SimConfig.for_impact(impact, **kwargs)


# The batched functions of a verification, jitted once at module level (space, nodes, rules and
# config static: hashable, the space by identity): a search verifies its gaits in several calls,
# and a jax.jit built inside each call would trace and look its executable up again every time.
@functools.partial(jax.jit, static_argnums=(0, 3))
def _gait_batch(space, zs, params, nodes):
    """Simulator-ready gaits of a batch: (points, θ̇0, θe¹, θe³) arrays."""

    def member(z):
        g = fast_gait(space, z, params=params, nodes=nodes)
        return g.points, g.thetadot0, g.theta_e1, g.theta_e3

    return jax.vmap(member)(zs)


@functools.partial(jax.jit, static_argnums=(5, 6))
def _simulate_batch(points, thetadot0, theta_e1, theta_e3, params, rules, config):
    """``metrics.gait_metrics`` of the simulator of record on a batch of gaits."""

    def member(p, t, a, b):
        sol = simulate_reduced(Gait(p, t, a, b, rules, ""), params, config)
        return metrics.gait_metrics(sol, params)

    return jax.vmap(member)(points, thetadot0, theta_e1, theta_e3)


def _bucket(k: int) -> int:
    """The batch size that `k` members are padded to: the next of 1, 2, 3, 4, 6, 8, 12, … (a
    power of two or 1.5 times one): a search verifies a different number of gaits each time, and
    one compile per bucket serves them all (persistent cache), at most a third of it padding."""
    p = 1 << max(0, (k - 1).bit_length())
    return 3 * p // 4 if p >= 4 and 3 * p // 4 >= k else p


def _padded(a, size: int):
    """`a` with its last row repeated up to `size` rows."""
    return jnp.concatenate([a, jnp.repeat(a[-1:], size - a.shape[0], axis=0)]) if size > a.shape[0] else a


def verify(
    space: DesignSpace,
    zs,
    params=None,
    config=None,
    nodes: int = 33,
    secant_steps: int = 1,
    thetadot0=None,
    chunk: int | None = None,
    workers: int = 1,
    executor=None,
) -> dict:
    """Simulator-of-record metrics of every member (see the module docstring).

    `secant_steps` on θ̇0 for the nearly periodic members (residual in [1e-9, 1e-5)), each a
    simulator run of those members, and one more run at the last θ̇0.  One step from the
    fast path's θ̇0 suffices for the constrained search's gaits (docs/performance.md, "The
    per-start solver").

    `chunk`: verify at most this many members at a time, every batch (the secant steps' too)
    padded to `chunk`: one compiled simulator for any number of members.  None: all at once,
    each batch padded to its bucket (:func:`_bucket`).  A batch runs until its slowest member
    is done, so smaller batches waste less on slow members.

    `workers` (with `chunk`, and more than one batch; a space that pickles): the batches shared
    among that many spawned processes (:func:`.parallel.map_in_workers`), or workers of
    `executor` (:mod:`.executor`), each tracing the simulator once; the same outputs bit for bit.

    Returns gait_metrics arrays plus ``points``, ``thetadot0``, ``theta_e1``, ``theta_e3`` (the
    verified gait) and ``secant_steps_used``.

    Raises:
        ValueError: no members, `chunk` < 1, or `workers` < 1.
    """
    zs = jnp.atleast_2d(jnp.asarray(zs))
    if zs.shape[0] == 0:
        raise ValueError("`zs` must hold at least one member, got none")
    if int(workers) < 1:
        raise ValueError(f"`workers` must be >= 1, got {workers}")
    if chunk is not None:
        if int(chunk) < 1:
            raise ValueError(f"`chunk` must be >= 1 or None, got {chunk}")
        td = None if thetadot0 is None else np.asarray(thetadot0, dtype=float).reshape(-1)
        jobs = [
            (space, np.asarray(zs[i : i + chunk]), params, config, nodes, secant_steps,
             None if td is None else td[i : i + chunk], int(chunk))
            for i in range(0, zs.shape[0], int(chunk))
        ]  # fmt: skip
        if int(workers) > 1 and len(jobs) > 1 and _picklable(space):
            from .parallel import map_in_workers

            parts = map_in_workers(_verify_job, jobs, int(workers), executor)
        else:
            parts = [_verify(*job) for job in jobs]
        return {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    return _verify(space, zs, params, config, nodes, secant_steps, thetadot0, None)


def _picklable(obj) -> bool:
    import pickle

    try:
        pickle.dumps(obj)
    except Exception:  # noqa: BLE001 - any failure: the batches run in this process
        return False
    return True


# A worker's spaces by description: the jitted batch functions take the space as a static
# argument (by identity), and every job brings its own unpickled copy.
_SPACES: dict = {}


def _verify_job(job) -> dict:
    """:func:`_verify` of one batch in a worker (:func:`verify` with `workers`)."""
    space, *rest = job
    key = json.dumps(space.describe(), sort_keys=True, default=str)
    return _verify(_SPACES.setdefault(key, space), jnp.asarray(rest[0]), *rest[1:])


def _verify(space, zs, params, config, nodes, secant_steps, thetadot0, pad) -> dict:
    """:func:`verify` of one batch, every simulator batch padded to `pad` (None: to its bucket)."""
    params = RobotParams() if params is None else params
    config = verify_config(space.impact) if config is None else config
    k = zs.shape[0]
    pts, td0, e1, e3 = _gait_batch(space, _padded(zs, pad or _bucket(k)), params, nodes)
    pts, td0, e1, e3 = pts[:k], td0[:k], e1[:k], e3[:k]
    if thetadot0 is not None:
        td0 = jnp.asarray(thetadot0, dtype=td0.dtype).reshape(-1)

    def run(idx, t):
        """The simulator on members `idx` with θ̇0 = t (one value a member of `idx`; padded to
        `pad` or a bucket: one compile each)."""
        size = pad or _bucket(len(idx))
        p, a, b = (jnp.asarray(np.asarray(v)[idx]) for v in (pts, e1, e3))
        args = [_padded(v, size) for v in (p, jnp.asarray(t), a, b)]
        out = jax.device_get(_simulate_batch(*args, params, space.rules, config))
        return {key: np.asarray(v)[: len(idx)] for key, v in out.items()}

    met = run(np.arange(k), np.asarray(td0))
    td0 = np.array(td0, dtype=float)
    used = np.zeros(len(td0), int)
    # Secant on θ̇0 of the simulator's θ̇ residual for nearly periodic members, simulated alone
    # (a few of a batch: the whole batch again cost four times the first run).
    res = np.abs(np.asarray(met["periodicity_residual_thetadot"]))
    ok = np.asarray(met["status"]) == 0
    todo = np.flatnonzero(ok & (res >= metrics.FEASIBILITY_TOL) & (res < 1e-5))
    if secant_steps and todo.size:
        r0 = np.asarray(met["periodicity_residual_thetadot"], dtype=float)[todo]
        t_prev, r_prev = td0[todo], r0
        t_cur = t_prev + 1e-7
        used_t = np.zeros(todo.size, int)
        for _ in range(secant_steps):
            m2 = run(todo, t_cur)
            r_cur = np.asarray(m2["periodicity_residual_thetadot"], dtype=float)
            denom = r_cur - r_prev
            good = (np.asarray(m2["status"]) == 0) & (np.abs(denom) > 0)
            t_next = np.where(good, t_cur - r_cur * (t_cur - t_prev) / np.where(good, denom, 1.0), t_cur)
            t_prev, r_prev, t_cur = t_cur, r_cur, t_next
            used_t += good
        used[todo] = used_t
        m3 = run(todo, t_cur)
        residuals = ("periodicity_residual_theta", "periodicity_residual_thetadot")
        n_old = np.max(np.abs(np.stack([np.asarray(met[key])[todo] for key in residuals])), 0)
        n_new = np.max(np.abs(np.stack([m3[key] for key in residuals])), 0)
        take = (np.asarray(m3["status"]) == 0) & (n_new < n_old)
        for key in met:
            v = np.array(met[key])
            v[todo[take]] = np.asarray(m3[key])[take]
            met[key] = v
        td0[todo[take]] = t_cur[take]
    met["points"] = np.asarray(pts)
    met["thetadot0"] = td0
    met["theta_e1"] = np.asarray(e1)
    met["theta_e3"] = np.asarray(e3)
    met["secant_steps_used"] = used
    return {key: np.asarray(v) for key, v in met.items()}


def stops_at_interval_ends(gait: Gait, impact: str, params: RobotParams | None = None) -> tuple[Gait, dict]:
    """The same gait written so that each lift phase stops exactly at its interval end.

    A design space identifies θe¹, θe³ with the stop points θ*₁, θ*₃ (the fast path's variables,
    docs/model.md §5), while a gait in general (the thesis's, for one) stops before or beyond them:
    packed as it is, it would be a different gait.  Here the gait is simulated (the verification
    settings of `impact`); P1 and P3 are re-written over [θ0, θ*₁] and [θ⁺, θ*₃]
    (:func:`~semiquad_jax.bezier.reparametrise`, the same polynomials), every run-time column is
    replaced by its effective value, and θe¹, θe³ become the stops.  The reduced orbit is unchanged.

    Returns:
        (gait, info) with info the old interval ends, the stops, and the differences of the
        simulated cycle time (``dT``) and of the rate after the cycle (``dthetadot``) between the two.

    Raises:
        ValueError: the gait does not complete its cycle (names the phase and why), or the
            re-written gait is not the same cycle to 1e-8.
    """
    params = RobotParams() if params is None else params
    config = verify_config(impact)
    sol = simulate_reduced(gait, params, config)
    if int(sol.status) != Status.OK:
        raise ValueError(
            f"gait {gait.name!r} fails in phase {int(sol.failed_phase)} under the {impact} impact: "
            f"{status_message(int(sol.status))}"
        )
    ph = sol.phases
    points = np.array(ph.points)
    for k in (0, 2):
        a, b, stop = float(ph.theta_a[k]), float(ph.theta_b[k]), float(ph.theta_end[k])
        points[k] = np.asarray(reparametrise(points[k], 0.0, (stop - a) / (b - a)))
    stops = (float(ph.theta_end[0]), float(ph.theta_end[2]))
    out = Gait(points, gait.thetadot0, stops[0], stops[1], gait.rules, gait.name)
    check = simulate_reduced(out, params, config)
    info = dict(
        interval_ends=[float(gait.theta_e1), float(gait.theta_e3)],
        stops=list(stops),
        dT=abs(float(check.total_time) - float(sol.total_time)),
        dthetadot=abs(float(check.thetadot_final) - float(sol.thetadot_final)),
    )
    if int(check.status) != Status.OK or not (info["dT"] < 1e-8 and info["dthetadot"] < 1e-8):
        raise ValueError(
            f"gait {gait.name!r} re-written to end at its stops is not the same cycle "
            f"({status_message(int(check.status))}; ΔT {info['dT']:.2e} s, Δθ̇ {info['dthetadot']:.2e} rad/s)"
        )
    return out, info
