"""Thread blocks of the cooperative launches (tile reductions, barriers, lanes striding over items).

On a GPU such a launch takes its designed width (a warp per marker stencil, a block per brick, a block for the
particle step). Warp's CPU blocks are one thread wide, so on the CPU the same kernels run with one lane and the
lane-striding and reduction code meets only its trivial case. Warp's experimental CPU blocks
(wp.config.enable_cpu_blocks, Warp >= 1.18) run a block's threads as cooperative fibers; with them on, the CPU takes
the GPU's widths too, so the tests can check that code on the CPU (tests/test_gpu_lanes_on_cpu.py).

The widths are taken when a simulation's parts are built (the marker and sums launches, the near launch, the
particle block) and Warp reads the option at every launch: set it before building and leave it until done, since
a launch of (M, 32) items in blocks of 1 would run every lane's share as a block of its own.
"""

import warp as wp


def cpu_runs_gpu_blocks() -> bool:
    """Whether CPU launches run multi-thread blocks (wp.config.enable_cpu_blocks)."""
    return bool(getattr(wp.config, "enable_cpu_blocks", False))


def block_lanes(device, gpu_lanes: int) -> int:
    """Threads per block of a cooperative launch on `device`: gpu_lanes on a GPU, 1 on the CPU unless its
    experimental blocks are on (cpu_runs_gpu_blocks), then gpu_lanes there too."""
    if wp.get_device(device).is_cpu and not cpu_runs_gpu_blocks():
        return 1
    return int(gpu_lanes)
