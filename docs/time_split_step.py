"""The split step's far-launch shape (warpfibre.near): the step time of the `bench spheres` scene (128^3, 6 free
spheres of a = 6) split, for far launches of B-thread blocks capped at K blocks per SM, against the serial step.

The far launch is bandwidth-bound and the IB chain beside it latency-bound: too few far blocks and the far launch
loses bandwidth, too many and the IB kernels find no free slots (or queue behind the far grid). The default shape
(near.FAR_BLOCK_THREADS x near.FAR_BLOCKS_PER_SM) came from this script.

Usage: python3 docs/time_split_step.py [device] [size] [fibres] (default cuda:0, 128; "fibres": one fibre of six
spheres instead of the free spheres).
"""

import sys

import warpfibre.near as near
from warpfibre.bench import best_step_time, free_spheres_data
from warpfibre.runtime import init_warp
from warpfibre.scene import scene_from_dict
from warpfibre.simulation import Simulation

wp = init_warp()

SHAPES = ((256, 2), (256, 3), (128, 4), (128, 5), (128, 6), (128, 8), (64, 10), (64, 12), (256, 0))


def main() -> None:
    device = sys.argv[1] if len(sys.argv) > 1 else "cuda:0"
    size = int(sys.argv[2]) if len(sys.argv) > 2 else 128
    data = free_spheres_data(size)
    if "fibres" in sys.argv:
        data["spheres"] = {"radius": 6.0, "velocity": [0.005, 0.0, 0.0]}
        data["fibres"] = {"count": 1, "spheres": 6, "joints": "bending", "bending_stiffness": 100.0,
                          "positions": [[size / 2 - 0.5] * 3], "directions": [[1.0, 0.0, 0.0]], "solver": "device"}
    sms = wp.get_device(device).sm_count
    serial = best_step_time(Simulation(scene_from_dict(data, "split"), device, overlap=False), device, 1000)
    print(f"{device} ({wp.get_device(device).name}), {size}^3: serial step {serial * 1e3:.4f} ms")
    for threads, per_sm in SHAPES:
        sim = Simulation(scene_from_dict(data, "split"), device, overlap=True)
        sim.near.far_blocks = per_sm * sms
        near.FAR_BLOCK_THREADS = threads  # read at each step
        t = best_step_time(sim, device, 1000)
        cap = f"{per_sm} per SM" if per_sm else "uncapped"
        print(f"  far launch {threads:>3} threads x {cap:<10}: step {t * 1e3:.4f} ms ({100 * (t / serial - 1):+.1f} %)")
        del sim


if __name__ == "__main__":
    main()
