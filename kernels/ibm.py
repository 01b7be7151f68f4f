"""Immersed-boundary kernels (METHOD.md §2): regularised delta kernels, the sphere boxes, multi-direct forcing,
spreading with atomics, the per-sphere loads and the fluid momentum inside each sphere.

Both delta kernels satisfy sum_j phi(r - j) = 1 and sum_j (r - j) phi(r - j) = 0 for any shift r, so the
total force and, to leading order, the torque are the same on the Eulerian and Lagrangian sides.
interpolate_kernel / spread_kernel work on a plain node field; they are the stencil references the tests
check against NumPy, while a step uses the box-based marker_forcing_kernel / spread_increment_kernel.
"""

import functools
import math

import warp as wp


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


def _make_spread(kernel: str):
    delta = _delta_for(kernel)

    @wp.func
    def spread_at(p: wp.vec3, f: wp.vec3, base: int, nx: int, ny: int, nz: int, force_field: wp.array3d(dtype=wp.vec3)):
        """force_field(x) += f delta(x - p) over the stencil of p (atomics; periodic wrap)."""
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

    return spread_at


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
    def interpolate(
        marker_position: wp.array(dtype=wp.vec3),
        marker_scene: wp.array(dtype=wp.int32),
        velocity: wp.array3d(dtype=wp.vec3),
        nx: int,
        ny: int,
        nz: int,
        marker_velocity: wp.array(dtype=wp.vec3),
    ):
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
    spread_at = _make_spread(kernel)

    @wp.kernel(enable_backward=False, module="unique")
    def spread(
        marker_position: wp.array(dtype=wp.vec3),
        marker_scene: wp.array(dtype=wp.int32),
        marker_force: wp.array(dtype=wp.vec3),
        marker_volume: wp.array(dtype=wp.float32),
        nx: int,
        ny: int,
        nz: int,
        force_field: wp.array3d(dtype=wp.vec3),
    ):
        m = wp.tid()
        spread_at(marker_position[m], marker_force[m] * marker_volume[m], marker_scene[m] * nx, nx, ny, nz, force_field)

    return spread


# ---------------------------------------------------------------------------------------------------------------
# Multi-direct forcing over sphere boxes (METHOD.md §2.2, §2.6).
#
# Each sphere owns a cubic box of `width` nodes around it that holds every node its markers' stencils
# touch and every node inside it. Once per step the pre-IB moments are computed in the boxes only
# (from the streamed populations, so no full-field pass), the marker loop reads them plus the IB force
# accumulated so far in the global force field (u = u0 + f_IB / 2 rho), and after the fluid step the
# boxes' force-field nodes are cleared again.


def box_half_width(marker_radius: float) -> int:
    """Nodes from a sphere box's first node to floor(centre): ceil(R_L) + 2.

    The markers' stencils reach from floor(c - R_L) - 1 >= floor(c) - ceil(R_L) - 1 to at most
    floor(c) + ceil(R_L) + 2, and the cells inside the sphere (radius a <= R_L + 1) lie within that too.
    """
    return int(math.ceil(marker_radius)) + 2


def box_width(marker_radius: float) -> int:
    """Nodes per side of a sphere box: 2 ceil(R_L) + 5."""
    return 2 * int(math.ceil(marker_radius)) + 5


@wp.func
def box_origin_of(p: wp.vec3d, half_width: int):
    """First node of a sphere's box, unwrapped (may be negative or past the box end)."""
    return wp.vec3i(
        int(wp.floor(p[0])) - half_width, int(wp.floor(p[1])) - half_width, int(wp.floor(p[2])) - half_width
    )


@functools.cache
def box_moments_kernel(wall_axis: int):
    """Pre-IB density and velocity at every node of every sphere box (streamed populations, body force shift).

    Kernel arguments:
        populations: (Q, B*nx, ny, nz) current post-collision buffer.
        sphere_position: (S,) vec3d; half_width: box_half_width; sphere_scene: (S,) int32.
        box_origin: (S,) vec3i output, the box of this step (read by the marker, internal and clear kernels).
        body_force, wall_lower, wall_upper: (B,) vec3 per scene.
        nx, ny, nz: nodes of one scene.
        box_density: (S, W, W, W) float32; box_velocity: (S, W, W, W) vec3 outputs.
    Launch dim: (S, W, W, W).
    """
    from .lattice import node_moments
    from .lbm import make_gather

    gather = make_gather(wall_axis)

    @wp.kernel(enable_backward=False, module="unique")
    def box_moments(
        populations: wp.array4d(dtype=wp.float32),
        sphere_position: wp.array(dtype=wp.vec3d),
        half_width: int,
        sphere_scene: wp.array(dtype=wp.int32),
        box_origin: wp.array(dtype=wp.vec3i),
        body_force: wp.array(dtype=wp.vec3),
        wall_lower: wp.array(dtype=wp.vec3),
        wall_upper: wp.array(dtype=wp.vec3),
        nx: int,
        ny: int,
        nz: int,
        box_density: wp.array4d(dtype=wp.float32),
        box_velocity: wp.array4d(dtype=wp.vec3),
    ):
        s, i, j, k = wp.tid()
        o = box_origin_of(sphere_position[s], half_width)
        if i == 0 and j == 0 and k == 0:
            box_origin[s] = o
        b = sphere_scene[s]
        x = wrap_index(o[0] + i, nx)
        y = wrap_index(o[1] + j, ny)
        z = wrap_index(o[2] + k, nz)
        g = gather(populations, b, x, y, z, nx, ny, nz, wall_lower[b], wall_upper[b])
        drho, u = node_moments(g, body_force[b])
        box_density[s, i, j, k] = 1.0 + drho
        box_velocity[s, i, j, k] = u

    return box_moments


# ---------------------------------------------------------------------------------------------------------------
# Marker stencils in parallel lanes.
#
# marker_forcing, spread_increment and implicit_correction give each marker one thread block of
# stencil_lanes(kernel, device) lanes: lane l handles the stencil nodes l, l + lanes, ... of the marker's
# width^3 stencil (stencil_width: 3 for Roma, whose support |r| <= 3/2 holds 3 nodes per axis, 4 for Peskin), so
# on a GPU the 2-3 dependent loads (or the atomics) of each node are issued by many threads at once instead of
# one thread walking the stencil serially (one thread per marker is a few warps per GPU: pure memory latency).
# Interpolation sums are a block tile reduction. The lane stride is wp.block_dim(), so a block always covers the
# whole stencil: on a GPU lanes = block_dim = 32 (Roma: 27 nodes, one warp) or 64 (Peskin: 64 nodes); Warp's CPU
# device runs blocks of width 1, where the launch is (M, 1) and the single lane walks the stencil as before.
# Launch: dim=(M, lanes), block_dim=lanes (stencil_launch).


def stencil_width(kernel: str) -> int:
    """Stencil nodes per axis holding every non-zero weight: 3 (Roma, |r| <= 3/2) or 4 (Peskin, |r| <= 2)."""
    return 3 if kernel == "roma" else 4


def stencil_lanes(kernel: str, device) -> int:
    """Threads (one block) per marker of the stencil kernels: one per stencil node, rounded up to a warp, on a
    GPU (32 for Roma's 27 nodes, 64 for Peskin's); 1 on the CPU, whose blocks have width 1."""
    if wp.get_device(device).is_cpu:
        return 1
    return 32 if kernel == "roma" else 64


def stencil_launch(kernel: str, markers: int, device) -> dict:
    """wp.launch keywords dim=(M, lanes), block_dim=lanes of marker_forcing / spread_increment /
    implicit_correction for `markers` markers."""
    lanes = stencil_lanes(kernel, device)
    return {"dim": (markers, lanes), "block_dim": lanes, "device": device}


def _make_stencil(kernel: str):
    """(stencil_start, stencil_node) wp.funcs of a delta kernel.

    stencil_start(p, nx, ny, nz) -> (start, wrapped, wx, wy, wz): the first node of the marker's width^3 stencil
    per axis (vec3i, unwrapped and periodically wrapped into one scene of nx, ny, nz nodes) and the 1D weights
    delta(start + i - p) along each axis (vectors of `width`); stencil_node(start, wrapped, wx, wy, wz, n, nx, ny,
    nz) -> (node, wrapped node, w): node n of the stencil (k fastest) and its weight wx[i] wy[j] wz[k].
    The weights are those of the
    4^3 loops of interpolate_kernel / spread_kernel, node for node and bit for bit; Roma's 3 nodes per axis start
    at floor(p) - 1 when frac(p) < 1/2 and at floor(p) otherwise (the dropped fourth node is at distance >= 3/2,
    weight exactly 0; frac is exact in float32). The 1D weights and the wrapped start are evaluated once per lane
    (not per node: on the CPU's single lane the per-node deltas and integer modulos cost more than the memory) and
    picked with selects, not a dynamic vector index (which may spill to local memory on a GPU).
    """
    delta = _delta_for(kernel)
    width = stencil_width(kernel)
    axis_weights = wp.types.vector(length=width, dtype=wp.float32)

    @wp.func
    def axis_start(x: float):
        fx = wp.floor(x)
        first = int(fx) - 1
        if wp.static(width == 3):
            first = first + wp.where(x - fx >= 0.5, 1, 0)
        return first

    @wp.func
    def weights_along(first: int, x: float):
        w = axis_weights()
        for i in range(wp.static(width)):
            w[i] = delta(float(first + i) - x)
        return w

    @wp.func
    def pick(w: axis_weights, i: int):
        value = wp.where(i == 0, w[0], w[1])
        value = wp.where(i == 2, w[2], value)
        if wp.static(width == 4):
            value = wp.where(i == 3, w[3], value)
        return value

    @wp.func
    def stencil_start(p: wp.vec3, nx: int, ny: int, nz: int):
        start = wp.vec3i(axis_start(p[0]), axis_start(p[1]), axis_start(p[2]))
        wrapped = wp.vec3i(wrap_index(start[0], nx), wrap_index(start[1], ny), wrap_index(start[2], nz))
        return (start, wrapped, weights_along(start[0], p[0]), weights_along(start[1], p[1]),
                weights_along(start[2], p[2]))

    @wp.func
    def stencil_node(start: wp.vec3i, wrapped: wp.vec3i, wx: axis_weights, wy: axis_weights, wz: axis_weights,
                     n: int, nx: int, ny: int, nz: int):
        i = n / wp.static(width * width)
        j = (n / wp.static(width)) % wp.static(width)
        k = n % wp.static(width)
        x = wrapped[0] + i
        y = wrapped[1] + j
        z = wrapped[2] + k
        periodic = wp.vec3i(wp.where(x >= nx, x - nx, x), wp.where(y >= ny, y - ny, y), wp.where(z >= nz, z - nz, z))
        return start + wp.vec3i(i, j, k), periodic, pick(wx, i) * pick(wy, j) * pick(wz, k)

    return stencil_start, stencil_node


def _make_stencil_spread(kernel: str):
    """spread_lanes(p, f, lane, base, nx, ny, nz, force_field): this lane's share of force_field(x) += f delta(x - p)
    over the stencil of p (atomics, periodic wrap; lane stride wp.block_dim())."""
    stencil_start, stencil_node = _make_stencil(kernel)
    points = stencil_width(kernel) ** 3

    @wp.func
    def spread_lanes(p: wp.vec3, f: wp.vec3, lane: int, base: int, nx: int, ny: int, nz: int,
                     force_field: wp.array3d(dtype=wp.vec3)):
        start, wrapped, wx, wy, wz = stencil_start(p, nx, ny, nz)
        n = lane
        while n < wp.static(points):
            node, x, w = stencil_node(start, wrapped, wx, wy, wz, n, nx, ny, nz)
            if w > 0.0:
                wp.atomic_add(force_field, base + x[0], x[1], x[2], w * f)
            n += wp.block_dim()

    return spread_lanes


@functools.cache
def marker_forcing_kernel(kernel: str = "roma"):
    """One multi-direct iteration at the markers: interpolate u = u0 + f_IB/(2 rho), add 2 rho_l (U_d - U_l).

    Kernel arguments:
        first: 1 on the first iteration of a step: place the markers, X_l = x_p + R_L n_l, and start F_l at zero.
        marker_position: (M,) vec3 unwrapped (written when first); marker_sphere: (M,) int32.
        marker_direction: (M,) vec3 unit vectors n_l; marker_radius: (S,) float32 R_L.
        sphere_position, sphere_velocity, sphere_angular_velocity: (S,) vec3d.
        box_origin: (S,) vec3i; box_density, box_velocity: (S, W, W, W) pre-IB moments.
        force_field: (B*nx, ny, nz) vec3 IB force accumulated so far; sphere_scene: (S,) int32.
        nx, ny, nz: nodes of one scene.
        marker_force: (M,) vec3 accumulated marker force density F_l (added to).
        marker_increment: (M,) vec3 this iteration's increment (to be spread).
        marker_density: (M,) float32 interpolated density rho_l (for the implicit particle update).
    Launch: stencil_launch(kernel, M, device), dim (M, lanes) with block_dim = lanes: the lanes of marker m's block
    each interpolate their stencil nodes, a tile reduction adds (rho u, rho) over the block and lane 0 writes the
    marker's outputs (every lane of a block holds the whole sum, on the CPU's width-1 blocks too).
    """
    stencil_start, stencil_node = _make_stencil(kernel)
    points = stencil_width(kernel) ** 3

    @wp.kernel(enable_backward=False, module="unique")
    def marker_forcing(
        first: int,
        marker_position: wp.array(dtype=wp.vec3),
        marker_sphere: wp.array(dtype=wp.int32),
        marker_direction: wp.array(dtype=wp.vec3),
        marker_radius: wp.array(dtype=wp.float32),
        sphere_position: wp.array(dtype=wp.vec3d),
        sphere_velocity: wp.array(dtype=wp.vec3d),
        sphere_angular_velocity: wp.array(dtype=wp.vec3d),
        box_origin: wp.array(dtype=wp.vec3i),
        box_density: wp.array4d(dtype=wp.float32),
        box_velocity: wp.array4d(dtype=wp.vec3),
        force_field: wp.array3d(dtype=wp.vec3),
        sphere_scene: wp.array(dtype=wp.int32),
        nx: int,
        ny: int,
        nz: int,
        marker_force: wp.array(dtype=wp.vec3),
        marker_increment: wp.array(dtype=wp.vec3),
        marker_density: wp.array(dtype=wp.float32),
    ):
        m, lane = wp.tid()
        s = marker_sphere[m]
        c = sphere_position[s]
        p = wp.vec3()
        if first == 1:
            p = wp.vec3(float(c[0]), float(c[1]), float(c[2])) + marker_radius[s] * marker_direction[m]
        else:
            p = marker_position[m]
        o = box_origin[s]
        base = sphere_scene[s] * nx
        start, wrapped, wx, wy, wz = stencil_start(p, nx, ny, nz)
        partial = wp.vec4(0.0)  # (sum w u, sum w rho) of this lane's nodes
        n = lane
        while n < wp.static(points):
            node, x, w = stencil_node(start, wrapped, wx, wy, wz, n, nx, ny, nz)
            if w > 0.0:
                li = node[0] - o[0]
                lj = node[1] - o[1]
                lk = node[2] - o[2]
                r = box_density[s, li, lj, lk]
                f = force_field[base + x[0], x[1], x[2]]
                v = w * (box_velocity[s, li, lj, lk] + f / (2.0 * r))
                partial += wp.vec4(v[0], v[1], v[2], w * r)
            n += wp.block_dim()
        # the rigid-body velocity at the marker and F_l so far are loaded before the reduction (off its critical path)
        arm = wp.vec3d(wp.float64(p[0]), wp.float64(p[1]), wp.float64(p[2])) - c
        desired = sphere_velocity[s] + wp.cross(sphere_angular_velocity[s], arm)
        ud = wp.vec3(float(desired[0]), float(desired[1]), float(desired[2]))
        accumulated = wp.vec3()
        if first == 0:
            accumulated = marker_force[m]
        total = wp.tile_sum(wp.tile(partial, preserve_type=True))[0]
        if lane == 0:
            u = wp.vec3(total[0], total[1], total[2])
            rho = total[3]
            increment = 2.0 * rho * (ud - u)
            if first == 1:
                marker_position[m] = p
            marker_force[m] = accumulated + increment
            marker_increment[m] = increment
            marker_density[m] = rho

    return marker_forcing


@functools.cache
def spread_increment_kernel(kernel: str = "roma"):
    """Spread marker increments into the force field: f(x) += sum_l dF_l dV_l delta(x - X_l).

    Arguments: marker_position (M,) vec3, marker_sphere (M,) int32, sphere_scene (S,) int32,
    marker_increment (M,) vec3, marker_volume (M,) float32, nx, ny, nz, force_field (B*nx, ny, nz) vec3.
    Launch: stencil_launch(kernel, M, device), dim (M, lanes) with block_dim = lanes; each lane issues the atomic
    adds of its stencil nodes.
    """
    spread_lanes = _make_stencil_spread(kernel)

    @wp.kernel(enable_backward=False, module="unique")
    def spread_increment(
        marker_position: wp.array(dtype=wp.vec3),
        marker_sphere: wp.array(dtype=wp.int32),
        sphere_scene: wp.array(dtype=wp.int32),
        marker_increment: wp.array(dtype=wp.vec3),
        marker_volume: wp.array(dtype=wp.float32),
        nx: int,
        ny: int,
        nz: int,
        force_field: wp.array3d(dtype=wp.vec3),
    ):
        m, lane = wp.tid()
        spread_lanes(
            marker_position[m],
            marker_increment[m] * marker_volume[m],
            lane,
            sphere_scene[marker_sphere[m]] * nx,
            nx,
            ny,
            nz,
            force_field,
        )

    return spread_increment


@functools.cache
def implicit_correction_kernel(kernel: str = "roma"):
    """Marker forces that carry the fluid along with the particle's velocity change of this step,
    dF_l = 2 rho_l (dU + dOmega x r_l), added to F_l and spread at once (kernels.rigid explains why).

    Launch: stencil_launch(kernel, M, device), dim (M, lanes) with block_dim = lanes; every lane computes dF_l,
    lane 0 adds it to F_l and each lane spreads its stencil nodes.
    """
    spread_lanes = _make_stencil_spread(kernel)

    @wp.kernel(enable_backward=False, module="unique")
    def implicit_correction(
        marker_position: wp.array(dtype=wp.vec3),
        marker_sphere: wp.array(dtype=wp.int32),
        marker_density: wp.array(dtype=wp.float32),
        marker_volume: wp.array(dtype=wp.float32),
        sphere_position: wp.array(dtype=wp.vec3d),
        sphere_scene: wp.array(dtype=wp.int32),
        velocity_change: wp.array(dtype=wp.vec3d),
        angular_velocity_change: wp.array(dtype=wp.vec3d),
        nx: int,
        ny: int,
        nz: int,
        marker_force: wp.array(dtype=wp.vec3),
        force_field: wp.array3d(dtype=wp.vec3),
    ):
        m, lane = wp.tid()
        s = marker_sphere[m]
        p = marker_position[m]
        arm = wp.vec3d(wp.float64(p[0]), wp.float64(p[1]), wp.float64(p[2])) - sphere_position[s]
        d = velocity_change[s] + wp.cross(angular_velocity_change[s], arm)
        increment = 2.0 * marker_density[m] * wp.vec3(float(d[0]), float(d[1]), float(d[2]))
        if lane == 0:
            marker_force[m] = marker_force[m] + increment
        spread_lanes(p, increment * marker_volume[m], lane, sphere_scene[s] * nx, nx, ny, nz, force_field)

    return implicit_correction


#: Threads per sphere of marker_sums (one block each): the per-sphere sums over its ~400 markers run in parallel,
#: where a serial loop in one thread per sphere is bound by memory latency on a GPU.
MARKER_SUM_LANES = 128
#: Values marker_sums adds up per sphere: F (3), T (3), m_c, s_c (3), J_c (9, row-major).
MARKER_SUMS = 19
vec19d = wp.types.vector(length=MARKER_SUMS, dtype=wp.float64)


@wp.kernel(enable_backward=False)
def marker_sums(
    marker_position: wp.array(dtype=wp.vec3),
    marker_force: wp.array(dtype=wp.vec3),
    marker_volume: wp.array(dtype=wp.float32),
    marker_density: wp.array(dtype=wp.float32),
    marker_offset: wp.array(dtype=wp.int32),
    sphere_position: wp.array(dtype=wp.vec3d),
    sums: wp.array(dtype=wp.float64),
):
    """Reaction of the IB on each sphere, F = -sum_l F_l dV_l and T = -sum_l (X_l - x_p) x F_l dV_l, and the marker
    coupling moments of the implicit particle update (kernels.rigid): m_c = sum 2 rho_l dV_l,
    s_c = sum 2 rho_l dV_l r_l, J_c = sum 2 rho_l dV_l (|r_l|^2 1 - r_l r_l^T), in float64. The markers of s are
    marker_offset[s] .. marker_offset[s+1]-1; each lane sums every MARKER_SUM_LANES-th of them and the block adds
    its lanes (a tile reduction, one atomic add per value).

    sums: (S * MARKER_SUMS,) float64, accumulated (zero it first); read back with sphere_loads.
    Launch dim: (S, MARKER_SUM_LANES) with block_dim = MARKER_SUM_LANES.
    """
    s, lane = wp.tid()
    centre = sphere_position[s]
    acc = vec19d()
    m = marker_offset[s] + lane
    while m < marker_offset[s + 1]:
        fv = marker_force[m] * marker_volume[m]
        f = wp.vec3d(wp.float64(fv[0]), wp.float64(fv[1]), wp.float64(fv[2]))
        p = marker_position[m]
        arm = wp.vec3d(wp.float64(p[0]), wp.float64(p[1]), wp.float64(p[2])) - centre
        t = wp.cross(arm, f)
        weight = wp.float64(2.0) * wp.float64(marker_density[m]) * wp.float64(marker_volume[m])
        inertia = weight * (wp.dot(arm, arm) * wp.identity(n=3, dtype=wp.float64) - wp.outer(arm, arm))
        for i in range(3):
            acc[i] = acc[i] - f[i]
            acc[3 + i] = acc[3 + i] - t[i]
            acc[7 + i] = acc[7 + i] + weight * arm[i]
            for j in range(3):
                acc[10 + 3 * i + j] = acc[10 + 3 * i + j] + inertia[i, j]
        acc[6] = acc[6] + weight
        m += MARKER_SUM_LANES
    total = wp.tile_sum(wp.tile(acc), axis=1)
    wp.tile_atomic_add(sums, total, s * MARKER_SUMS)


@wp.func
def sphere_loads(s: int, sums: wp.array(dtype=wp.float64)):
    """The IB reaction of sphere s and its coupling moments from marker_sums: (F, T, m_c, s_c, J_c)."""
    o = s * MARKER_SUMS
    force = wp.vec3d(sums[o], sums[o + 1], sums[o + 2])
    torque = wp.vec3d(sums[o + 3], sums[o + 4], sums[o + 5])
    moment = wp.vec3d(sums[o + 7], sums[o + 8], sums[o + 9])
    inertia = wp.mat33d(sums[o + 10], sums[o + 11], sums[o + 12], sums[o + 13], sums[o + 14], sums[o + 15],
                        sums[o + 16], sums[o + 17], sums[o + 18])
    return force, torque, sums[o + 6], moment, inertia


@wp.func
def solid_fraction(cell: wp.vec3d, centre: wp.vec3d, radius: wp.float64):
    """Volume fraction of the unit cell around a node inside a sphere, from 4^3 sub-samples."""
    d = wp.length(cell - centre)
    h = wp.float64(0.8660254037844386)  # half diagonal of a unit cell
    fraction = wp.float64(0.0)
    if d <= radius - h:
        fraction = wp.float64(1.0)
    elif d < radius + h:
        inside = int(0)
        for a in range(4):
            for b in range(4):
                for e in range(4):
                    q = cell + wp.vec3d(
                        wp.float64(a) * wp.float64(0.25) - wp.float64(0.375),
                        wp.float64(b) * wp.float64(0.25) - wp.float64(0.375),
                        wp.float64(e) * wp.float64(0.25) - wp.float64(0.375),
                    )
                    if wp.length(q - centre) < radius:
                        inside += 1
        fraction = wp.float64(inside) / wp.float64(64.0)
    return fraction


#: Threads per block of internal_momentum; a sphere's box is covered by whole blocks (the last one padded).
INTERNAL_LANES = 128


def internal_launch(spheres: int, width: int) -> tuple[int, int, int]:
    """Launch dim (S, blocks per box, INTERNAL_LANES) of internal_momentum for boxes of width^3 nodes."""
    return (spheres, -(-width ** 3 // INTERNAL_LANES), INTERNAL_LANES)


@wp.kernel(enable_backward=False)
def internal_momentum(
    box_origin: wp.array(dtype=wp.vec3i),
    box_density: wp.array4d(dtype=wp.float32),
    box_velocity: wp.array4d(dtype=wp.vec3),
    force_field: wp.array3d(dtype=wp.vec3),
    sphere_position: wp.array(dtype=wp.vec3d),
    sphere_radius: wp.array(dtype=wp.float64),
    sphere_scene: wp.array(dtype=wp.int32),
    nx: int,
    ny: int,
    nz: int,
    linear: wp.array(dtype=wp.vec3d),
    angular: wp.array(dtype=wp.vec3d),
):
    """Momentum and angular momentum of the fluid inside each sphere, sum_x alpha rho u and sum_x alpha rho r x u,
    with the IB-corrected u = u0 + f_IB/(2 rho) (METHOD.md §2.6 (b)). Zero linear/angular first.

    Each block of INTERNAL_LANES threads covers consecutive nodes of one box and adds its partial sums with one
    atomic per value (a tile reduction): per-node atomics onto one sphere's six numbers serialise on a GPU.
    Launch dim: internal_launch(S, W) with block_dim = INTERNAL_LANES.
    """
    s, block, lane = wp.tid()
    width = box_density.shape[1]
    n = block * INTERNAL_LANES + lane
    zero = wp.vec3d(wp.float64(0.0))
    m = zero
    a = zero
    if n < width * width * width:
        i = n / (width * width)
        j = (n / width) % width
        k = n % width
        o = box_origin[s]
        c = sphere_position[s]
        cell = wp.vec3d(wp.float64(o[0] + i), wp.float64(o[1] + j), wp.float64(o[2] + k))
        alpha = solid_fraction(cell, c, sphere_radius[s])
        if alpha > wp.float64(0.0):
            r = box_density[s, i, j, k]
            f = force_field[
                sphere_scene[s] * nx + wrap_index(o[0] + i, nx), wrap_index(o[1] + j, ny), wrap_index(o[2] + k, nz)
            ]
            mom = r * box_velocity[s, i, j, k] + 0.5 * f
            m = alpha * wp.vec3d(wp.float64(mom[0]), wp.float64(mom[1]), wp.float64(mom[2]))
            a = wp.cross(cell - c, m)
    wp.tile_atomic_add(linear, wp.tile_sum(wp.tile(m, preserve_type=True)), s)
    wp.tile_atomic_add(angular, wp.tile_sum(wp.tile(a, preserve_type=True)), s)


@wp.kernel(enable_backward=False)
def clear_boxes(
    box_origin: wp.array(dtype=wp.vec3i),
    sphere_scene: wp.array(dtype=wp.int32),
    nx: int,
    ny: int,
    nz: int,
    force_field: wp.array3d(dtype=wp.vec3),
):
    """Zero the force field over every sphere box (after the fluid step consumed it). Launch dim: (S, W, W, W)."""
    s, i, j, k = wp.tid()
    o = box_origin[s]
    xg = sphere_scene[s] * nx + wrap_index(o[0] + i, nx)
    force_field[xg, wrap_index(o[1] + j, ny), wrap_index(o[2] + k, nz)] = wp.vec3(0.0)
