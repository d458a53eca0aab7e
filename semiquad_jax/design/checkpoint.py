"""Checkpoint files of the searches: the error they raise, one atomic write, and the constrained
search's checkpoint of finished starts (JSON lines: the run's identity on the first line, then one
line per finished start, appended as it finishes, so that an interrupted run loses no start)."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

__all__ = ["CheckpointError", "atomic_write", "start_records", "begin_starts", "append_start"]


class CheckpointError(ValueError):
    """A checkpoint that cannot be read, or that belongs to another run."""


def atomic_write(path: Path, write: Callable) -> None:
    """``write(f)`` into a temporary file beside `path` (binary, flushed and synced), then renamed
    over `path`: a reader sees the old file or the new one, never a part."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def start_records(path: Path, identity: str) -> dict[int, dict]:
    """The finished starts of a checkpoint of finished starts: {start index: record} (``x`` as a
    numpy array).  A last line cut short by an interruption is skipped.

    Raises:
        CheckpointError: the file cannot be read, or its identity is not `identity`.
    """
    try:
        lines = Path(path).read_text().splitlines()
    except OSError as err:
        raise CheckpointError(f"cannot read checkpoint {path}: {err}") from None
    if not lines or json.loads(lines[0]).get("identity") != identity:
        raise CheckpointError(f"checkpoint {path} belongs to another run (identity differs)")
    done = {}
    for line in lines[1:]:
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut short by the interruption
        rec = row["record"]
        rec["x"] = np.asarray(rec["x"], dtype=float)
        done[int(row["start"])] = rec
    return done


def begin_starts(path: Path, identity: str) -> None:
    """A new checkpoint of finished starts at `path`: its identity line alone."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(dict(identity=identity)) + "\n")


def append_start(path: Path, start: int, record: dict) -> None:
    """Append the record of finished start `start` to the checkpoint at `path`."""
    row = {k: (np.asarray(v).tolist() if k == "x" else v) for k, v in record.items()}
    with Path(path).open("a") as f:
        f.write(json.dumps(dict(start=start, record=row), default=float) + "\n")
