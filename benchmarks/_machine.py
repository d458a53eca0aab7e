"""What the benchmark reports record about the machine they ran on (shared by speed.py and
sdp_vs_sweep.py)."""

from __future__ import annotations

import os
import platform

import jax
import numpy as np
import scipy


def load_average():
    """1/5/15-minute load averages: other processes on a 2-core machine distort every number."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def machine_info(**extra) -> dict:
    """Platform, CPU cores (all and usable), Python, JAX (version, backend), numpy, scipy and the
    load average now, plus the `extra` entries of the caller."""
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "cpu_usable": usable,
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jax_backend": jax.default_backend(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        **extra,
        "load_average_at_start": load_average(),
    }
