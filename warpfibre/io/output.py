"""Files a run leaves behind. Every file is written under a temporary name and renamed into place, so a
run stopped at any moment leaves only complete files.

Layout of a run folder:
    run.json          resolved scene, derived lattice values, dimensionless numbers, versions, device, timings
    timeseries.csv    one row per diagnostics step (np.genfromtxt(..., names=True, delimiter=",") or pandas)
    spheres.csv       per sphere and diagnostics step: position, velocity, angular velocity, force, torque
    snapshots/        HDF5 snapshots (fields stored (nz, ny, nx[, 3]), spheres) and series.xdmf (warpfibre.snapshots)
    profile.csv/.png  the mean velocity across the walls against the exact solution, when the scene has one
    render/           pictures (warpfibre.render); the folder may hold the user's own pictures too

run.json lists the files the run writes ("results"), so that a new run in the folder removes those and nothing else
(RunDirectory.clear_results).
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


def csv_value(value):
    """A CSV cell: floats to 10 significant digits (nan and inf as such), the rest as they are."""
    return f"{value:.10g}" if isinstance(value, float) else value


def csv_text(fields: list[str], rows: list[dict]) -> str:
    """Rows as CSV text with a header line of `fields`."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: csv_value(v) for k, v in row.items()})
    return buffer.getvalue()


def write_csv(path: Path, rows: list[dict]) -> None:
    """Rows of equal keys as CSV with a header line (atomically)."""
    atomic_write_bytes(path, csv_text(list(rows[0]), rows).encode() if rows else b"")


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

    #: What a run writes into its folder under fixed names, and the snapshot series, whose names follow the steps
    #: (warpfibre.runner, warpfibre.snapshots): the "results" a run's record starts with, listed before any of them is
    #: written, so that a run stopped part-way is still cleared completely. Pictures (render/) are added one by one
    #: as they are made, since render/ may hold the user's own; records without a "results" list (written before
    #: they had one) count as listing RESULTS.
    RESULTS = ("run.json", "checkpoint.h5", "timeseries.csv", "spheres.csv", "fibres.csv", "joints.csv",
               "turbulence.csv", "turbulence.png", "spectrum.csv", "spectrum.png", "profile.csv", "profile.png",
               "snapshots/snapshot_*.h5", "snapshots/series.xdmf")

    def _record(self) -> dict | None:
        return run_record(self.path)

    def holds_run(self) -> bool:
        """Whether the folder holds an earlier run's record (a run.json with its scene)."""
        return self._record() is not None

    def recorded_results(self) -> list[str]:
        """The results the earlier run here lists in its run.json: paths relative to the folder (glob patterns for
        the snapshot series); RESULTS for a record without the list; none without a record."""
        record = self._record()
        if record is None:
            return []
        listed = record.get("results")
        return [str(p) for p in listed] if isinstance(listed, list) else list(self.RESULTS)

    def results_to_record(self, resume: bool) -> list[str]:
        """The "results" a run's record starts with: RESULTS, and for a resumed run also what its earlier part
        listed beyond them (its pictures), so that a later new run still clears those."""
        listed = list(self.RESULTS)
        if resume:
            listed += [p for p in self.recorded_results() if p not in listed]
        return listed

    def clear_results(self) -> int:
        """Remove an earlier run's results before a new run writes here, so that its time series, snapshots and
        XDMF index do not mix with the new run's: exactly what the earlier run's run.json lists (recorded_results);
        nothing else in the folder is touched (a picture of the user's own in render/ stays), and nothing at all
        without a run record. Returns the number of files removed."""
        removed = 0
        for entry in self.recorded_results():
            if not entry or Path(entry).is_absolute() or ".." in Path(entry).parts:
                continue  # a hand-edited record must not reach outside the folder
            for path in self.path.glob(entry):
                if path.is_file():
                    path.unlink()
                    removed += 1
        return removed

    def file(self, name: str) -> Path:
        return self.path / name


def list_results(listed: list[str], folder: str | Path, paths) -> list[str]:
    """listed (a record's "results") with the paths that lie inside folder added as paths relative to it, once
    each; others are not the run's and are left out."""
    root = Path(folder).resolve()
    out = list(listed)
    for path in paths:
        resolved = Path(path).resolve()
        if root in resolved.parents:
            relative = resolved.relative_to(root).as_posix()
            if relative not in out:
                out.append(relative)
    return out


def run_record(folder: str | Path) -> dict | None:
    """The run.json of a run in folder (a record with its scene), or None."""
    try:
        record = json.loads((Path(folder) / "run.json").read_text())
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) and "scene" in record else None


def add_results(folder: str | Path, paths) -> None:
    """List files written into a run folder after its run (pictures of warpfibre render) among the results of its
    run.json, so that a new run there removes them with the rest (RunDirectory.clear_results); files outside the
    folder, or a folder without a run record, are left out. (Not a RunDirectory: opening one removes temporary
    files, which a run still writing there may own.)"""
    record = run_record(folder)
    if record is None:
        return
    listed = record.get("results")
    listed = list(listed) if isinstance(listed, list) else list(RunDirectory.RESULTS)
    updated = list_results(listed, folder, paths)
    if updated != listed:
        record["results"] = updated
        write_json(Path(folder) / "run.json", record)
