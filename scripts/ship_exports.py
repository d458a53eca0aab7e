"""Rebuild the exports that ship with the package (``semiquad_jax/data/aot``, ``make aot``).

A shipped export spares a first ``semiquad simulate`` the trace of the reduced cycle (it then
only compiles).  It records the source files it was traced from and is ignored once one of them
changes (tests/test_aot.py fails then), so run this after changing the simulator or the metrics:
it writes one export per distinct gait shape and column rules of the given files (default: the
gaits that ship with the package, ``semiquad_jax/data/*.json``, the published ones among them)
under both impact modes, and removes the folder's other exports.

    python scripts/ship_exports.py [GAIT_FILE ...]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from semiquad_jax.aot import SHIPPED_DIR  # noqa: E402
from semiquad_jax.gait import bundled_gait_files, load_gaits  # noqa: E402
from semiquad_jax.summary import ship_exports  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "files", nargs="*", type=Path, help="gait files (default: bundled and published gaits)"
    )
    args = parser.parse_args(argv)
    files = args.files or list(bundled_gait_files().values())
    gaits = [g for f in files for g in load_gaits(f)]
    old = set(SHIPPED_DIR.glob("*.export"))
    paths = ship_exports(gaits)
    for stale in old - set(paths):
        stale.unlink()
    for path in paths:
        print(f"{path.relative_to(ROOT)}  {path.stat().st_size / 1024:.0f} kB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
