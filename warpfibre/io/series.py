"""Time series written as they are made: each diagnostics round's rows are appended to their CSV file and flushed,
so a run that is killed, stopped or crashes keeps every row up to the last round (Dedalus-style output handlers; the
run folder's timeseries.csv, spheres.csv, fibres.csv, joints.csv and turbulence.csv).

A resumed run keeps the rows up to its checkpoint's step and drops those after it (the run that stopped wrote them
from a state the checkpoint no longer holds), rewriting the file once, atomically, before it appends again. A row a
kill cut short lies after the last checkpoint (rows of a step are flushed before its checkpoint is written), so the
step filter drops it with the rest, and a line missing fields is dropped whatever its step.
"""

from __future__ import annotations

import csv
from pathlib import Path

from .output import atomic_write_bytes, csv_text, csv_value


class SeriesFile:
    """One CSV time series of a run, appended row by row.

    Args:
        path: the CSV file.
    Attributes:
        rows: every row of the series so far, as the file holds it (floats to its 10 digits, read back as numbers):
            what the run's summary is computed from, so that a resumed run's summary is the uninterrupted one's.
        dropped: rows after the checkpoint step that resume() removed.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.rows: list[dict] = []
        self.dropped = 0
        self._fields: list[str] | None = None
        self._handle = None
        self._writer = None

    def start(self) -> None:
        """A fresh series: the file is (re)written with the header of the first row appended."""
        self.rows, self.dropped, self._fields = [], 0, None
        self.close()
        self.path.unlink(missing_ok=True)

    def resume(self, step: int) -> None:
        """Continue the series in the file from step `step` (a checkpoint's): rows up to it are kept, the later ones
        and any line a kill cut short are dropped (counted in `dropped`), and the file is rewritten with the kept
        rows before new rows are appended."""
        self.close()
        read = []
        if self.path.exists():
            with open(self.path, newline="") as handle:
                reader = csv.DictReader(handle)
                self._fields = list(reader.fieldnames or []) or None
                read = list(reader)
        complete = [r for r in read if None not in r.values() and None not in r]
        self.rows = [{k: _number(v) for k, v in r.items()} for r in complete
                     if _step(r) is not None and _step(r) <= step]
        self.dropped = len(read) - len(self.rows)
        if self._fields is not None:
            atomic_write_bytes(self.path, csv_text(self._fields, self.rows).encode())

    def append(self, rows: list[dict]) -> None:
        """Append rows (of the series' columns) and flush them to the file."""
        if not rows:
            return
        if self._handle is None:
            fresh = self._fields is None or not self.path.exists()
            if self._fields is None:
                self._fields = list(rows[0])
            self._handle = open(self.path, "a", newline="")  # noqa: SIM115 (kept open for the run's appends)
            # (extrasaction: a series resumed from a file of an earlier version keeps that file's columns)
            self._writer = csv.DictWriter(self._handle, fieldnames=self._fields, lineterminator="\n",
                                          extrasaction="ignore")
            if fresh:
                self._writer.writeheader()
        written = [{k: csv_value(v) for k, v in row.items()} for row in rows]
        for row in written:
            self._writer.writerow(row)
        self._handle.flush()
        self.rows += [{k: _number(v) for k, v in row.items()} for row in written]

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle, self._writer = None, None


def _number(text):
    """A cell as written (csv_value) back as the number it says: an int, a float, or the text itself."""
    if not isinstance(text, str):
        return text
    if text.lstrip("-").isdigit() and text != "-0":  # (-0 is a float's sign, kept as written)
        return int(text)
    try:
        return float(text)
    except ValueError:
        return text


def _step(row: dict) -> int | None:
    try:
        return int(float(row["step"]))
    except (KeyError, TypeError, ValueError):
        return None
