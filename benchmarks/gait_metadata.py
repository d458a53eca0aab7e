"""Recompute the metadata (``metrics``, ``margins``) of one-gait files with the simulator of
record, as ``semiquad simulate --json`` reports them; the gaits' numbers stay as they are.

    python benchmarks/gait_metadata.py semiquad_jax/data/realisable_medium_deg3.json

(:func:`semiquad_jax.summary.refresh_gait_metadata`; rerun it after replacing a bundled gait.)
"""

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from semiquad_jax.summary import refresh_gait_metadata  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("files", nargs="+")
ap.add_argument(
    "--impact", choices=("rigid", "thesis"), default=None, help="default: the file's space.impact"
)
a = ap.parse_args()
for path in a.files:
    try:
        meta = refresh_gait_metadata(path, a.impact)
    except ValueError as err:
        sys.exit(f"error: {err}")
    print(path, meta["metrics"]["status"], meta["margins"])
