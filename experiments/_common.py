"""Shared helpers of the experiment scripts (argument parsing, paths, JSON, progress)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
THESIS_GAITS = ROOT / "semiquad_jax" / "data" / "thesis_gaits.json"  # the published gaits, shipped
RIGID_GAIT = ROOT / "semiquad_jax" / "data" / "rigid_medium_deg3.json"

if str(ROOT) not in sys.path:  # run as `python experiments/NAME.py` from anywhere
    sys.path.insert(0, str(ROOT))


def parser(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--quick", action="store_true", help="a reduced study that runs in under 3 minutes")
    p.add_argument("--out", required=True, help="output folder for figures and the JSON of numbers")
    return p


def setup(args) -> Path:
    """Headless matplotlib, JAX's persistent compilation cache, the output folder."""
    import matplotlib

    matplotlib.use("Agg")
    from semiquad_jax import cli

    cli._enable_cache()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    return out


class Progress:
    def __init__(self, name: str):
        self.name, self.t0 = name, time.perf_counter()

    def __call__(self, message: str) -> None:
        print(f"[{self.name} {time.perf_counter() - self.t0:6.1f} s] {message}", flush=True)


def jsonable(value):
    """Arrays, numpy scalars and nested containers as plain Python (NaN/inf as None)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if hasattr(value, "shape") or isinstance(value, (np.generic, float, int, bool)):
        arr = np.asarray(value)
        if arr.ndim:
            return [jsonable(v) for v in arr.tolist()]
        item = arr.item()
        if isinstance(item, float) and not np.isfinite(item):
            return None
        return item
    return value


def write_json(path: Path, data: dict) -> None:
    path.write_text(json.dumps(jsonable(data), indent=2) + "\n")


def run_studies(
    name: str, study, thesis_gait: str, out: Path, log, rigid_gait=None, thesis: bool = True, **meta
) -> dict:
    """The thesis-mode study on the published gait `thesis_gait`, then the rigid-mode study on
    `rigid_gait` (default the bundled designed gait; skipped with a note when it is missing);
    writes OUT/NAME.json.  ``thesis=False`` runs the rigid-mode study only.

    `study(gait, impact)` returns the JSON-able dict of one study; `meta` goes into the result."""
    import semiquad_jax as sq

    rigid = RIGID_GAIT if rigid_gait is None else Path(rigid_gait)
    result = dict(
        experiment=name,
        **meta,
        rigid_gait=str(rigid),
        studies=[study(sq.load_gait(THESIS_GAITS, thesis_gait), "thesis")] if thesis else [],
    )
    if rigid.exists():
        result["studies"].append(study(sq.load_gait(rigid), "rigid"))
    else:
        log(f"rigid study skipped: {rigid} not found")
        result["rigid_skipped"] = f"{rigid.name} not found"
    write_json(out / f"{name}.json", result)
    log(f"wrote {out / f'{name}.json'}")
    return result
