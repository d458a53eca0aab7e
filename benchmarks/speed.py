"""Throughput of the JAX hybrid-zero-dynamics evaluation against a plain scipy loop.

    python benchmarks/speed.py [--quick] --out benchmarks/results/speed.json

Measured in one run on this machine, on one population of perturbed copies of a thesis gait
(member 0 is the published gait itself), all in thesis mode (every published gait completes there):

* `jax`: `jax.jit(jax.vmap(evaluate))`, `evaluate` = `semiquad_jax.hybrid.simulate_reduced` reduced to
  the quantities the scipy baseline returns (phase durations, stop angles, switch rates, T_tot,
  final state) and the scalar objective f = T_tot + |periodicity residual|²;
* `jax_value_and_grad`: `jax.jit(jax.vmap(jax.value_and_grad(f)))` w.r.t. the control points and θ̇0;
* `scipy`: `benchmarks/scipy_baseline.py` (solve_ivp DOP853 with events) in a Python loop;
* `jax_theta_domain` (and its value+grad): the θ-domain fast path (`design/fast.py`, `--nodes` a
  phase), `fast.chunked_vmap` in chunks of `--chunk`.

Run as a script, it asks for one JAX host device per usable core (`--devices`) before JAX is
imported: the θ-domain batch is split evenly across them (each device's chunks on its own core),
and the `jax` rows from 64 members up by XLA (a batch sharding); smaller or uneven batches run on
one device.  The report records the devices.

Both sides use rtol = atol = 1e-10 (default).  Compile time (ahead-of-time `lower().compile()`) is
reported apart from the warm-up call and the timed calls (median, `block_until_ready`).  The scipy
rate does not depend on the batch size (a loop): it is measured on min(batch, --scipy-max) members
and reused above that, as `scipy_members_measured` records.  A new batch shape recompiles.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from a checkout without an installed package
    sys.path.insert(0, str(ROOT))


def _host_devices(argv=None) -> int:
    """One JAX host device per core (`--devices`, default the usable cores), asked for before JAX
    is imported: the θ-domain rows split their batch across them (`fast.chunked_vmap`), each
    device's chunks running on its own core.  An XLA_FLAGS that already names a count wins."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--devices", type=int, default=None)
    wanted = pre.parse_known_args(argv)[0].devices
    if wanted is None:
        try:
            wanted = len(os.sched_getaffinity(0))
        except AttributeError:
            wanted = os.cpu_count() or 1
    if wanted < 1:
        raise SystemExit(f"--devices must be >= 1, got {wanted}")
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={wanted}".strip()
    return wanted


if __name__ == "__main__":
    _host_devices()

import _machine  # noqa: E402  (same folder)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import scipy_baseline as sb  # noqa: E402  (same folder)

from semiquad_jax.gait import THESIS_GAITS_FILE, Gait, load_gaits  # noqa: E402  (enables float64)
from semiquad_jax.hybrid import SimConfig, simulate_reduced  # noqa: E402
from semiquad_jax.params import RobotParams  # noqa: E402

FULL_BATCHES = (1, 4, 16, 64, 256, 1024, 4096)
QUICK_BATCHES = (1, 4, 16, 64, 256)
FULL_GRAD_BATCHES = (1, 4, 16, 64, 256)
QUICK_GRAD_BATCHES = (1, 16, 256)
# The θ-domain fast path is cheap per member: its batches go further (1024 in --quick too).
FULL_THETA_BATCHES = (1, 16, 64, 256, 1024, 4096)
QUICK_THETA_BATCHES = (1, 64, 256, 1024)
DEFAULT_GAITS = THESIS_GAITS_FILE

_T0 = time.perf_counter()


def progress(message: str) -> None:
    print(f"[{time.perf_counter() - _T0:7.1f} s] {message}", file=sys.stderr, flush=True)


def population(base: Gait, size: int, scale: float, rate_scale: float, seed: int):
    """`size` perturbed copies of `base`: control points + scale·N(0, 1) [rad] on every entry,
    θ̇0 · (1 + rate_scale·N(0, 1)); member 0 is `base` unchanged."""
    rng = np.random.default_rng(seed)
    points = np.asarray(base.points)[None] + scale * rng.normal(size=(size, *base.points.shape))
    thetadot0 = float(base.thetadot0) * (1.0 + rate_scale * rng.normal(size=size))
    points[0], thetadot0[0] = np.asarray(base.points), float(base.thetadot0)
    return points, thetadot0


def jax_functions(base: Gait, params: RobotParams, config: SimConfig, devices=None):
    """(batched evaluation, batched value-and-gradient), both jitted over a leading batch axis
    (one vmap; split across `devices` where there are several, see `_BySize`)."""

    def evaluate(points, thetadot0):
        gait = Gait(points, thetadot0, base.theta_e1, base.theta_e3, base.rules, "")
        sol = simulate_reduced(gait, params, config)
        objective = sol.total_time + jnp.sum(sol.periodicity_residual**2)
        return dict(
            objective=objective,
            total_time=sol.total_time,
            status=sol.status,
            failed_phase=sol.failed_phase,
            durations=sol.phases.duration,
            theta_end=sol.phases.theta_end,
            thetadot_end=sol.phases.thetadot_end,
            theta_final=sol.theta_final,
            thetadot_final=sol.thetadot_final,
        )

    def objective(points, thetadot0):
        return evaluate(points, thetadot0)["objective"]

    value = jax.vmap(evaluate)
    value_and_grad = jax.vmap(jax.value_and_grad(objective, argnums=(0, 1)))
    if devices is None or len(devices) < 2:
        return jax.jit(value), jax.jit(value_and_grad)
    # diffrax's event solves do not trace under shard_map; the batch axis is partitioned by XLA
    # instead (jit with a batch sharding).  Its loops then agree across the devices at every
    # step, which costs more than it gains below 64 members (measured: batch 4 at 75 evals/s
    # split, 322 whole); those, and batches that do not divide evenly, run on one device.
    from semiquad_jax.design.batch import _batch_sharding

    batch = _batch_sharding(devices)
    split = [jax.jit(f, in_shardings=batch, out_shardings=batch) for f in (value, value_and_grad)]
    whole = [jax.jit(f) for f in (value, value_and_grad)]
    return tuple(_BySize(s, w, len(devices)) for s, w in zip(split, whole, strict=True))


class _BySize:
    """`split` for batches of 64 or more that divide by `parts`, else `whole` (both jitted;
    `lower` as jit's)."""

    def __init__(self, split, whole, parts):
        self.split, self.whole, self.parts = split, whole, parts

    def _pick(self, args):
        size = args[0].shape[0]
        return self.split if size >= 64 and size % self.parts == 0 else self.whole

    def __call__(self, *args):
        return self._pick(args)(*args)

    def lower(self, *args):
        return self._pick(args).lower(*args)


def theta_domain_functions(base: Gait, params: RobotParams, chunk: int = 256, nodes: int = 33, devices=None):
    """The θ-domain fast path (design/fast.py: spectral quadrature, no ODE solver), batched:
    (evaluation, value-and-gradient of T_tot + periodicity²).  The lift curves end at θe¹/θe³ and
    θ̇0 is derived there, so its numbers describe a neighbouring problem of the same cost.
    Batches over `chunk` members are evaluated `chunk` at a time (`fast.chunked_vmap`; 0: plain
    vmap), split across `devices` where there are several and the batch divides evenly."""
    from semiquad_jax.design.fast import chunked_vmap, fast_cycle

    def evaluate(points, thetadot0):
        gait = Gait(points, thetadot0, base.theta_e1, base.theta_e3, base.rules, "")
        out = fast_cycle(gait, params, impact="thesis", hzd=False, c1=False, nodes=nodes)
        return out["T_tot"] + out["periodicity"] ** 2

    value = jax.jit(chunked_vmap(evaluate, chunk, devices))
    value_and_grad = jax.jit(chunked_vmap(jax.value_and_grad(evaluate), chunk, devices))
    return value, value_and_grad


def time_jax(fn, args, min_time: float, max_repeats: int):
    """(compile s, warm-up s, median run s, number of timed runs, output)."""
    start = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    warmup_s = time.perf_counter() - start
    times: list[float] = []
    while not times or (len(times) < max_repeats and sum(times) < min_time):
        start = time.perf_counter()
        out = jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - start)
    return compile_s, warmup_s, statistics.median(times), len(times), jax.device_get(out)


def time_scipy(gaits, robot, config: SimConfig, min_time: float, max_repeats: int):
    """(median loop time s, number of timed loops, results) of the scipy loop, with the JAX
    configuration's tolerances and limits."""
    times: list[float] = []
    while not times or (len(times) < max_repeats and sum(times) < min_time):
        start = time.perf_counter()
        results = sb.evaluate_batch(
            gaits,
            robot,
            impact=config.impact,
            rtol=config.rtol,
            atol=config.atol,
            max_phase_time=config.max_phase_time,
            theta_bounds=config.theta_bounds,
            touchdown_tol=config.touchdown_tol,
        )
        times.append(time.perf_counter() - start)
    return statistics.median(times), len(times), results


def machine_info() -> dict:
    device = jax.devices()[0]
    return _machine.machine_info(
        device=f"{device.platform}:{getattr(device, 'device_kind', str(device))}",
        x64=bool(jax.config.jax_enable_x64),
    )


def code_version() -> dict:
    """Commit of the checkout and the package files that differ from it (others edit concurrently)."""

    def git(*cmd):
        try:
            return subprocess.run(
                ["git", *cmd], cwd=ROOT, capture_output=True, text=True, timeout=10
            ).stdout.rstrip()
        except (OSError, subprocess.SubprocessError):
            return None

    status = git("status", "--porcelain", "--", "semiquad_jax", "benchmarks/scipy_baseline.py")
    return {
        "commit": git("rev-parse", "HEAD"),
        "modified": [line[3:] for line in status.splitlines()] if status else [],
    }


def agreement(jax_out: dict, scipy_results) -> dict:
    """Compare the members both backends evaluated (the first len(scipy_results) of the batch)."""
    n = len(scipy_results)
    status_jax = np.asarray(jax_out["status"][:n])
    status_sp = np.array([r.status for r in scipy_results])
    both = (status_jax == 0) & (status_sp == 0)
    t_jax = np.asarray(jax_out["total_time"][:n])
    t_sp = np.array([r.total_time for r in scipy_results])
    dur_jax = np.asarray(jax_out["durations"][:n])
    dur_sp = np.array([r.durations for r in scipy_results])
    fin_jax = np.stack([jax_out["theta_final"][:n], jax_out["thetadot_final"][:n]], axis=1)
    fin_sp = np.array([[r.theta_final, r.thetadot_final] for r in scipy_results])

    def max_diff(a, b):
        return float(np.max(np.abs(a[both] - b[both]))) if np.any(both) else None

    return {
        "members_compared": int(n),
        "both_ok": int(np.sum(both)),
        "status_mismatches": int(np.sum(status_jax != status_sp)),
        "max_abs_diff_total_time": max_diff(t_jax, t_sp),
        "max_abs_diff_durations": max_diff(dur_jax, dur_sp),
        "max_abs_diff_final_state": max_diff(fin_jax, fin_sp),
    }


def sdp_vs_size(base: Gait, quick: bool) -> dict:
    """The SDP's build and solve time over (M, N) on `base` (thesis impact), with the sweep's time:
    the study of benchmarks/sdp_vs_sweep.py (its quick or full grid)."""
    here = str(Path(__file__).resolve().parent)
    if here not in sys.path:
        sys.path.insert(0, here)
    import sdp_vs_sweep as svs

    progress("SDP against its size (benchmarks/sdp_vs_sweep.py study)")
    return svs.study("thesis", base, "thesis", svs.QUICK_GRID if quick else svs.FULL_GRID)


def markdown(report: dict) -> str:
    eps, comp = report["evals_per_second"], report["compile_seconds"]
    m, a = report["machine"], report["agreement"]
    lines = [
        f"# Reduced-dynamics gait evaluation: JAX vs scipy ({report['settings']['mode']})",
        "",
        f"Machine: {m['platform']}, {m['cpu_usable']} usable CPU cores, JAX {m['jax']} on {m['device']}, "
        f"scipy {m['scipy']}, load average at start/end {m['load_average_at_start']} / "
        f"{report['load_average_at_end']}. Tolerances rtol = atol = {report['settings']['tol']:g} on both sides, "
        f"thesis mode, population of perturbed `{report['settings']['base_gait']}`.",
        "",
        "| batch | JAX evals/s | JAX compile [s] | JAX value+grad /s | v+g compile [s] | v+g time / value time "
        "| scipy evals/s | JAX / scipy | JAX ok |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]

    def fmt(x, spec=".1f"):
        return "–" if x is None else format(x, spec)

    for b in report["settings"]["batches"]:
        k = str(b)
        lines.append(
            f"| {b} | {fmt(eps['jax'].get(k))} | {fmt(comp['jax'].get(k))} "
            f"| {fmt(eps['jax_value_and_grad'].get(k))} | {fmt(comp['jax_value_and_grad'].get(k))} "
            f"| {fmt(report['value_and_grad_time_over_value_time'].get(k), '.2f')} "
            f"| {fmt(eps['scipy'].get(k))} | {fmt(report['ratio_jax_over_scipy_by_batch'].get(k), '.2f')} "
            f"| {fmt(report['jax_fraction_ok'].get(k), '.3f')} |"
        )
    lines += [
        "",
        f"JAX / scipy at the largest batch ({report['settings']['batches'][-1]}): "
        f"**{report['ratio_jax_over_scipy']:.2f}**.",
        f"Agreement on the first {a['members_compared']} members: {a['both_ok']} completed in both, "
        f"{a['status_mismatches']} status mismatches, max |ΔT_tot| = {fmt(a['max_abs_diff_total_time'], '.2e')} s, "
        f"max |Δ phase duration| = {fmt(a['max_abs_diff_durations'], '.2e')} s.",
        "",
    ]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="batches up to 256 (default: up to 4096)")
    parser.add_argument("--out", required=True, help="JSON report; a markdown table is written beside it")
    parser.add_argument("--gaits", default=str(DEFAULT_GAITS), help="thesis gait file")
    parser.add_argument("--gait", default="2_velocity_small", help="id of the gait to perturb")
    parser.add_argument(
        "--scale", type=float, default=1e-3, help="std of the control-point perturbation [rad]"
    )
    parser.add_argument("--rate-scale", type=float, default=5e-3, help="relative std of the θ̇0 perturbation")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tol", type=float, default=1e-10, help="rtol = atol of both solvers")
    parser.add_argument("--scipy-max", type=int, default=64, help="most members timed in the scipy loop")
    parser.add_argument("--batches", type=int, nargs="*", default=None, help="override the batch sizes")
    parser.add_argument("--grad-batches", type=int, nargs="*", default=None, help="batches for value+grad")
    parser.add_argument(
        "--theta-batches", type=int, nargs="*", default=None, help="batches of the θ-domain fast path"
    )
    parser.add_argument(
        "--chunk",
        type=int,
        default=256,
        help="θ-domain members per vmapped chunk and device (0: one vmap over the batch)",
    )
    parser.add_argument(
        "--devices",
        type=int,
        default=None,
        help="JAX host devices the θ-domain batch is split across (default: the usable cores; "
        "1: the default device alone)",
    )
    parser.add_argument("--nodes", type=int, default=33, help="Chebyshev nodes a phase of the θ-domain path")
    parser.add_argument("--min-time", type=float, default=2.0, help="timed runs until this many seconds")
    parser.add_argument("--max-repeats", type=int, default=5)
    parser.add_argument(
        "--no-sdp",
        action="store_true",
        help="skip the SDP solve time against its size (M basis functions, N LMI times)",
    )
    args = parser.parse_args(argv)

    if args.nodes < 3:
        raise SystemExit(f"--nodes must be >= 3 (Chebyshev nodes a phase), got {args.nodes}")
    if not jax.config.jax_enable_x64:
        raise SystemExit("float64 is required (semiquad_jax enables jax_enable_x64 on import)")
    batches = sorted(args.batches) if args.batches else list(QUICK_BATCHES if args.quick else FULL_BATCHES)
    grad_batches = args.grad_batches
    if grad_batches is None:
        grad_batches = list(QUICK_GRAD_BATCHES if args.quick else FULL_GRAD_BATCHES)
    grad_batches = [b for b in grad_batches if b in batches]

    base = next((g for g in load_gaits(args.gaits) if g.name == args.gait), None)
    if base is None:
        raise SystemExit(f"no gait {args.gait!r} in {args.gaits}")
    params, config, robot = RobotParams(), SimConfig.thesis(rtol=args.tol, atol=args.tol), sb.Robot()
    theta_batches = sorted(args.theta_batches) if args.theta_batches else None
    if theta_batches is None:
        theta_batches = list(QUICK_THETA_BATCHES if args.quick else FULL_THETA_BATCHES)
    points, thetadot0 = population(
        base, max(*FULL_BATCHES, *batches, *theta_batches), args.scale, args.rate_scale, args.seed
    )
    scipy_gaits = [
        sb.BaselineGait(points[i], thetadot0[i], float(base.theta_e1), float(base.theta_e3))
        for i in range(min(args.scipy_max, len(thetadot0)))
    ]
    devices = jax.devices()[: args.devices] if args.devices else jax.devices()
    value_fn, grad_fn = jax_functions(base, params, config, devices)
    info = machine_info()
    progress(
        f"machine: {info['platform']}, {info['cpu_usable']} cores, jax {info['jax']} on {info['device']}"
    )
    progress(f"batches {batches}, value+grad at {grad_batches}, tol {args.tol:g}, gait {args.gait}")

    eps = {"jax": {}, "jax_value_and_grad": {}, "scipy": {}}
    compile_s = {"jax": {}, "jax_value_and_grad": {}}
    warmup_s = {"jax": {}, "jax_value_and_grad": {}}
    run_s = {"jax": {}, "jax_value_and_grad": {}, "scipy": {}}
    fraction_ok, grad_finite, scipy_members, scipy_cache = {}, {}, {}, {}
    jax_outputs = {}

    for b in batches:
        k = str(b)
        batch_args = (jnp.asarray(points[:b]), jnp.asarray(thetadot0[:b]))
        c, w, r, n, out = time_jax(value_fn, batch_args, args.min_time, args.max_repeats)
        compile_s["jax"][k], warmup_s["jax"][k], run_s["jax"][k], eps["jax"][k] = c, w, r, b / r
        fraction_ok[k] = float(np.mean(out["status"] == 0))
        jax_outputs[b] = out
        progress(
            f"jax        batch {b:5d}: compile {c:6.1f} s, run {r:8.4f} s ({n} runs) -> {b / r:9.1f} evals/s"
        )

        if b in grad_batches:
            c, w, r, n, (val, grads) = time_jax(grad_fn, batch_args, args.min_time, args.max_repeats)
            compile_s["jax_value_and_grad"][k], warmup_s["jax_value_and_grad"][k] = c, w
            run_s["jax_value_and_grad"][k], eps["jax_value_and_grad"][k] = r, b / r
            grad_finite[k] = float(
                np.mean(np.all(np.isfinite(grads[0]), axis=(1, 2, 3)) & np.isfinite(grads[1]))
            )
            progress(
                f"value+grad batch {b:5d}: compile {c:6.1f} s, run {r:8.4f} s ({n} runs) -> {b / r:9.1f} /s"
            )

        m = min(b, len(scipy_gaits))
        if m not in scipy_cache:
            scipy_cache[m] = time_scipy(scipy_gaits[:m], robot, config, args.min_time, args.max_repeats)
            t, n, _ = scipy_cache[m]
            progress(f"scipy      {m:5d} members: {t:8.3f} s ({n} runs) -> {m / t:9.1f} evals/s")
        t, _, _ = scipy_cache[m]
        scipy_members[k], run_s["scipy"][k], eps["scipy"][k] = m, t, m / t

    # The θ-domain fast path (used by the gait optimiser), same population and batches.
    fast_value, fast_grad = theta_domain_functions(base, params, args.chunk, args.nodes, devices)
    progress(
        f"θ-domain path: {args.nodes} nodes a phase, chunks of {args.chunk}, over {len(devices)} device(s)"
    )
    eps["jax_theta_domain"], eps["jax_theta_domain_value_and_grad"] = {}, {}
    compile_s["jax_theta_domain"], compile_s["jax_theta_domain_value_and_grad"] = {}, {}
    for b in theta_batches:
        k = str(b)
        batch_args = (jnp.asarray(points[:b]), jnp.asarray(thetadot0[:b]))
        c, _, r, n, _ = time_jax(fast_value, batch_args, args.min_time, args.max_repeats)
        compile_s["jax_theta_domain"][k], eps["jax_theta_domain"][k] = c, b / r
        cg, _, rg, _, _ = time_jax(fast_grad, batch_args, args.min_time, args.max_repeats)
        compile_s["jax_theta_domain_value_and_grad"][k] = cg
        eps["jax_theta_domain_value_and_grad"][k] = b / rg
        progress(
            f"θ-domain   batch {b:5d}: compile {c:6.1f} / {cg:6.1f} s, run {r:8.4f} s -> {b / r:9.1f} evals/s, "
            f"value+grad {b / rg:9.1f} /s"
        )

    ratio = {k: eps["jax"][k] / eps["scipy"][k] for k in eps["jax"]}
    # The scipy loop's rate does not depend on the batch (measured on up to --scipy-max members).
    scipy_rate = eps["scipy"][str(batches[-1])]
    ratio_fast = {k: eps["jax_theta_domain"][k] / scipy_rate for k in eps["jax_theta_domain"]}
    vg_cost = {k: run_s["jax_value_and_grad"][k] / run_s["jax"][k] for k in run_s["jax_value_and_grad"]}
    largest = batches[-1]
    m_largest = scipy_members[str(largest)]
    report = {
        "settings": {
            "quick": args.quick,
            "mode": "custom" if args.batches else ("quick" if args.quick else "full"),
            "batches": batches,
            "grad_batches": grad_batches,
            "theta_domain_chunk": args.chunk,
            "theta_domain_nodes": args.nodes,
            "theta_domain_devices": [str(d) for d in devices],
            "tol": args.tol,
            "impact": "thesis",
            "gait_file": str(args.gaits),
            "base_gait": args.gait,
            "scale": args.scale,
            "rate_scale": args.rate_scale,
            "seed": args.seed,
            "jax_solver": "diffrax Tsit5, PID controller, SimConfig.thesis defaults otherwise",
            "sim_config": {
                "max_phase_time": config.max_phase_time,
                "max_steps": config.max_steps,
                "theta_bounds": list(config.theta_bounds),
                "grid": config.grid,
            },
            "scipy_solver": "solve_ivp DOP853, max_step 5 % of max_phase_time, terminal events",
            "timing": f"median of >= 1 timed runs (until {args.min_time} s or {args.max_repeats} runs); "
            "JAX after an AOT compile and one warm-up call",
        },
        "machine": info,
        "code": code_version(),
        "evals_per_second": eps,
        "compile_seconds": compile_s,
        "warmup_seconds": warmup_s,
        "run_seconds": run_s,
        "scipy_members_measured": scipy_members,
        "ratio_jax_over_scipy": ratio[str(largest)],
        "ratio_jax_over_scipy_by_batch": ratio,
        "ratio_theta_domain_over_scipy": ratio_fast[str(max(theta_batches))],
        "theta_domain_batches": theta_batches,
        "ratio_theta_domain_over_scipy_by_batch": ratio_fast,
        "value_and_grad_time_over_value_time": vg_cost,
        "jax_fraction_ok": fraction_ok,
        "jax_grad_finite_fraction": grad_finite,
        "agreement": agreement(jax_outputs[largest], scipy_cache[m_largest][2]),
        "load_average_at_end": _machine.load_average(),
    }
    if not args.no_sdp:
        report["sdp_vs_size"] = sdp_vs_size(base, args.quick)
    report["wall_seconds"] = time.perf_counter() - _T0
    out_path = Path(args.out)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(report, indent=2) + "\n")
    table = markdown(report)
    table += (
        "\nθ-domain fast path (design/fast.py, spectral quadrature, no ODE solver; the optimiser's path; "
        f"{args.nodes} nodes a phase, chunks of {args.chunk}, the batch split over {len(devices)} device(s)):\n\n"
        "| batch | evals/s | value+grad /s | compile [s] | v+g compile [s] | ratio to scipy |\n"
        "|---:|---:|---:|---:|---:|---:|\n"
        + "".join(
            f"| {k} | {eps['jax_theta_domain'][k]:.1f} | {eps['jax_theta_domain_value_and_grad'][k]:.1f} | "
            f"{compile_s['jax_theta_domain'][k]:.1f} | {compile_s['jax_theta_domain_value_and_grad'][k]:.1f} | "
            f"{ratio_fast[k]:.1f} |\n"
            for k in eps["jax_theta_domain"]
        )
    )
    if "sdp_vs_size" in report:
        sv = report["sdp_vs_size"]
        sweep = sv["riccati_sweep"]
        table += (
            f"\nSDP (Clarabel) solve time against its size on `{sv['gait']}` ({sv['impact']} impact; cubic "
            "B-splines, graded; benchmarks/sdp_vs_sweep.py has the accuracy columns), against the periodic "
            f"Riccati sweep: {sweep['sweeps']} sweeps, warm {sweep['seconds_warm']:.1f} s, ρ {sweep['spectral_radius']:.4g}:\n\n"
            "| basis | M | N | unknowns | PSD cones | build [s] | solve [s] | solve / warm sweep | ρ raw SDP |\n"
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|\n"
            + "".join(
                f"| {r['basis']} | {r['functions']} | {r['lmi_samples']} | {r['variables']} | {r['psd_cones']} | "
                f"{r['build_seconds']:.2f} | {r['solve_seconds']:.1f} | {r['solve_seconds'] / sweep['seconds_warm']:.1f} | "
                f"{r['spectral_radius']:.4g} |\n"
                for r in sv["sdp"]
                if "error" not in r
            )
        )
    out_path.with_suffix(".md").write_text(table)
    print(table)
    progress(f"wrote {out_path} and {out_path.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
