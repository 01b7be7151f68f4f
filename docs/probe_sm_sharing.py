"""How the split step's far launch and the IB chain beside it divide a multiprocessor (warpfibre.near).

Beside the far launch the latency-bound IB chain and particle block stretch three to seven times
(docs/PERFORMANCE.md). Two causes would do that: the memory system's queues (every dependent load waits longer), or
the multiprocessor's resources. The far launch keeps FAR_BLOCKS_PER_SM blocks of FAR_BLOCK_THREADS threads resident
for the whole launch (a grid-stride loop); if they hold most of the 64 K registers, or a shared-memory carveout the IB
kernels cannot use, the IB blocks run a few at a time and the particle block may not start before the far launch
ends. This script tells them apart on a GPU:

    python3 docs/probe_sm_sharing.py regs              registers, local and shared memory, and blocks per SM alone, of
                                                       every kernel the two scenes load
    python3 docs/probe_sm_sharing.py maxreg N [K [M]]  captured step times with the far kernel capped at N registers
                                                       per thread (kernels.lbm.FAR_MAX_REGISTERS; 0: no cap), K far
                                                       blocks per SM (warpfibre.near.FAR_BLOCKS_PER_SM) and the
                                                       marker-block kernels capped at M (kernels.ibm.IB_MAX_REGISTERS)
    python3 docs/probe_sm_sharing.py priority          captured step times with the far launch capped (6 blocks per
                                                       SM) or uncapped, and the IB stream at the default or the high
                                                       priority (near.IB_STREAM_PRIORITY; the graphs instantiated with
                                                       the per-node priorities, warpfibre.graphs)
    python3 docs/probe_sm_sharing.py carve [staged]    captured step times with shared-memory carveout preferences
                                                       (none, the far kernel 100 %, every kernel 100 %, every kernel
                                                       0 %; the batch with fibres.kernel = staged with "staged")

The scenes: `bench batch`'s four study scenes (128^3, one fibre each, forced turbulence, contacts) and `bench
spheres`' six free spheres (128^3). PROBE_DEVICE=cpu PROBE_SIZE=96 runs the logic on the CPU (the driver calls do
nothing there), as a check of the script. The CUDA driver API comes in through ctypes (libcuda): Warp exposes the
registers (wp.get_cuda_kernel_properties) but not the shared memory, the occupancy or the carveout.
"""

import ctypes
import gc
import inspect
import os
import sys
import time

from warpfibre.bench import free_spheres_data, study_batch_scenes
from warpfibre.runtime import init_warp
from warpfibre.scene import scene_from_dict
from warpfibre.simulation import Simulation

wp = init_warp()

DEVICE = os.environ.get("PROBE_DEVICE", "cuda:0")
SIZE = int(os.environ.get("PROBE_SIZE", "128"))
# CUfunction_attribute values (cuda.h)
SHARED_SIZE_BYTES, LOCAL_SIZE_BYTES, NUM_REGS, PREFERRED_SHARED_MEMORY_CARVEOUT = 1, 3, 4, 9


class _NoDriver:
    """The driver on the CPU dry run: every call returns 0 and changes nothing."""

    def __getattr__(self, name):
        def call(*args):
            return 0

        return call


def driver():
    if DEVICE == "cpu":
        return _NoDriver()
    cuda = ctypes.CDLL("libcuda.so.1")
    cuda.cuFuncGetAttribute.argtypes = [ctypes.POINTER(ctypes.c_int), ctypes.c_int, ctypes.c_void_p]
    cuda.cuFuncSetAttribute.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_int]
    cuda.cuOccupancyMaxActiveBlocksPerMultiprocessor.argtypes = [ctypes.POINTER(ctypes.c_int), ctypes.c_void_p,
                                                                 ctypes.c_int, ctypes.c_size_t]
    return cuda


CUDA = None  # the driver, loaded by main() (docs/count_registers.py imports this module without one)


def attribute(handle, which: int) -> int:
    value = ctypes.c_int(0)
    CUDA.cuFuncGetAttribute(ctypes.byref(value), which, handle)
    return value.value


def built_kernels() -> list:
    """Every Warp kernel of this process whose module has been loaded on some device (a scan of the live objects)."""
    found, seen = [], set()
    for kernel in gc.get_objects():
        if isinstance(kernel, wp.Kernel) and id(kernel) not in seen and kernel.module.execs:
            seen.add(id(kernel))
            found.append(kernel)
    return found


def kernel_variant(kernel) -> dict:
    """The factory's choices that tell the variants of one kernel name apart (its closure's region, staged, ...)."""
    try:
        free = inspect.getclosurevars(kernel.func).nonlocals
    except (TypeError, ValueError):
        return {}
    keys = ("region", "linear_forcing", "reduce_sums", "first_iteration", "fused_sums", "staged", "contacts", "coupled")
    return {k: free[k] for k in keys if k in free}


def loaded_kernels() -> list[tuple[str, int, int, int]]:
    """(name with the factory's variant, block size, CUfunction handle, dynamic shared bytes) of every kernel loaded
    on DEVICE. Uses Warp's module internals (ModuleExec): a probe, not the package."""
    context = wp.get_device(DEVICE).context
    found = []
    for kernel in built_kernels():
        for (ctx, block), module_exec in list(kernel.module.execs.items()):
            if ctx != context or module_exec is None:
                continue
            try:
                handle = module_exec._get_forward_cuda_kernel(kernel)
                dynamic = module_exec.get_kernel_hooks(kernel).forward_smem_bytes
            except Exception:  # noqa: BLE001 (a kernel of another device's module)
                continue
            if handle:
                variant = ",".join(f"{k}={v}" for k, v in kernel_variant(kernel).items())
                found.append((f"{kernel.key} {variant}".strip(), block, handle, dynamic))
    return found


def batch_of_four(kernel: str = "auto") -> Simulation:
    return Simulation(study_batch_scenes(SIZE, 6.0, [0.0, 1.78, 14.2, 56.8], kernel=kernel), DEVICE)


def six_spheres() -> Simulation:
    return Simulation(scene_from_dict(free_spheres_data(SIZE), "probe"), DEVICE)


def step_ms(sim: Simulation) -> float:
    """The best of three captured runs (recaptured first: a graph keeps the function attributes of its capture)."""
    steps = 400 if DEVICE != "cpu" else 2
    sim._graphs.clear()
    sim.advance(2 * sim.graph_steps)
    wp.synchronize_device(DEVICE)
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        sim.advance(steps)
        wp.synchronize_device(DEVICE)
        best = min(best, (time.perf_counter() - start) / steps)
    return best * 1e3


def main() -> None:
    global CUDA
    CUDA = driver()
    mode = sys.argv[1] if len(sys.argv) > 1 else "regs"
    if mode == "maxreg":
        import warpfibre.kernels.ibm as ibm
        import warpfibre.kernels.lbm as lbm
        import warpfibre.near as near

        lbm.FAR_MAX_REGISTERS = int(sys.argv[2]) or None  # before any kernel is built
        if len(sys.argv) > 3:
            near.FAR_BLOCKS_PER_SM = int(sys.argv[3])
        if len(sys.argv) > 4:
            ibm.IB_MAX_REGISTERS = int(sys.argv[4]) or None
    with wp.ScopedDevice(DEVICE):
        sims = {"batch of 4": batch_of_four(sys.argv[2] if mode == "carve" and len(sys.argv) > 2 else "auto"),
                "6 spheres": six_spheres()}
        for sim in sims.values():
            sim.advance(2 * sim.graph_steps)
        wp.synchronize_device(DEVICE)
        device = wp.get_device(DEVICE)
        split = ", ".join(f"{k} {s.near is not None}" for k, s in sims.items())
        print(f"{device.name}, {device.sm_count} SMs; split: {split}")
        kernels = loaded_kernels()
        if mode == "regs":
            for name, block, handle, dynamic in sorted(kernels, key=lambda row: row[:2]):
                alone = ctypes.c_int(0)
                CUDA.cuOccupancyMaxActiveBlocksPerMultiprocessor(ctypes.byref(alone), handle, block, dynamic)
                print(f"{name[-90:]:90s} block {block:4d}: {attribute(handle, NUM_REGS):4d} registers, local "
                      f"{attribute(handle, LOCAL_SIZE_BYTES):5d} B, shared {attribute(handle, SHARED_SIZE_BYTES):6d} "
                      f"+ {dynamic} B; {alone.value} blocks per SM alone")
        elif mode == "maxreg":
            import warpfibre.kernels.ibm as ibm
            import warpfibre.near as near

            used = sorted({attribute(h, NUM_REGS) for name, _, h, _ in kernels if "region=far" in name})
            marker = sorted({attribute(h, NUM_REGS) for name, _, h, _ in kernels if "marker_iteration" in name})
            times = {k: step_ms(s) for k, s in sims.items()}
            print(f"far kernel capped at {sys.argv[2]} registers ({used} used), {near.FAR_BLOCKS_PER_SM} x "
                  f"{near.FAR_BLOCK_THREADS} per SM, marker kernels capped at {ibm.IB_MAX_REGISTERS} ({marker} used): "
                  + ", ".join(f"{k} {t:.4f} ms" for k, t in times.items()), flush=True)
        elif mode == "priority":
            import warpfibre.near as near

            # (the default shape last again: a control for drift between the first row and the others)
            for far_per_sm, priority in ((near.FAR_BLOCKS_PER_SM, 0), (0, 0), (0, -1), (near.FAR_BLOCKS_PER_SM, -1),
                                         (16, -1), (near.FAR_BLOCKS_PER_SM, 0)):
                for sim in sims.values():
                    if sim.near is not None:
                        sim.near.far_blocks = far_per_sm * device.sm_count if device.is_cuda else 0
                        sim.near.stream = wp.Stream(device, priority=priority) if device.is_cuda else None
                times = {k: step_ms(s) for k, s in sims.items()}
                shape = f"{far_per_sm} x {near.FAR_BLOCK_THREADS} per SM" if far_per_sm else "uncapped"
                print(f"far launch {shape:16s}, IB stream priority {priority:2d}: "
                      + ", ".join(f"{k} {t:.4f} ms" for k, t in times.items()), flush=True)
        else:
            far = [h for name, _, h, _ in kernels if "region=far" in name]
            every = [h for _, _, h, _ in kernels]
            for label, todo in (("no preference", []), ("far kernel 100 %", [(h, 100) for h in far]),
                                ("every kernel 100 %", [(h, 100) for h in every]),
                                ("every kernel 0 %", [(h, 0) for h in every]),
                                ("no preference again", [(h, -1) for h in every])):
                for handle, percent in todo:
                    CUDA.cuFuncSetAttribute(handle, PREFERRED_SHARED_MEMORY_CARVEOUT, percent)
                times = {k: step_ms(s) for k, s in sims.items()}
                print(f"carveout {label:20s}: " + ", ".join(f"{k} {t:.4f} ms" for k, t in times.items()), flush=True)


if __name__ == "__main__":
    main()
