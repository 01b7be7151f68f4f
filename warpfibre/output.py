"""Files a run leaves behind. Every file is written under a temporary name and renamed into place, so a
run stopped at any moment leaves only complete files.

Layout of a run folder:
    run.json          resolved scene, derived lattice values, dimensionless numbers, versions, device, timings
    timeseries.csv    one row per diagnostics step (np.genfromtxt(..., names=True, delimiter=",") or pandas)
    spheres.csv       per sphere and diagnostics step: position, velocity, angular velocity, force, torque
    snapshots/        HDF5 snapshots (fields stored (nz, ny, nx[, 3]), spheres) and series.xdmf (warpfibre.snapshots)
    profile.csv/.png  the mean velocity across the walls against the exact solution, when the scene has one
"""

from __future__ import annotations

import csv
import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np


def pyplot():
    """matplotlib.pyplot on the non-interactive Agg backend (files only), or None if matplotlib is missing."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    return plt


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write data to path through a temporary file in the same folder and an atomic rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def write_json(path: Path, data: dict) -> None:
    atomic_write_bytes(path, (json.dumps(_jsonable(data), indent=2) + "\n").encode())


def write_csv(path: Path, rows: list[dict]) -> None:
    """Rows of equal keys as CSV with a header line."""
    buffer = io.StringIO()
    if rows:
        writer = csv.DictWriter(buffer, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: (f"{v:.10g}" if isinstance(v, float) else v) for k, v in row.items()})
    atomic_write_bytes(path, buffer.getvalue().encode())


class RunDirectory:
    """The output folder of one run."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        for stale in self.path.glob(".*.tmp"):  # left by a run killed mid-write
            stale.unlink(missing_ok=True)

    def file(self, name: str) -> Path:
        return self.path / name
