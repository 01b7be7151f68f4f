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
import secrets
import tempfile
from collections.abc import Callable
from contextlib import contextmanager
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


def _temporary_beside(path: Path) -> str:
    """A new empty file beside path under a temporary name (.NAME.<random>.tmp), created as a plain open() would
    create it: the process's umask and the folder's default ACL apply (tempfile.mkstemp makes 0600, and the renamed
    results would be readable by their owner only)."""
    for _ in range(100):
        tmp = path.parent / f".{path.name}.{secrets.token_hex(6)}.tmp"
        try:
            os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666))
        except FileExistsError:
            continue
        return str(tmp)
    raise FileExistsError(f"no free temporary name beside {path}")


@contextmanager
def _replacing(path: Path):
    """Yield a temporary file's name beside path; renamed to path when the block ends, removed if it raises."""
    tmp = _temporary_beside(path)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write data to path through a temporary file in the same folder and an atomic rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with _replacing(path) as tmp, open(tmp, "wb") as handle:
        handle.write(data)


def write_h5_atomically(path: Path, fill: Callable[[Any], Any]) -> Any:
    """Run fill(h5) on a new HDF5 file under a temporary name beside path, then rename it to path; returns fill's
    result."""
    import h5py

    with _replacing(Path(path)) as tmp, h5py.File(tmp, "w") as h5:
        return fill(h5)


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


def folder_problem(path: str | Path) -> str | None:
    """Why a run could not make the folder `path` and write into it, or None where it can.

    Checked before a run makes or writes anything: the path must be a folder or not exist yet, the nearest existing
    path above it must be a folder (not a file), and a file must be creatable there. The last is a real probe, an
    empty file created and removed at once, because the permission bits alone do not tell: root writes through
    chmod 0555, while a read-only mount or a pseudo file system such as /sys or /proc refuses even root.
    """
    path = Path(path)
    if os.path.lexists(path) and not path.is_dir():
        return "it is a file, not a folder"
    existing = path
    while not os.path.lexists(existing) and existing != existing.parent:  # lexists: False on any error too
        existing = existing.parent
    if existing != path and not existing.is_dir():
        what = "a link to nothing" if existing.is_symlink() and not existing.exists() else "a file, not a folder"
        return f"{existing} is {what}"
    try:
        handle, probe = tempfile.mkstemp(prefix=".warpfibre-probe-", dir=existing)
    except OSError as error:
        return f"{existing} cannot be written ({error.strerror or error})"
    os.close(handle)
    os.unlink(probe)
    return None


class RunDirectory:
    """The output folder of one run."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        for stale in self.path.glob(".*.tmp"):  # left by a run killed mid-write
            stale.unlink(missing_ok=True)

    #: what a run writes into its folder (warpfibre.runner, warpfibre.snapshots, warpfibre.render)
    RESULTS = ("run.json", "checkpoint.h5", "timeseries.csv", "spheres.csv", "fibres.csv", "joints.csv",
               "turbulence.csv", "turbulence.png", "spectrum.csv", "spectrum.png", "profile.csv", "profile.png",
               "snapshots/snapshot_*.h5", "snapshots/series.xdmf", "render/*.png")

    def holds_run(self) -> bool:
        """Whether the folder holds an earlier run's record (a run.json with its scene)."""
        try:
            return "scene" in json.loads(self.file("run.json").read_text())
        except (OSError, ValueError):
            return False

    def clear_results(self) -> int:
        """Remove an earlier run's results (RESULTS) before a new run writes here, so that its time series,
        snapshots and XDMF index do not mix with the new run's; nothing else in the folder is touched, and nothing at
        all unless holds_run(). Returns the number of files removed."""
        if not self.holds_run():
            return 0
        removed = 0
        for pattern in self.RESULTS:
            for path in self.path.glob(pattern):
                if path.is_file():
                    path.unlink()
                    removed += 1
        return removed

    def file(self, name: str) -> Path:
        return self.path / name
