"""The row of a validation table: what was measured, against what, how well, at what cost (warpfibre validate)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass
class CaseResult:
    """One validation case: what was measured, against what, how well, at what cost."""

    case: str
    radius: float
    value: float
    reference: float
    error: float  # relative
    tolerance: float  # relative
    steps: int
    nodes: int
    wall_seconds: float
    device: str
    note: str = ""
    samples: dict | None = None  # measured curves behind the value (e.g. theta, Omega of a doublet), for figures

    @property
    def passed(self) -> bool:
        return bool(np.isfinite(self.error) and abs(self.error) <= self.tolerance)

    def to_dict(self) -> dict:
        return {**asdict(self), "passed": self.passed}
