"""How a simulation executes, apart from what it computes (DESIGN.md: Model / State / Execution / StepPlan).

A scene file holds physics only. Everything here changes where and in what order the same arithmetic runs, never the
result beyond round-off (the host and device joint solves agree to 1e-10; the serial and split schedules to the bit on
the CPU): it is passed explicitly, from the command line or the Python API, and never read from a module global.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

#: Execution.schedule values: one stream in order, or the IB work on a second stream beside the far fluid nodes
#: (warpfibre.near), or that choice made per scene (split on a GPU where it was measured to win).
SCHEDULES = ("auto", "serial", "split")
#: Execution.joint_solve values: the fibre joint solve as a Warp kernel inside the captured step, or the NumPy
#: reference on the host (one copy each way per step), or device on a GPU and host on the CPU.
JOINT_SOLVES = ("auto", "device", "host")


class ExecutionError(ValueError):
    """An execution choice that is not allowed: the message names the option, the value and what is allowed."""


@dataclass(frozen=True)
class Execution:
    """How to run a simulation.

    Attributes:
        device: Warp device alias ('cpu', 'cuda:0').
        joint_solve: 'device', 'host' or 'auto' (JOINT_SOLVES).
        schedule: 'serial', 'split' or 'auto' (SCHEDULES). 'auto' splits on a GPU when the bricks near the spheres
            hold at most warpfibre.near.AUTO_MAX_SHARE of the nodes and the joint solve stays on the device.
        capture: replay steps from a CUDA graph (None: on CUDA devices unless the joint solve runs on the host).
    """

    device: str = "cpu"
    joint_solve: str = "auto"
    schedule: str = "auto"
    capture: bool | None = None

    def __post_init__(self):
        for name, allowed in (("joint_solve", JOINT_SOLVES), ("schedule", SCHEDULES)):
            value = getattr(self, name)
            if value not in allowed:
                raise ExecutionError(f"{name.replace('_', '-')} {value!r} is refused: must be one of "
                                     f"{', '.join(allowed)}")

    def on(self, device: str) -> Execution:
        """The same choices on another device."""
        return replace(self, device=device)

    def resolved_joint_solve(self, is_cuda: bool) -> str:
        """'device' or 'host': auto is the device kernel on a GPU and the NumPy reference on the CPU."""
        if self.joint_solve != "auto":
            return self.joint_solve
        return "device" if is_cuda else "host"


def as_execution(execution: Execution | str | None) -> Execution:
    """An Execution from an Execution, a device alias (every other choice automatic) or None (the CPU)."""
    if isinstance(execution, Execution):
        return execution
    return Execution(device=execution or "cpu")
