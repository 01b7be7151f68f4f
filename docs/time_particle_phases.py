"""Where a sub-step of the one-block particle kernel spends its time: a cycle stamp at every barrier.

Before any kernel is built, kernels.particle_block.block_sync is replaced by a barrier after which thread 0 stores
clock64() into a device buffer (its address compiled into the snippet), so one launch leaves a stamp per phase:
the loads, the inverse masses, then per sub-step the prediction and, per solve (velocity level, projection), the
joint blocks, the Thomas elimination and the impulses and move (kernels.particle_block's module docstring). Without
fluid: DeviceFibres.advance_step of 1 and 4 fibres of six spheres, 3 sub-steps, as docs/time_fibre_kernel.py.

Usage (a GPU): python3 docs/time_particle_phases.py [block|staged]. Prints the cycles between consecutive barriers;
divide by the SM clock (nvidia-smi --query-gpu=clocks.sm) for time. On the CPU there are no stamps.
"""

import os
import sys

import numpy as np

from warpfibre.runtime import init_warp

wp = init_warp()

DEVICE = os.environ.get("PROBE_DEVICE", "cuda:0")
CAPACITY = 4096
stamps = wp.zeros(CAPACITY + 1, dtype=wp.uint64, device=DEVICE)  # [count, stamp 0, stamp 1, ...]

import warpfibre.kernels.particle_block as kpb  # noqa: E402


@wp.func_native(f"""
#if defined(__CUDA_ARCH__)
    __syncthreads();
    if (threadIdx.x == 0) {{
        unsigned long long* stamps = (unsigned long long*){stamps.ptr}ull;
        unsigned long long i = stamps[0];
        stamps[0] = i + 1;
        if (i < {CAPACITY}) stamps[1 + i] = clock64();
    }}
    __syncthreads();
#endif
""")
def stamped_block_sync():
    """kernels.particle_block.block_sync with a cycle stamp by thread 0 after it."""
    ...


kpb.block_sync = stamped_block_sync  # (the kernels below are built after this)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import time_fibre_kernel  # noqa: E402


def main() -> None:
    kind = sys.argv[1] if len(sys.argv) > 1 else "block"
    for joints in ("bending", "stiff"):
        for count in (1, 4):
            dev, args = time_fibre_kernel.setup(count, 6, joints, DEVICE, staged=kind == "staged")
            for _ in range(3):  # (the first compiles; the last is read)
                stamps.zero_()
                dev.advance_step(*args, substeps=3)
                wp.synchronize_device(DEVICE)
            values = stamps.numpy()
            n = int(values[0])
            if n == 0:
                print(f"{joints} {kind} {count} fibre(s): no stamps (not a CUDA device)")
                continue
            at = values[1 : 1 + min(n, CAPACITY)].astype(np.int64)
            print(f"{joints} {kind} {count} fibre(s): {n} barriers, {at[-1] - at[0]} cycles first to last; per phase: "
                  + " ".join(str(int(v)) for v in np.diff(at)), flush=True)


if __name__ == "__main__":
    main()
