"""The ``--weight FIELD=VALUE`` option of the design benchmarks (run_design.py, continuation.py):
any field of :class:`semiquad_jax.design.problem.objective.ObjectiveWeights` set from the command line."""

from __future__ import annotations

import dataclasses


def add_weight_argument(ap) -> None:
    ap.add_argument(
        "--weight",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="another ObjectiveWeights field, e.g. trailing_velocity=1e7; repeatable",
    )


def weight_overrides(ap, items) -> dict:
    """{field: value} of the --weight items; a bad field or value is an argparse error."""
    from semiquad_jax.design.problem.objective import ObjectiveWeights

    fields = {f.name for f in dataclasses.fields(ObjectiveWeights)}
    out = {}
    for item in items:
        field, _, value = item.partition("=")
        if field not in fields:
            ap.error(f"--weight {item}: {field!r} is not an ObjectiveWeights field")
        try:
            out[field] = float(value)
        except ValueError:
            ap.error(f"--weight {item}: the value must be a number")
    return out
