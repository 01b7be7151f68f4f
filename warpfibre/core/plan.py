"""One lattice step as a plan: its stages in the order of METHOD.md §3.3, what each reads and writes, and the two
schedules that run them.

    stage                         reads                            writes
    immersed boundary             populations, spheres             force field, sphere sums
    particle sub-steps            sphere sums, spheres, pairs      spheres, joint forces, pairs (rebuild steps)
    marker correction             spheres                          force field
    (free spheres: update and correction in one stage)
    collide-stream                populations, force field         populations (the other buffer)

The schedules:
    serial   every stage in order on the current stream.
    split    (warpfibre.core.near.NearRegion) the stages before the fluid on a second stream, then the listing of the
             next step's near bricks; beside them on the main stream the fluid's far part (every node outside this
             step's bricks, where the force field is zero: it reads no force field); then the near part, after the
             second stream. The far part reads only the populations, which no stage before the fluid writes: StepPlan
             checks that from the stages' reads and writes when it builds the split.

A stage records the launches of lattice step `step` and nothing else: everything that depends on the step (the
buffer parity, the forcing update every turbulence.update_every steps, the pair-list rebuild every rebuild_every
steps) follows from `step`, so recording a step changes no counter, and a captured graph of `period` steps replays at
any step that is a multiple of it (warpfibre.core.simulation.Simulation.advance).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from .fluid import Fluid, wp
from .near import FAR_BLOCK_THREADS, NearRegion


@dataclass(frozen=True)
class Stage:
    """A stage of the step: `run(step)` records its launches for lattice step `step` (graph-capturable: no host
    sync, no allocation); reads and writes name the state it touches (the table in the module docstring)."""

    name: str
    run: Callable[[int], None]
    reads: frozenset[str]
    writes: frozenset[str]


def stage(name: str, run: Callable[[int], None], reads: tuple[str, ...], writes: tuple[str, ...]) -> Stage:
    return Stage(name, run, frozenset(reads), frozenset(writes))


#: What the fluid's far part reads (the nodes away from the spheres: no force field there).
FAR_PART_READS = frozenset({"populations"})


class StepPlan:
    """The stages before the fluid (the coupling that makes this step's force field) and the fluid stage, built once
    per Simulation, and the schedule that runs them.

    Args:
        stages: the stages before the fluid, in order.
        fluid: the Fluid (its step is the last stage: collide-stream with the total Guo force).
        near: the split schedule's NearRegion, or None for the serial schedule.
        period: steps after which the launches of a step repeat (a multiple of 2, for the two population buffers).
    """

    def __init__(self, stages: list[Stage], fluid: Fluid, near: NearRegion | None, period: int):
        self.stages, self.fluid, self.near, self.period = tuple(stages), fluid, near, int(period)
        if self.period % 2:
            raise ValueError(f"a step plan's period must be even (the two population buffers): {period}")
        if near is not None:
            clash = [s.name for s in self.stages if s.writes & FAR_PART_READS]
            if clash:
                raise ValueError(f"the split schedule runs the fluid's far part beside the stages before it, but "
                                 f"{', '.join(clash)} write{'s' if len(clash) == 1 else ''} what it reads")
        self.fluid_stage = stage("collide-stream with the total Guo force", self._fluid, ("populations", "force field"),
                                 ("populations",))

    @property
    def schedule(self) -> str:
        return "serial" if self.near is None else "split"

    def record(self, step: int) -> None:
        """Record lattice step `step`: every stage, in the plan's schedule."""
        if self.near is None:
            for s in self.stages:
                s.run(step)
            self.fluid_stage.run(step)
        else:
            self._split(step)

    def _fluid(self, step: int) -> None:
        self.fluid.step(step)

    def _split(self, step: int) -> None:
        """The split schedule (module docstring): this step reads the brick list its predecessor made, and lists the
        next step's bricks into the other one (the two lists alternate with the buffer parity)."""
        near, fluid = self.near, self.fluid
        current, following = near.sets[fluid.phase], near.sets[1 - fluid.phase]
        if near.stream is None:  # the CPU: one stream, in order
            for s in self.stages:
                s.run(step)
            near.mark(following)
            fluid.step(step, near=current, capacity=near.capacity)
            return
        main = wp.get_stream(fluid.device)
        with wp.ScopedStream(near.stream, sync_enter=True):  # the second stream waits for the last step's launches
            for s in self.stages:
                s.run(step)
            near.mark(following)  # reads the moved spheres, writes the other list
        fluid.step(step, near=current, capacity=near.capacity, join=lambda: main.wait_stream(near.stream),
                   far_blocks=near.far_blocks, far_block_dim=FAR_BLOCK_THREADS)

    def describe(self) -> list[str]:
        """One line per stage, in order, with what it reads and writes (warpfibre info, tests)."""
        lines = [f"{s.name}: reads {', '.join(sorted(s.reads))}; writes {', '.join(sorted(s.writes))}"
                 for s in (*self.stages, self.fluid_stage)]
        return [f"{self.schedule} schedule, a cycle of {self.period} steps", *lines]


def plan_period(update_every: int, rebuild_every: int) -> int:
    """Steps after which every step-dependent choice repeats: the buffer swap (2), the forcing update and the
    pair-list rebuild intervals."""
    return math.lcm(2, int(update_every), int(rebuild_every))
