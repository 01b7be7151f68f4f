"""Where the immersed-boundary stage's time goes: each launch of one step's IB coupling (SphereSystem.couple) of the
`bench spheres` scene (128^3, 6 free spheres of a = 6, 2712 markers), and probe kernels with the marker kernels'
launch shape (a block of 32 lanes per marker) that each do one part of a marker iteration:

    empty       nothing (the cost of launching and retiring M blocks)
    gather      the stencil gather of the first iteration: 19 populations per stencil node, the moments stored
    reduce      the block's tile reduction of a vec4 (interpolation's sum over the stencil); and the same sum by
                warp shuffles
    spread      the spreading: one vec3 atomic add per stencil node
    one-thread  a single thread (a graph node's floor)

Usage: python3 docs/time_ib_kernels.py [device] [size] (default cuda:0, 128). Each launch is recorded and
replayed 100 times inside a CUDA graph, so a figure is the launch's own time in a captured step (us per launch).
"""

import sys
import time

import numpy as np

from warpfibre.runtime import init_warp

wp = init_warp()

from warpfibre.kernels import ibm  # noqa: E402
from warpfibre.kernels.lattice import node_moments  # noqa: E402
from warpfibre.kernels.lbm import make_gather  # noqa: E402

_launch = wp.launch
_recorded = []


def _recording_launch(kernel, *args, **kwargs):
    cmd = _launch(kernel, *args, record_cmd=True, **kwargs)
    _recorded.append((kernel.key, cmd))
    cmd.launch()


stencil_start, stencil_node = ibm._make_stencil("roma")
gather = make_gather(-1)


@wp.kernel(enable_backward=False, module="unique")
def probe_empty(marker_position: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec3)):
    m, lane = wp.tid()
    if lane == 99:  # never: keeps the kernel from being empty
        out[m] = marker_position[m]


@wp.kernel(enable_backward=False, module="unique")
def probe_gather(marker_position: wp.array(dtype=wp.vec3), populations: wp.array4d(dtype=wp.float32),
                 body_force: wp.array(dtype=wp.vec3), wall: wp.array(dtype=wp.vec3), nx: int, ny: int, nz: int,
                 stencil_moments: wp.array2d(dtype=wp.vec4)):
    m, lane = wp.tid()
    start, wrapped, wx, wy, wz = stencil_start(marker_position[m], nx, ny, nz)
    if lane < 27:
        node, x, w = stencil_node(start, wrapped, wx, wy, wz, lane, nx, ny, nz)
        g = gather(populations, 0, x[0], x[1], x[2], nx, ny, nz, wall[0], wall[0])
        drho, u0 = node_moments(g, body_force[0])
        stencil_moments[m, lane] = wp.vec4(u0[0], u0[1], u0[2], 1.0 + drho)


@wp.kernel(enable_backward=False, module="unique")
def probe_reduce(stencil_moments: wp.array2d(dtype=wp.vec4), out: wp.array(dtype=wp.vec4)):
    m, lane = wp.tid()
    v = wp.vec4()
    if lane < 27:
        v = stencil_moments[m, lane]
    total = wp.tile_sum(wp.tile(v, preserve_type=True))[0]
    if lane == 0:
        out[m] = total


_WARP_SUM = """
#if defined(__CUDA_ARCH__)
    for (int offset = 16; offset > 0; offset >>= 1) x += __shfl_xor_sync(0xffffffff, x, offset);
#endif
    return x;
"""


@wp.func_native(_WARP_SUM)
def warp_sum(x: float) -> float:
    """Sum over the 32 lanes of a warp, in every lane (butterfly shuffles); x itself on the CPU."""
    ...


@wp.kernel(enable_backward=False, module="unique")
def probe_reduce_shuffle(stencil_moments: wp.array2d(dtype=wp.vec4), out: wp.array(dtype=wp.vec4)):
    m, lane = wp.tid()
    v = wp.vec4()
    if lane < 27:
        v = stencil_moments[m, lane]
    total = wp.vec4(warp_sum(v[0]), warp_sum(v[1]), warp_sum(v[2]), warp_sum(v[3]))
    if lane == 0:
        out[m] = total


@wp.kernel(enable_backward=False, module="unique")
def probe_spread(marker_position: wp.array(dtype=wp.vec3), nx: int, ny: int, nz: int,
                 field: wp.array3d(dtype=wp.vec3)):
    m, lane = wp.tid()
    start, wrapped, wx, wy, wz = stencil_start(marker_position[m], nx, ny, nz)
    if lane < 27:
        node, x, w = stencil_node(start, wrapped, wx, wy, wz, lane, nx, ny, nz)
        if w > 0.0:
            wp.atomic_add(field, x[0], x[1], x[2], w * wp.vec3(1.0e-9))


@wp.kernel(enable_backward=False, module="unique")
def probe_one_thread(out: wp.array(dtype=wp.vec3)):
    out[0] = out[0] + wp.vec3(1.0)


def time_launch(run, device: str, per_replay: int = 100) -> float:
    """Microseconds per call of run() inside a graph of per_replay calls (eager on the CPU)."""
    run()
    wp.synchronize_device(device)
    replay = run
    if wp.get_device(device).is_cuda:
        with wp.ScopedCapture(device=device) as capture:
            for _ in range(per_replay):
                run()
        graph = capture.graph

        def replay():
            wp.capture_launch(graph)
    else:
        per_replay = 1
    replay()
    wp.synchronize_device(device)
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(5):
            replay()
        wp.synchronize_device(device)
        best = min(best, (time.perf_counter() - start) / (5 * per_replay))
    return best * 1e6


def main(device: str, size: int) -> None:
    from warpfibre.scene import scene_from_dict
    from warpfibre.simulation import Simulation

    data = {"domain": {"shape": [size] * 3}, "fluid": {"tau": 0.52},
            "spheres": {"radius": 6.0, "arrangement": "random", "count": 6, "velocity": [0.01, 0.0, 0.0]}}
    sim = Simulation(scene_from_dict(data, "probe"), device, capture=False)
    sim.advance(4)
    spheres, fluid = sim.spheres, sim.fluid
    m = spheres.marker_total
    print(f"{device} ({wp.get_device(device).name}), {size}^3, 6 spheres of a = 6, {m} markers; us per launch "
          "inside a graph of 100")
    wp.launch = _recording_launch
    try:
        spheres.couple()
    finally:
        wp.launch = _launch
    for name, cmd in _recorded:
        print(f"  {name[:60]:<60} {time_launch(cmd.launch, device):8.2f}")
    lanes = ibm.stencil_launch("roma", m, device)
    out3 = wp.zeros(m, dtype=wp.vec3, device=device)
    out4 = wp.zeros(m, dtype=wp.vec4, device=device)
    wall = wp.zeros(1, dtype=wp.vec3, device=device)
    field = wp.zeros((size, size, size), dtype=wp.vec3, device=device)
    probes = {
        "probe: empty (M blocks of 32)": lambda: wp.launch(probe_empty, **lanes,
                                                           inputs=[spheres.marker_position, out3]),
        "probe: gather 27 x 19 populations": lambda: wp.launch(
            probe_gather, **lanes, inputs=[spheres.marker_position, fluid.populations, fluid._body_force, wall, size,
                                           size, size, spheres.stencil_moments]),
        "probe: tile reduction of a vec4": lambda: wp.launch(probe_reduce, **lanes,
                                                             inputs=[spheres.stencil_moments, out4]),
        "probe: warp-shuffle reduction of a vec4": lambda: wp.launch(probe_reduce_shuffle, **lanes,
                                                                     inputs=[spheres.stencil_moments, out4]),
        "probe: spread, 27 vec3 atomics": lambda: wp.launch(probe_spread, **lanes,
                                                            inputs=[spheres.marker_position, size, size, size, field]),
        "probe: one thread": lambda: wp.launch(probe_one_thread, dim=1, device=device, inputs=[out3]),
    }
    for name, run in probes.items():
        print(f"  {name:<60} {time_launch(run, device):8.2f}")
    print(f"  (markers {m}; {np.prod(lanes['dim'])} threads)")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "cuda:0", int(sys.argv[2]) if len(sys.argv) > 2 else 128)
