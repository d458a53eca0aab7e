"""Progress of a search on stderr: one logger for every stage of both searches."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

__all__ = ["progress"]


def progress(label: str = "design", t0: float | None = None, enabled: bool = True) -> Callable[[str], None]:
    """A logger that writes ``[label   12.3 s] message`` to stderr, the seconds since `t0` (default:
    now); with `enabled` False it writes nothing."""
    start = time.perf_counter() if t0 is None else t0

    def log(message: str) -> None:
        if enabled:
            print(f"[{label} {time.perf_counter() - start:7.1f} s] {message}", file=sys.stderr, flush=True)

    return log
