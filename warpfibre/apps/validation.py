"""The row of a validation table: what was measured, against what, how well, at what cost (warpfibre validate)."""

from __future__ import annotations

import contextlib
import contextvars
import copy
from dataclasses import asdict, dataclass

import numpy as np

#: The population storage every case of the running suite uses (fluid.storage; run_suite(storage=...)).
_STORAGE = contextvars.ContextVar("validation_storage", default="fp32")


@contextlib.contextmanager
def storage_of_cases(storage: str):
    """Run the cases inside with their populations stored as `storage` (the precision axis of a table)."""
    token = _STORAGE.set(storage)
    try:
        yield
    finally:
        _STORAGE.reset(token)


def case_storage() -> str:
    return _STORAGE.get()


def case_scene(data: dict, source: str = "validate"):
    """A validation case's Scene from its data, stored as the running suite asks (storage_of_cases)."""
    from ..setup.scene import scene_from_dict

    if case_storage() != "fp32":
        data = copy.deepcopy(data)
        data.setdefault("fluid", {})["storage"] = case_storage()
    return scene_from_dict(data, source)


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
    storage: str = "fp32"  # how the case's populations were stored (fluid.storage)

    @property
    def passed(self) -> bool:
        return bool(np.isfinite(self.error) and abs(self.error) <= self.tolerance)

    def to_dict(self) -> dict:
        return {**asdict(self), "passed": self.passed}
