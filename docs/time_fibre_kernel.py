"""Time the fibre kernels alone (6-sphere fibres, 3 sub-steps, projection on), without fluid: the one-block
particle kernel (DeviceFibres.advance_step, the default up to fibre_device.BLOCK_SPHERES spheres) with its sub-steps
in its on-chip pool ("staged", where the set fits) and in global memory ("one-block"), and the
thread-per-fibre kernel (DeviceFibres.advance).

Usage: python3 docs/time_fibre_kernel.py [device]   (default cpu; e.g. cuda:0)

One recorded launch replayed (no Python argument packing); on CUDA 100 launches captured in a graph and the
graph replayed, so the figure is the kernel's own time. Prints ms per advance and us per fibre for 1 and 100
fibres of each joint type and kernel.
"""

import sys
import time

import numpy as np

from warpfibre.runtime import init_warp

wp = init_warp()

import warpfibre.fibre_device as fd  # noqa: E402
from warpfibre.fibres import build_fibres, straight_chain  # noqa: E402

_launch = wp.launch
_recorded = []


def _recording_launch(*args, **kwargs):
    cmd = _launch(*args, record_cmd=True, **kwargs)
    _recorded.append(cmd)
    cmd.launch()


fd.wp.launch = _recording_launch


def setup(count: int, spheres: int, joint_type: str, device: str, staged: bool | None = None):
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
    return fd.DeviceFibres(fibres, s, device, staged=staged), args


def main(device: str) -> None:
    cuda = wp.get_device(device).is_cuda
    for joint_type, count, kernel in [(t, c, k) for t in ("bending", "flexible", "stiff") for c in (1, 100)
                                      for k in ("staged", "one-block", "per-fibre")]:
        dev, args = setup(count, 6, joint_type, device, staged=kernel == "staged")
        if kernel == "staged" and not dev.fits_pool(False):
            continue  # (the set does not fit the pool)
        _recorded.clear()
        (dev.advance if kernel == "per-fibre" else dev.advance_step)(*args, substeps=3)
        cmd = _recorded[0]
        wp.synchronize_device(device)
        per_replay, replays = 1, (2000 if count == 1 else 100)
        run = cmd.launch
        if cuda:
            per_replay, replays = 100, 20
            with wp.ScopedCapture(device=device) as capture:
                for _ in range(per_replay):
                    cmd.launch()
            graph = capture.graph

            def run():
                wp.capture_launch(graph)

            run()
        wp.synchronize_device(device)
        best = float("inf")
        for _ in range(3):
            t0 = time.perf_counter()
            for _ in range(replays):
                run()
            wp.synchronize_device(device)
            best = min(best, (time.perf_counter() - t0) / (replays * per_replay))
        print(f"{joint_type:9s} {kernel:9s} {count:4d} fibres x 6 spheres: {best * 1e3:8.4f} ms per advance "
              f"({best * 1e6 / count:8.2f} us per fibre)", flush=True)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "cpu")
