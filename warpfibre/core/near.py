"""The near region of the split schedule (warpfibre.core.plan): the bricks of nodes near the spheres (kernels.near).

A step of a scene with spheres is, in order (METHOD.md §3.3): the IB coupling (multi-direct forcing, loads, the
particle update and the implicit marker correction), then the fused stream-collide that reads the IB force. Only the
nodes near the spheres depend on this step's IB work: the force is zero elsewhere, and the next step's IB kernels read
populations that this step's fluid launches (both of them) wrote. So the split schedule splits the fluid step:

    IB stream:    [wait: last step done] the stages before the fluid -> list the bricks of the next step (other parity)
    main stream:  far part (nodes outside this step's bricks)  [wait: IB stream]  near part (the bricks)

The far part, almost the whole domain, runs while the latency-bound IB kernels run beside it; the step costs the far
launch, the near launch and what of the IB chain does not fit under the far launch. Each step reads the list its
predecessor made (two NearSets, chosen by the fluid's buffer phase, so that a captured graph keyed by that phase
always finds its own); a list made outside a step (stale: at the start, after a checkpoint load or a write of the
sphere state) is made before the next step. On the CPU the same split runs in order on one stream: the tests compare
it with the single launch.

The far launch is capped at far_blocks CUDA blocks (a grid-stride loop): with all its blocks resident at once, the
IB kernels that become ready during it find free slots instead of queueing behind the rest of its grid (measured
on an H100, docs/PERFORMANCE.md).
"""

from __future__ import annotations

import numpy as np

from ..runtime import init_warp

wp = init_warp()

from ..kernels.near import BRICK_X, BRICK_Y, BRICK_Z, NearSet, begin_near_set, mark_near_bricks  # noqa: E402

#: the far launch's shape: blocks of FAR_BLOCK_THREADS threads, FAR_BLOCKS_PER_SM per streaming multiprocessor
#: (measured on an H100, docs/PERFORMANCE.md: 768 threads per SM leave the IB kernels room and the far launch most of
#: the bandwidth; 256 x 2 or the uncapped grid made the split step slower than the serial one, 128 x 6 faster)
FAR_BLOCK_THREADS = 128
FAR_BLOCKS_PER_SM = 6
#: Execution.schedule = "auto" splits the step only if the longest brick list holds at most this share of the nodes
AUTO_MAX_SHARE = 0.5


def most_bricks_met(width: int, brick: int, nodes: int) -> int:
    """The most bricks of `brick` nodes that a periodic run of `width` nodes meets on an axis of `nodes` nodes:
    (width - 1) // brick + 2 for a run that does not wrap, one more where it wraps past a partial last brick, and
    never more than the axis holds (tests/test_near_region.py checks it against every start)."""
    return min(-(-nodes // brick), (width - 1) // brick + 3)


class NearRegion:
    """Two NearSets over the fluid's bricks, the IB stream, and the split step.

    Args:
        fluid: warpfibre.fluid.Fluid (with a force field).
        spheres: warpfibre.spheres.SphereSystem whose boxes make the near bricks.
        far_blocks: cap of the far launch's CUDA blocks (None: FAR_BLOCKS_PER_SM per multiprocessor; 0: none).
    """

    def __init__(self, fluid, spheres, far_blocks: int | None = None):
        self.fluid, self.spheres, self.device = fluid, spheres, fluid.device
        nx, ny, nz = fluid.shape
        bricks = tuple(-(-n // b) for n, b in zip((nx, ny, nz), (BRICK_X, BRICK_Y, BRICK_Z), strict=True))
        total = fluid.batch * int(np.prod(bricks))
        # the sphere boxes (kernels.ibm.box_half_width) plus a node of slack on every side: the box holds the marker
        # stencils only just (a float32 marker against the float64 centre's floor), and a node the list missed would
        # lose its IB force, where the serial step would only sum it less exactly
        self.half_width, self.width = spheres.half_width + 1, spheres.width + 2
        per_box = np.prod([most_bricks_met(self.width, b, n)
                           for n, b in zip(fluid.shape, (BRICK_X, BRICK_Y, BRICK_Z), strict=True)])
        #: the longest list: every brick of every box, or every brick of the batch
        self.capacity = int(min(total, spheres.count * per_box))
        #: the share of the batch's nodes the longest list can hold
        self.capacity_share = self.capacity / total
        self.sets = []
        for _ in range(2):
            near = NearSet()
            # -1: no generation (a list never made lists nothing and marks nothing near)
            near.flags = wp.full(total, -1, dtype=wp.int32, device=self.device)
            near.generation = wp.zeros(1, dtype=wp.int32, device=self.device)
            near.bricks = wp.zeros(self.capacity, dtype=wp.int32, device=self.device)
            near.count = wp.zeros(1, dtype=wp.int32, device=self.device)
            near.nbx, near.nby, near.nbz = bricks
            self.sets.append(near)
        dev = wp.get_device(self.device)
        self.stream = wp.Stream(dev) if dev.is_cuda else None
        if far_blocks is None:
            far_blocks = FAR_BLOCKS_PER_SM * dev.sm_count if dev.is_cuda else 0
        self.far_blocks = int(far_blocks)
        #: the current phase's list was not made by the last step (made before the next one)
        self.stale = True

    def mark(self, near: NearSet) -> None:
        """List the bricks of every sphere box at the spheres' current positions into `near` (two launches)."""
        sp = self.spheres
        wp.launch(begin_near_set, dim=1, device=self.device, inputs=[near])
        wp.launch(mark_near_bricks, dim=(sp.count, self.width, self.width, self.width), device=self.device,
                  inputs=[sp.position, sp.sphere_scene, self.half_width, *self.fluid.shape, near])

    def refresh(self) -> None:
        """Make the current phase's list now if it is stale (eagerly, before steps or a graph replay: a replayed
        graph's steps read the list the step before them made)."""
        if self.stale:
            self.mark(self.sets[self.fluid.phase])
            self.stale = False

    def near_count(self) -> int:
        """Bricks in the current phase's list (a host copy; for reports and tests)."""
        return int(self.sets[self.fluid.phase].count.numpy()[0])

    def listed(self, near: NearSet) -> np.ndarray:
        """(B * nbx * nby * nbz,) bool: the bricks `near` lists now (host copies; for tests)."""
        return near.flags.numpy() == near.generation.numpy()[0]

    def near_nodes_share(self) -> float:
        """The share of the batch's nodes in the current list's bricks (a host copy)."""
        nodes = self.near_count() * BRICK_X * BRICK_Y * BRICK_Z
        return nodes / self.fluid.node_count

