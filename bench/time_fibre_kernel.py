"""Time the one-block particle kernel alone (6-sphere fibres, 3 sub-steps, projection on), without fluid:
DeviceFibres.advance_step for 1 and 100 fibres of each joint type, captured as a graph on CUDA (bench.time_stage),
so the figure is the kernel's own time.

Usage: python3 bench/time_fibre_kernel.py [device]   (default cpu; e.g. cuda:0)
"""

import sys

import numpy as np

from warpfibre.apps.bench import time_stage
from warpfibre.core.fibre_device import DeviceFibres
from warpfibre.core.fibres import build_fibres
from warpfibre.core.fluid import wp
from warpfibre.setup.layout import straight_chain


def fibre_set(count: int, spheres: int, joint_type: str, device: str):
    """`count` bent chains of `spheres` spheres at random, and random loads, masses and state: (DeviceFibres, the
    arguments of its advance_step)."""
    rng = np.random.default_rng(1)
    chains = [straight_chain(rng.uniform(0, 50, 3), rng.normal(size=3), spheres, 7.2, bend_angle=0.2)
              for _ in range(count)]
    fibres = build_fibres(chains, [joint_type] * count, [100.0] * count, [7.2] * count)
    s = int(fibres.length.sum())

    def vec(values):
        return wp.array(values, dtype=wp.vec3d, device=device)

    args = [vec(rng.normal(0, 1e-2, (s, 3))), vec(rng.normal(0, 1e-1, (s, 3))),
            wp.array(rng.uniform(2000, 3000, s), dtype=wp.float64, device=device),
            wp.array(np.array([np.eye(3) * rng.uniform(3e4, 4e4) for _ in range(s)]), dtype=wp.mat33d, device=device),
            vec(rng.normal(0, 50.0, (s, 3))), vec(np.concatenate([c for c, _ in chains])),
            vec(rng.normal(0, 1e-3, (s, 3))), vec(rng.normal(0, 1e-4, (s, 3))),
            wp.array(np.tile([0.0, 0, 0, 1], (s, 1)), dtype=wp.quatd, device=device)]
    return DeviceFibres(fibres, s, device), args


def main(device: str) -> None:
    for joint_type in ("bending", "flexible", "stiff"):
        for count in (1, 100):
            dev, args = fibre_set(count, 6, joint_type, device)
            ms = time_stage(lambda dev=dev, args=args: dev.advance_step(*args, substeps=3), device, 0.5)
            print(f"{joint_type:9s} {count:4d} fibres x 6 spheres: {ms:8.4f} ms per advance "
                  f"({ms * 1e3 / count:8.2f} us per fibre)", flush=True)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "cpu")
