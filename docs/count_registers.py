"""The register budget of the split step on sm_90, without a GPU: how many blocks of each IB kernel fit on a
multiprocessor beside the far launch's resident blocks, and how many alone.

Builds the kernels of `bench batch`'s four study scenes (one fibre each, forced turbulence, contacts, the device
solve) and of `bench spheres`' six free spheres, split (overlap=True), on the CPU; compiles each kernel's CUDA code
for sm_90 with Warp's NVRTC (wp.compile_aot_module, PTX) at the block size it launches with on a GPU; and reads the
registers, spills and static shared memory from ptxas -v. ptxas is not part of Warp: install the nvidia-cuda-nvcc
wheel (its nvidia/cu13/bin/ptxas is found in site-packages) or set PTXAS. The counts can differ by a few registers
from the driver's (another toolkit version), and the budget counts registers only (also shared memory and the 32
blocks per SM bound a multiprocessor).

Usage: python3 docs/count_registers.py [size]   (default 96: the scenes' kernels do not depend on the size)
"""

import glob
import math
import os
import re
import subprocess
import sys
import tempfile

from warpfibre.runtime import init_warp

wp = init_warp()

import warpfibre.kernels.ibm as ibm  # noqa: E402
import warpfibre.near as near  # noqa: E402
from warpfibre.bench import free_spheres_data, study_batch_scenes  # noqa: E402
from warpfibre.kernels.near import BRICK_NODES  # noqa: E402
from warpfibre.scene import scene_from_dict  # noqa: E402
from warpfibre.simulation import Simulation  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from probe_sm_sharing import built_kernels, kernel_variant  # noqa: E402

REGISTERS_PER_SM = 65536
ALLOCATION = 256  # registers are allocated per warp in units of 256


def find_ptxas() -> str:
    if os.environ.get("PTXAS"):
        return os.environ["PTXAS"]
    for path in sys.path:
        found = glob.glob(os.path.join(path, "nvidia", "cu*", "bin", "ptxas"))
        if found:
            return found[0]
    sys.exit("ptxas not found: pip install nvidia-cuda-nvcc, or set PTXAS")


def launch_block(name: str, variant: dict) -> int:
    """The block size a kernel launches with on a GPU (the launches in warpfibre and kernels)."""
    if "stream_collide" in name:
        return {"far": near.FAR_BLOCK_THREADS, "near": BRICK_NODES}.get(variant.get("region"), 256)
    if any(k in name for k in ("marker_iteration", "marker_correction", "update_and_correct")):
        return 32  # kernels.ibm.stencil_lanes for the Roma kernel
    if "sphere_sums" in name:
        return ibm.SUM_LANES
    if "particle_block" in name:
        return 32  # fibre_device: 32 threads per 32 spheres (the batch's 24)
    if "contact_forces" in name:
        return 32
    return 256


_PTXAS_LOGS: dict = {}


def compiled(kernel, block: int, ptxas: str, workdir: str) -> tuple[int, int, int]:
    """(registers, spill store bytes, static shared bytes) of the kernel's forward entry compiled for sm_90 (its
    module compiled once per block size)."""
    key = (id(kernel.module), block)
    if key not in _PTXAS_LOGS:
        kernel.module.options["block_dim"] = block
        out = os.path.join(workdir, f"{len(_PTXAS_LOGS)}_{block}")
        ptx = [str(p) for p in wp.compile_aot_module(kernel.module, arch=90, module_dir=out, use_ptx=True)][0]
        _PTXAS_LOGS[key] = subprocess.run([ptxas, "-v", "--gpu-name", "sm_90", ptx, "-o", os.devnull],
                                          capture_output=True, text=True).stderr
    for entry in re.split(r"ptxas info\s+: Compiling entry function", _PTXAS_LOGS[key])[1:]:
        name = entry.split("'")[1] if "'" in entry else ""
        if not (name.startswith(kernel.key + "_") and name.endswith("_cuda_kernel_forward")):
            continue
        registers = int(re.search(r"Used (\d+) registers", entry).group(1))
        spill = int(re.search(r"(\d+) bytes spill stores", entry).group(1))
        shared = re.search(r"(\d+) bytes smem", entry)
        return registers, spill, int(shared.group(1)) if shared else 0
    raise RuntimeError(f"no forward entry in ptxas' output for {kernel.key}")


def per_block(registers: int, block: int) -> int:
    """Registers a block holds: per warp, rounded up to the allocation unit."""
    return math.ceil(block / 32) * math.ceil(registers * 32 / ALLOCATION) * ALLOCATION


def main() -> None:
    size = int(sys.argv[1]) if len(sys.argv) > 1 else 96
    ptxas = find_ptxas()
    batch = Simulation(study_batch_scenes(size, 6.0, [0.0, 1.78, 14.2, 56.8], solver="device"), "cpu",
                       overlap=True)
    spheres = Simulation(scene_from_dict(free_spheres_data(size), "probe"), "cpu", overlap=True)
    for sim in (batch, spheres):
        sim.advance(sim.graph_steps + 1)  # builds every kernel a step uses (the forcing update's variant too)
    rows = []
    with tempfile.TemporaryDirectory() as workdir:
        for kernel in built_kernels():
            variant = kernel_variant(kernel)
            block = launch_block(kernel.key, variant)
            rows.append((kernel.key.split("__locals__")[-1], variant, block, *compiled(kernel, block, ptxas, workdir)))
    far = [r for r in rows if r[1].get("region") == "far"]
    print(f"ptxas {ptxas}; sm_90: {REGISTERS_PER_SM} registers per SM")
    for name, variant, block, registers, spill, shared in sorted(rows, key=lambda r: r[0]):
        tag = ",".join(f"{k}={v}" for k, v in variant.items())
        print(f"  {name[:40]:40s} {tag:55s} block {block:4d}: {registers:4d} registers, spill {spill:4d} B, "
              f"shared {shared:5d} B, {per_block(registers, block):6d} registers per block")
    resident = near.FAR_BLOCKS_PER_SM
    for _, variant, block, registers, _, _ in far:
        held = resident * per_block(registers, block)
        left = REGISTERS_PER_SM - held
        print(f"far launch {variant}: {resident} x {block} threads x {registers} registers hold {held} of "
              f"{REGISTERS_PER_SM}; {left} left. Blocks that fit beside it (alone):")
        for name, v, b, r, _, _ in sorted(rows, key=lambda r: r[0]):
            if v.get("region") or name.startswith(("stream_collide", "equilibrium", "moments", "statistics")):
                continue
            need = per_block(r, b)
            alone = min(32, REGISTERS_PER_SM // need)
            print(f"    {name[:40]:40s} {v.get('first_iteration', ''):>5} {left // need:3d} ({alone})")


if __name__ == "__main__":
    main()
