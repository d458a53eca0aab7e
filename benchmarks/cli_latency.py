"""Latency of one `semiquad simulate` as a whole process (issue 14): cold and warm.

    python benchmarks/cli_latency.py [--runs 5] [--cold-runs 3] [--traced-runs 1]
        [--out benchmarks/results/cli_latency.json]

Each run is a fresh subprocess of
``semiquad simulate thesis:2_velocity_small --impact thesis``
(``python -m semiquad_jax.cli``, this checkout first on the path):

* cold: a fresh, empty cache folder (``SEMIQUAD_JAX_CACHE``) per run, so nothing compiled or
  stored is reused; the shipped export (``semiquad_jax/data/aot``) is, as on a new machine;
* cold, traced: the same without the shipped exports (``SEMIQUAD_JAX_SHIPPED_EXPORTS=``), the
  first run of a gait whose shape or rules no export covers (or after a source change);
* warm: one cache folder, filled by a run not counted;
* import jax: ``python -c "import jax"`` in the same rounds, the start-up no change here removes.

Wall time and the child's CPU time (user + sys, from ``wait4``) per run; min and median.  The
machine is shared: the load average is recorded before and after, and ratios within one run
are the fair comparison.  Every run's printed summary must equal the first's.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

COMMAND = ["-m", "semiquad_jax.cli", "simulate", "thesis:2_velocity_small", "--impact", "thesis"]


def load_average():
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def run(argv: list[str], env: dict) -> dict:
    before = os.times()
    start = time.perf_counter()
    proc = subprocess.run(argv, capture_output=True, env=env, cwd=ROOT)
    wall = time.perf_counter() - start
    after = os.times()
    if proc.returncode:
        raise RuntimeError(f"{' '.join(argv)} failed ({proc.returncode}):\n{proc.stderr.decode()[-2000:]}")
    cpu = (after.children_user - before.children_user) + (after.children_system - before.children_system)
    return {"wall_s": round(wall, 3), "cpu_s": round(cpu, 3), "stdout": proc.stdout.decode()}


def summarise(runs: list[dict]) -> dict:
    out = {"runs": [{k: r[k] for k in ("wall_s", "cpu_s")} for r in runs]}
    for key in ("wall_s", "cpu_s"):
        values = [r[key] for r in runs]
        out[key.replace("_s", "_min_s")] = min(values)
        out[key.replace("_s", "_median_s")] = round(statistics.median(values), 3)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="warm runs and import-jax runs (default 5)")
    parser.add_argument(
        "--cold-runs", type=int, default=3, help="cold runs with the shipped export (default 3)"
    )
    parser.add_argument(
        "--traced-runs", type=int, default=1, help="cold runs without it (default 1; 0: none)"
    )
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "cli_latency.json")
    args = parser.parse_args(argv)
    for name in ("runs", "cold_runs"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.traced_runs < 0:
        raise ValueError(f"--traced-runs must be >= 0, got {args.traced_runs}")

    python = sys.executable
    base = {**os.environ, "PYTHONPATH": str(ROOT)}
    base.pop("SEMIQUAD_JAX_SHIPPED_EXPORTS", None)
    report = {
        "command": "semiquad simulate thesis:2_velocity_small --impact thesis",
        "python": python,
        "cpu_count": os.cpu_count(),
        "load_average_at_start": load_average(),
    }
    outputs = []
    with tempfile.TemporaryDirectory(prefix="cli_latency_") as tmp:
        tmp = Path(tmp)

        def cold(k: int, shipped: bool) -> dict:
            env = {**base, "SEMIQUAD_JAX_CACHE": str(tmp / f"cold_{shipped}_{k}")}
            if not shipped:
                env["SEMIQUAD_JAX_SHIPPED_EXPORTS"] = ""
            r = run([python, *COMMAND], env)
            outputs.append(r["stdout"])
            print(
                f"cold{'' if shipped else ' traced'} {k}: {r['wall_s']:.2f} s wall, {r['cpu_s']:.2f} s CPU",
                flush=True,
            )
            return r

        report["cold"] = summarise([cold(k, True) for k in range(args.cold_runs)])
        if args.traced_runs:
            report["cold_traced"] = summarise([cold(k, False) for k in range(args.traced_runs)])

        warm_env = {**base, "SEMIQUAD_JAX_CACHE": str(tmp / "warm")}
        outputs.append(run([python, *COMMAND], warm_env)["stdout"])  # fills the cache, not counted
        warm, floor = [], []
        for k in range(args.runs):  # alternating, so that both see the same load
            warm.append(run([python, *COMMAND], warm_env))
            outputs.append(warm[-1]["stdout"])
            floor.append(run([python, "-c", "import jax"], base))
            print(
                f"warm {k}: {warm[-1]['wall_s']:.2f} s wall, {warm[-1]['cpu_s']:.2f} s CPU; "
                f"import jax {floor[-1]['wall_s']:.2f} s wall",
                flush=True,
            )
        report["warm"] = summarise(warm)
        report["import_jax"] = summarise(floor)
        report["warm_over_import_jax_median_wall"] = round(
            statistics.median(w["wall_s"] / f["wall_s"] for w, f in zip(warm, floor, strict=True)), 3
        )
    report["outputs_identical"] = all(o == outputs[0] for o in outputs)
    report["output"] = outputs[0]
    report["load_average_at_end"] = load_average()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps({k: v for k, v in report.items() if k != "output"}, indent=2))
    if not report["outputs_identical"]:
        print("warning: the runs printed different summaries", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
