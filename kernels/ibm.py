"""Immersed-boundary pieces on the device: regularised delta kernels (METHOD.md §2.3).

Both kernels satisfy sum_j phi(r - j) = 1 and sum_j (r - j) phi(r - j) = 0 for any shift r, so the
total force and, to leading order, the torque are the same on the Eulerian and Lagrangian sides.
"""

import functools

import warp as wp

#: Half-widths of the kernel supports (lattice spacings) and the nodes per axis they touch.
ROMA_SUPPORT = 1.5
PESKIN_SUPPORT = 2.0


@wp.func
def delta_roma(r: float):
    """Roma, Peskin & Berger (1999) 3-point kernel, support |r| <= 3/2."""
    a = wp.abs(r)
    value = 0.0
    if a <= 0.5:
        value = (1.0 + wp.sqrt(1.0 - 3.0 * a * a)) / 3.0
    elif a <= 1.5:
        b = 1.0 - a
        value = (5.0 - 3.0 * a - wp.sqrt(wp.max(1.0 - 3.0 * b * b, 0.0))) / 6.0
    return value


@wp.func
def delta_peskin(r: float):
    """Peskin (2002) 4-point kernel, support |r| <= 2."""
    a = wp.abs(r)
    value = 0.0
    if a <= 1.0:
        value = (3.0 - 2.0 * a + wp.sqrt(1.0 + 4.0 * a - 4.0 * a * a)) / 8.0
    elif a <= 2.0:
        value = (5.0 - 2.0 * a - wp.sqrt(wp.max(-7.0 + 12.0 * a - 4.0 * a * a, 0.0))) / 8.0
    return value


@wp.kernel(enable_backward=False)
def evaluate_deltas(r: wp.array(dtype=float), roma: wp.array(dtype=float), peskin: wp.array(dtype=float)):
    """Both kernels at given distances (for tests and plots). Launch dim: len(r)."""
    i = wp.tid()
    roma[i] = delta_roma(r[i])
    peskin[i] = delta_peskin(r[i])


def _delta_for(kernel: str):
    return delta_roma if kernel == "roma" else delta_peskin


@wp.func
def wrap_index(i: int, n: int):
    """Periodic node index for any integer i."""
    r = i % n
    return wp.where(r < 0, r + n, r)


@functools.cache
def interpolate_kernel(kernel: str = "roma"):
    """Velocity at markers, U_l = sum_x u(x) delta_h(x - X_l) (METHOD.md §2.2), one thread per marker.

    Kernel arguments:
        marker_position: (M,) vec3, lattice coordinates of each marker inside its scene's box.
        marker_scene: (M,) int32 scene index of each marker.
        velocity: (B*nx, ny, nz) vec3 node velocity; nx, ny, nz: nodes of one scene.
        marker_velocity: (M,) vec3 output.
    Periodic wrap on every axis (walls are far from the markers).
    """
    delta = _delta_for(kernel)

    @wp.kernel(enable_backward=False, module="unique")
    def interpolate(marker_position: wp.array(dtype=wp.vec3), marker_scene: wp.array(dtype=wp.int32),
                    velocity: wp.array3d(dtype=wp.vec3), nx: int, ny: int, nz: int,
                    marker_velocity: wp.array(dtype=wp.vec3)):
        m = wp.tid()
        p = marker_position[m]
        base = marker_scene[m] * nx
        # nodes floor(p)-1 .. floor(p)+2 along each axis hold every non-zero weight of both kernels
        x0 = int(wp.floor(p[0])) - 1
        y0 = int(wp.floor(p[1])) - 1
        z0 = int(wp.floor(p[2])) - 1
        u = wp.vec3(0.0)
        for i in range(4):
            wx = delta(float(x0 + i) - p[0])
            xi = base + wrap_index(x0 + i, nx)
            for j in range(4):
                wxy = wx * delta(float(y0 + j) - p[1])
                yj = wrap_index(y0 + j, ny)
                for k in range(4):
                    w = wxy * delta(float(z0 + k) - p[2])
                    if w > 0.0:
                        u += w * velocity[xi, yj, wrap_index(z0 + k, nz)]
        marker_velocity[m] = u

    return interpolate


@functools.cache
def spread_kernel(kernel: str = "roma"):
    """Spread marker forces into the node force field, f(x) += sum_l F_l dV_l delta_h(x - X_l), with atomics.

    Kernel arguments:
        marker_position, marker_scene: as interpolate_kernel.
        marker_force: (M,) vec3 force density of each marker; marker_volume: (M,) float32 dV_l.
        force_field: (B*nx, ny, nz) vec3, accumulated into.
    """
    delta = _delta_for(kernel)

    @wp.kernel(enable_backward=False, module="unique")
    def spread(marker_position: wp.array(dtype=wp.vec3), marker_scene: wp.array(dtype=wp.int32),
               marker_force: wp.array(dtype=wp.vec3), marker_volume: wp.array(dtype=wp.float32), nx: int, ny: int,
               nz: int, force_field: wp.array3d(dtype=wp.vec3)):
        m = wp.tid()
        p = marker_position[m]
        f = marker_force[m] * marker_volume[m]
        base = marker_scene[m] * nx
        x0 = int(wp.floor(p[0])) - 1
        y0 = int(wp.floor(p[1])) - 1
        z0 = int(wp.floor(p[2])) - 1
        for i in range(4):
            wx = delta(float(x0 + i) - p[0])
            xi = base + wrap_index(x0 + i, nx)
            for j in range(4):
                wxy = wx * delta(float(y0 + j) - p[1])
                yj = wrap_index(y0 + j, ny)
                for k in range(4):
                    w = wxy * delta(float(z0 + k) - p[2])
                    if w > 0.0:
                        wp.atomic_add(force_field, xi, yj, wrap_index(z0 + k, nz), w * f)

    return spread
