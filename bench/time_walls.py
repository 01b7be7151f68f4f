"""Seconds per fused stream-collide step of a lattice with walls on none, one, two or three axes, against the copy
bandwidth of the same card, at 256^3 (or the size given): what walls cost, and (with an earlier wheel first on
PYTHONPATH) whether a change to the wall code moved a scene's speed. Uses only the API both sides have (a scene,
derive, Fluid, warpfibre.apps.bench.time_fluid_steps); walls the older package cannot build are skipped.

    python3 bench/time_walls.py cuda:0 [size]
"""

import sys

from warpfibre.apps.bench import copy_bandwidth, time_fluid_steps
from warpfibre.core.fluid import Fluid
from warpfibre.setup.derive import derive
from warpfibre.setup.scene import SceneError, scene_from_dict


def main() -> None:
    device = sys.argv[1] if len(sys.argv) > 1 else "cuda:0"
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 256
    bandwidth = copy_bandwidth(device, 2 << 30)
    print(f"copy bandwidth {bandwidth / 1e9:.0f} GB/s; {n}^3, TRT, captured")
    for walls in ("none", "z", "xz", "xyz"):
        data = {"domain": {"shape": [n, n, n], "walls": walls}, "fluid": {"tau": 0.8}}
        if walls == "z":
            data["walls"] = {"upper_velocity": [0.01, 0.0, 0.0]}
        try:
            fluid_parameters = derive(scene_from_dict(data)).fluid
        except SceneError as error:
            print(f"walls {walls:4s}  not in this package ({str(error)[:60]}...)")
            continue
        fluid = Fluid(fluid_parameters, (n, n, n), device)
        seconds, _ = time_fluid_steps(fluid, device, 1.0, captured=True)
        roofline = 152.0 * n ** 3 / bandwidth  # 19 float32 read and written per node
        print(f"walls {walls:4s}  {seconds * 1e3:.4f} ms/step  {n ** 3 / seconds / 1e6:.0f} MLUPS  "
              f"{100 * roofline / seconds:.1f} % of the copy roofline")


if __name__ == "__main__":
    main()
