"""Model and State: what a batch of scenes is, and what changes as it runs (Newton's split, DESIGN.md).

The Model is fixed for a run: the scenes and their derived lattice values, the lattice, and which spheres and fibres
belong to which scene (the components' parameter arrays on the device are made from it once). The State names every
device array that changes over a run and that a run needs to continue, and how one scene's part is cut out of each:
a checkpoint holds exactly the State (warpfibre.io.checkpoint), so new state (a contact history, broken joints)
is one more StateField, and the checkpoint follows.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..setup.derive import Derived
from ..setup.scene import Scene

#: StateField.part values: how scene b's part is cut from an array of the whole batch.
PARTS = ("nodes", "spheres", "scene", "batch")


@dataclass(frozen=True)
class Model:
    """A batch of scenes of one structure (warpfibre.setup.batch), fixed for the run.

    Attributes:
        scenes, deriveds: the scenes and their derived lattice values, in batch order.
        shape: (nx, ny, nz) nodes of one scene; the batch lies side by side along x.
        sphere_range: (B + 1,) scene b owns spheres sphere_range[b] .. sphere_range[b + 1] - 1.
        sphere_scene: (S,) int32, the scene of each sphere.
        fibre_range: (B + 1,) scene b owns fibres fibre_range[b] .. fibre_range[b + 1] - 1 (free spheres are fibres
            of one).
        fibre_scene: (F,) int32, the scene of each fibre; fibre_group: (F,) its [[fibres]] table (-1: a free sphere).
    """

    scenes: tuple[Scene, ...]
    deriveds: tuple[Derived, ...]
    shape: tuple[int, int, int]
    sphere_range: np.ndarray
    sphere_scene: np.ndarray
    fibre_range: np.ndarray
    fibre_scene: np.ndarray
    fibre_group: np.ndarray

    @property
    def batch(self) -> int:
        return len(self.scenes)

    def spheres_of(self, b: int) -> slice:
        return slice(int(self.sphere_range[b]), int(self.sphere_range[b + 1]))

    def fibres_of(self, b: int) -> slice:
        return slice(int(self.fibre_range[b]), int(self.fibre_range[b + 1]))

    def nodes_of(self, b: int) -> slice:
        """Scene b's x range in the (B*nx, ny, nz) fields."""
        return slice(b * self.shape[0], (b + 1) * self.shape[0])


@dataclass(frozen=True)
class StateField:
    """One array of the State.

    Attributes:
        name: its name in a checkpoint ('fluid/populations', 'spheres/position', ...).
        array: the device array now (a callable: the current population buffer is the other one after every step).
        part: how scene b's part is cut out (PARTS): 'nodes' its x range (along the array's node axis: the second of
            the (19, B*nx, ny, nz) populations, the first otherwise), 'spheres' its spheres, 'scene' row b, 'batch'
            the whole array (shared by the batch, e.g. the device's step counter).
    """

    name: str
    array: Callable[[], object]
    part: str

    def __post_init__(self):
        if self.part not in PARTS:
            raise ValueError(f"StateField {self.name}: part {self.part!r} is not one of {PARTS}")


class State:
    """What changes over a run of a Model: its StateFields (and the steps done, Simulation.step_index)."""

    def __init__(self, model: Model, fields: list[StateField]):
        self.model, self.fields = model, tuple(fields)

    def part(self, field: StateField, b: int):
        """Scene b's part of a field's device array (a view: assign() writes the batch's array)."""
        array = field.array()
        if field.part == "batch":
            return array
        if field.part == "scene":
            return array[b : b + 1]
        if field.part == "spheres":
            return array[self.model.spheres_of(b)]
        rows = self.model.nodes_of(b)
        return array[:, rows] if len(array.shape) == 4 else array[rows]

    def names(self) -> list[str]:
        return [f.name for f in self.fields]
