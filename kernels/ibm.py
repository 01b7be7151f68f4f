"""Immersed-boundary kernels (METHOD.md §2): regularised delta kernels, the sphere boxes, multi-direct forcing,
spreading with atomics, the per-sphere loads and the fluid momentum inside each sphere.

Both delta kernels satisfy sum_j phi(r - j) = 1 and sum_j (r - j) phi(r - j) = 0 for any shift r, so the
total force and, to leading order, the torque are the same on the Eulerian and Lagrangian sides.
interpolate_kernel / spread_kernel work on a plain node field; they are the stencil references the tests
check against NumPy, while a step uses the marker-block kernels below.

One step's IB launches (SphereSystem.couple): one marker_iteration per multi-direct iteration (interpolation,
forcing and spreading fused; the first also gathers the markers' stencil moments and clears the last step's
force), then the per-sphere update with its implicit marker correction in one launch
(kernels.rigid.update_and_correct_kernel; in fibre scenes the particle step, then marker_correction_kernel), with the
per-sphere sums (loads, coupling moments, internal momentum) in a launch of their own, sphere_sums, after the last
iteration: `iterations + 2` launches for free spheres and an even number of iterations (one more, a clearing, for an
odd number), all capturable.
"""

import functools

import warp as wp

from .blocks import block_lanes
from .grid import box_origin_of, make_gather, wrap_index
from .lattice import node_moments
from .storage import population_dtype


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
# Marker stencils in parallel lanes.
#
# marker_iteration gives each marker one thread block of
# stencil_lanes(kernel, device) lanes: lane l handles the stencil nodes l, l + lanes, ... of the marker's
# width^3 stencil (stencil_width: 3 for Roma, whose support |r| <= 3/2 holds 3 nodes per axis, 4 for Peskin), so
# on a GPU the 2-3 dependent loads (or the atomics) of each node are issued by many threads at once instead of
# one thread walking the stencil serially (one thread per marker is a few warps per GPU: pure memory latency).
# Interpolation sums are a block tile reduction. The lane stride is wp.block_dim(), so a block always covers the
# whole stencil: on a GPU lanes = block_dim = 32 (Roma: 27 nodes, one warp) or 64 (Peskin: 64 nodes); Warp's CPU
# device runs blocks of width 1, where the launch is (M, 1) and the single lane walks the stencil as before (unless
# its CPU blocks are on, kernels.blocks: then the CPU takes the GPU's widths).
# Launch: dim=(M, lanes), block_dim=lanes (stencil_launch).


def stencil_width(kernel: str) -> int:
    """Stencil nodes per axis holding every non-zero weight: 3 (Roma, |r| <= 3/2) or 4 (Peskin, |r| <= 2)."""
    return 3 if kernel == "roma" else 4


def stencil_lanes(kernel: str, device) -> int:
    """Threads (one block) per marker of the stencil kernels: one per stencil node, rounded up to a warp, on a
    GPU (32 for Roma's 27 nodes, 64 for Peskin's); 1 on the CPU, whose blocks have width 1 unless its CPU blocks are on
    (kernels.blocks)."""
    return block_lanes(device, 32 if kernel == "roma" else 64)


def stencil_launch(kernel: str, markers: int, device) -> dict:
    """wp.launch keywords dim=(M, lanes), block_dim=lanes of marker_iteration for `markers` markers."""
    lanes = stencil_lanes(kernel, device)
    return {"dim": (markers, lanes), "block_dim": lanes, "device": device}


def _make_stencil(kernel: str, walls: int = 0):
    """(stencil_start, stencil_node) wp.funcs of a delta kernel.

    walls: the wall mask (kernels.grid.make_gather). Along a wall axis the nodes of a stencil beyond a wall (index
    < 0 or >= n: they would wrap to the other wall) get weight 0, so a marker within 3/2 (Roma) of a wall neither
    reads nor forces the fluid across it; interpolation and spreading stay each other's transpose. Periodic axes
    compile no test.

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
    on = tuple(bool(walls >> k & 1) for k in range(3))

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
    def inside_only(w: axis_weights, first: int, n: int):
        for i in range(wp.static(width)):
            node = first + i
            w[i] = wp.where(node >= 0 and node < n, w[i], 0.0)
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
        wx = weights_along(start[0], p[0])
        wy = weights_along(start[1], p[1])
        wz = weights_along(start[2], p[2])
        if wp.static(on[0]):
            wx = inside_only(wx, start[0], nx)
        if wp.static(on[1]):
            wy = inside_only(wy, start[1], ny)
        if wp.static(on[2]):
            wz = inside_only(wz, start[2], nz)
        return start, wrapped, wx, wy, wz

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


def make_stencil_spread(kernel: str, walls: int = 0):
    """spread_stencil(p, f, first, stride, base, nx, ny, nz, force_field): force_field(x) += f delta(x - p) over the
    stencil nodes first, first + stride, ... of p (atomics, periodic wrap, nothing beyond the walls of the wall
    mask): a lane's share with (lane, wp.block_dim()), the whole stencil with (0, 1)."""
    stencil_start, stencil_node = _make_stencil(kernel, walls)
    points = stencil_width(kernel) ** 3

    @wp.func
    def spread_stencil(p: wp.vec3, f: wp.vec3, first: int, stride: int, base: int, nx: int, ny: int, nz: int,
                       force_field: wp.array3d(dtype=wp.vec3)):
        start, wrapped, wx, wy, wz = stencil_start(p, nx, ny, nz)
        n = first
        while n < wp.static(points):
            node, x, w = stencil_node(start, wrapped, wx, wy, wz, n, nx, ny, nz)
            if w > 0.0:
                wp.atomic_add(force_field, base + x[0], x[1], x[2], w * f)
            n += stride

    return spread_stencil


def make_stencil_clear(kernel: str):
    """clear_stencil(p, first, stride, base, nx, ny, nz, field): zero field over the stencil nodes first, first +
    stride, ... of p (all of them, the zero-weight ones too; periodic wrap)."""
    stencil_start, stencil_node = _make_stencil(kernel)
    points = stencil_width(kernel) ** 3

    @wp.func
    def clear_stencil(p: wp.vec3, first: int, stride: int, base: int, nx: int, ny: int, nz: int,
                      field: wp.array3d(dtype=wp.vec3)):
        start, wrapped, wx, wy, wz = stencil_start(p, nx, ny, nz)
        n = first
        while n < wp.static(points):
            node, x, w = stencil_node(start, wrapped, wx, wy, wz, n, nx, ny, nz)
            field[base + x[0], x[1], x[2]] = wp.vec3(0.0)
            n += stride

    return clear_stencil


@functools.cache
def marker_iteration_kernel(kernel: str = "roma", walls: int = 0, first_iteration: bool = True,
                            storage: str = "fp32"):
    """One multi-direct iteration at the markers, interpolation, forcing and spreading in one launch:
    u = u0 + f_IB/(2 rho) at X_l, dF_l = 2 rho_l (U_d - U_l), F_l += dF_l, and dF_l spread.

    The interpolation must see the force of every earlier iteration of all markers and none of this one, so it
    reads one field and spreads into another (METHOD.md §2.3). Iteration k of K writes the force field the fluid
    step reads when K - k is even and the auxiliary field otherwise, and reads the other one: the field it writes
    last held the force of iteration k - 2, so each marker spreads dF_l of iteration k - 1 and k together, and after
    iteration K the force field holds the whole forcing. One launch per iteration, where interpolation and
    spreading were two.

    The first iteration of a step also does what separate launches did before it:
    - each lane gathers the streamed populations of its stencil node and keeps the pre-IB moments (u0, rho) in
      stencil_moments for the later iterations (no pass over sphere boxes);
    - with clear_old = 1 it zeroes clear_field over the marker's stencil of the last step, where the last step's
      IB force lies (the fluid step has spent it; the first iteration of an even K writes the auxiliary field,
      so nothing else touches the force field in this launch);
    - the block of each sphere's first marker zeroes that sphere's sums (sphere_sums adds into them after the last
      iteration) and copies its last internal momenta into the start copies (StepSums).

    first_iteration compiles the variant of the first iteration (the gather, the placing, the clearing, the sums'
    zeroing) or of the later ones (moments from stencil_moments, the force so far from read_field): two kernels, so
    neither carries the other's registers and branches.

    Kernel arguments:
        place: first iteration only, place the markers, X_l = x_p + R_L n_l (0: keep the given ones, for tests).
            The first iteration starts F_l at zero, gathers the moments and reads no field (no IB force yet).
            clear_old: see above (first iteration only).
        populations: (Q, B*nx, ny, nz) current post-collision buffer, stored as `storage` (kernels.storage);
            body_force (B,) vec3; wall_lower, wall_upper: (B,) mat33 face velocities.
        marker_position: (M,) vec3 unwrapped (written when first); marker_sphere: (M,) int32.
        marker_direction: (M,) vec3 unit vectors n_l; marker_radius: (S,) float32 R_L; marker_volume: (M,) float32;
        marker_offset: (S + 1,) int32, the markers of sphere s are marker_offset[s] .. marker_offset[s+1]-1.
        sphere_position, sphere_velocity, sphere_angular_velocity: (S,) vec3d.
        stencil_moments: (M, stencil nodes) vec4 (u0, rho), written when first, read otherwise.
        read_field: (B*nx, ny, nz) vec3, the IB force of all iterations before this one (unused when first).
        write_field: (B*nx, ny, nz) vec3, receives dF_l of the last iteration and of this one, times dV_l.
        clear_field: the force field (zeroed over the old stencils when clear_old).
        step: StepSums (its sums zeroed when first).
        sphere_scene: (S,) int32; nx, ny, nz: nodes of one scene.
        marker_force: (M,) vec3 accumulated marker force density F_l.
        marker_increment: (M,) vec3 this iteration's dF_l (the next iteration spreads it again).
        marker_density: (M,) float32 interpolated density rho_l (for the implicit particle update).
    Launch: stencil_launch(kernel, M, device), dim (M, lanes) with block_dim = lanes: the lanes of marker m's block
    each take stencil nodes, a tile reduction adds (rho u, rho) over the block (every lane holds the sum, on the
    CPU's width-1 blocks too), every lane spreads its nodes and lane 0 writes the marker's outputs.
    """

    gather = make_gather(walls, storage)
    stencil_start, stencil_node = _make_stencil(kernel, walls)
    clear_stencil = make_stencil_clear(kernel)
    points = stencil_width(kernel) ** 3

    @wp.kernel(enable_backward=False, module="unique")
    def marker_iteration(
        place: int,
        clear_old: int,
        populations: wp.array4d(dtype=population_dtype(storage)),
        body_force: wp.array(dtype=wp.vec3),
        wall_lower: wp.array(dtype=wp.mat33),
        wall_upper: wp.array(dtype=wp.mat33),
        marker_position: wp.array(dtype=wp.vec3),
        marker_sphere: wp.array(dtype=wp.int32),
        marker_direction: wp.array(dtype=wp.vec3),
        marker_radius: wp.array(dtype=wp.float32),
        marker_volume: wp.array(dtype=wp.float32),
        marker_offset: wp.array(dtype=wp.int32),
        sphere_position: wp.array(dtype=wp.vec3d),
        sphere_velocity: wp.array(dtype=wp.vec3d),
        sphere_angular_velocity: wp.array(dtype=wp.vec3d),
        stencil_moments: wp.array2d(dtype=wp.vec4),
        read_field: wp.array3d(dtype=wp.vec3),
        write_field: wp.array3d(dtype=wp.vec3),
        clear_field: wp.array3d(dtype=wp.vec3),
        step: StepSums,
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
        b = sphere_scene[s]
        base = b * nx
        p = marker_position[m]  # the last step's (or, with place = 0, the given) position
        if wp.static(first_iteration):
            if clear_old == 1:
                clear_stencil(p, lane, wp.block_dim(), base, nx, ny, nz, clear_field)
            if place == 1:
                p = wp.vec3(float(c[0]), float(c[1]), float(c[2])) + marker_radius[s] * marker_direction[m]
            if m == marker_offset[s]:
                begin_sphere_sums(s, lane, step)
        start, wrapped, wx, wy, wz = stencil_start(p, nx, ny, nz)
        partial = wp.vec4()  # (sum w u, sum w rho) of this lane's nodes
        n = lane
        while n < wp.static(points):
            node, x, w = stencil_node(start, wrapped, wx, wy, wz, n, nx, ny, nz)
            moments = wp.vec4()
            if wp.static(first_iteration):
                g = gather(populations, b, x[0], x[1], x[2], nx, ny, nz, wall_lower[b], wall_upper[b])
                drho, u0 = node_moments(g, body_force[b])
                moments = wp.vec4(u0[0], u0[1], u0[2], 1.0 + drho)
                stencil_moments[m, n] = moments
            else:
                moments = stencil_moments[m, n]
            if w > 0.0:
                r = moments[3]
                v = wp.vec3(moments[0], moments[1], moments[2])
                if wp.static(not first_iteration):
                    v = v + read_field[base + x[0], x[1], x[2]] / (2.0 * r)
                v = w * v
                partial[0] += v[0]
                partial[1] += v[1]
                partial[2] += v[2]
                partial[3] += w * r
            n += wp.block_dim()
        # the rigid-body velocity at the marker, F_l and dF_l so far are loaded before the reduction (off its
        # critical path; lane 0 overwrites them after it)
        arm = wp.vec3d(wp.float64(p[0]), wp.float64(p[1]), wp.float64(p[2])) - c
        desired = sphere_velocity[s] + wp.cross(sphere_angular_velocity[s], arm)
        ud = wp.vec3(float(desired[0]), float(desired[1]), float(desired[2]))
        accumulated = wp.vec3()
        previous = wp.vec3()
        if wp.static(not first_iteration):
            accumulated = marker_force[m]
            previous = marker_increment[m]
        volume = marker_volume[m]
        total = wp.tile_sum(wp.tile(partial, preserve_type=True))[0]
        u = wp.vec3(total[0], total[1], total[2])
        rho = total[3]
        increment = 2.0 * rho * (ud - u)
        force = accumulated + increment
        if lane == 0:
            if place == 1:
                marker_position[m] = p
            marker_force[m] = force
            marker_increment[m] = increment
            marker_density[m] = rho
        f = (previous + increment) * volume
        n = lane
        while n < wp.static(points):
            node, x, w = stencil_node(start, wrapped, wx, wy, wz, n, nx, ny, nz)
            if w > 0.0:
                wp.atomic_add(write_field, base + x[0], x[1], x[2], w * f)
            n += wp.block_dim()

    return marker_iteration


@wp.struct
class MarkerSet:
    """The markers as the correction launches read them (warpfibre.spheres builds it): per marker (M,) position
    vec3 (where it was placed this step), sphere int32, direction n_l vec3, density rho_l and volume dV_l float32,
    force F_l vec3 (the correction is added); per sphere (S,) radius R_L float32, scene int32, offset (S + 1,)
    int32 (the markers of sphere s are offset[s] .. offset[s + 1] - 1); nx, ny, nz: the nodes of one scene; aux
    (B*nx, ny, nz) vec3, the iterations' auxiliary field (empty with one iteration), which the correction zeroes
    over the markers' stencils (the iterations are done with it, and the next step's first one adds into it)."""

    position: wp.array(dtype=wp.vec3)
    sphere: wp.array(dtype=wp.int32)
    direction: wp.array(dtype=wp.vec3)
    density: wp.array(dtype=wp.float32)
    volume: wp.array(dtype=wp.float32)
    force: wp.array(dtype=wp.vec3)
    radius: wp.array(dtype=wp.float32)
    scene: wp.array(dtype=wp.int32)
    offset: wp.array(dtype=wp.int32)
    nx: int
    ny: int
    nz: int
    aux: wp.array3d(dtype=wp.vec3)


@functools.cache
def marker_correction_kernel(kernel: str = "roma", walls: int = 0):
    """Marker forces that carry the fluid along with the particle's velocity change of this step,
    dF_l = 2 rho_l (dU + dOmega x r_l) with the lever arm r_l = R_L n_l the marker was placed at, added to F_l and
    spread at once (kernels.rigid explains why). The arm does not depend on the sphere's centre, so the particle
    update may have moved the sphere already.

    Arguments: markers (MarkerSet), velocity_change, angular_velocity_change (S,) vec3d, force_field (B*nx, ny, nz)
    vec3. Launch: stencil_launch(kernel, M, device); every lane computes dF_l, lane 0 adds it to F_l and each lane
    spreads its stencil nodes (one atomic per lane: the atomics of a marker go out together) and zeroes them in
    markers.aux. walls: the wall mask (no weight beyond a wall, _make_stencil).
    """
    correct = make_marker_correction(kernel, walls)

    @wp.kernel(enable_backward=False, module="unique")
    def marker_correction(markers: MarkerSet, velocity_change: wp.array(dtype=wp.vec3d),
                          angular_velocity_change: wp.array(dtype=wp.vec3d), force_field: wp.array3d(dtype=wp.vec3)):
        m, lane = wp.tid()
        s = markers.sphere[m]
        correct(m, lane, s, velocity_change[s], angular_velocity_change[s], markers, force_field)

    return marker_correction


@functools.cache
def make_marker_correction(kernel: str = "roma", walls: int = 0):
    """correct(m, lane, s, dU, dOmega, markers, force_field): marker m's correction dF_l = 2 rho_l (dU + dOmega x
    r_l), r_l = R_L n_l, added to F_l by lane 0 and spread over the lane's stencil nodes (marker_correction_kernel);
    the lane's nodes of markers.aux are zeroed. walls: the wall mask (no weight beyond a wall)."""
    spread = make_stencil_spread(kernel, walls)
    clear_stencil = make_stencil_clear(kernel)

    @wp.func
    def correct(m: int, lane: int, s: int, velocity_change: wp.vec3d, angular_velocity_change: wp.vec3d,
                markers: MarkerSet, force_field: wp.array3d(dtype=wp.vec3)):
        r = markers.radius[s] * markers.direction[m]
        arm = wp.vec3d(wp.float64(r[0]), wp.float64(r[1]), wp.float64(r[2]))
        d = velocity_change + wp.cross(angular_velocity_change, arm)
        increment = 2.0 * markers.density[m] * wp.vec3(float(d[0]), float(d[1]), float(d[2]))
        if lane == 0:
            markers.force[m] = markers.force[m] + increment
        base = markers.scene[s] * markers.nx
        spread(markers.position[m], increment * markers.volume[m], lane, wp.block_dim(), base, markers.nx,
               markers.ny, markers.nz, force_field)
        if markers.aux.shape[0] > 0:
            clear_stencil(markers.position[m], lane, wp.block_dim(), base, markers.nx, markers.ny, markers.nz,
                          markers.aux)

    return correct


@functools.cache
def clear_stencils_kernel(kernel: str = "roma"):
    """Zero a field over every marker's stencil at marker_position (where the last step spread its IB force).
    Arguments: marker_position (M,) vec3, marker_sphere (M,) int32, sphere_scene (S,) int32, nx, ny, nz, field.
    Launch: stencil_launch(kernel, M, device)."""
    clear_stencil = make_stencil_clear(kernel)

    @wp.kernel(enable_backward=False, module="unique")
    def clear_stencils(marker_position: wp.array(dtype=wp.vec3), marker_sphere: wp.array(dtype=wp.int32),
                       sphere_scene: wp.array(dtype=wp.int32), nx: int, ny: int, nz: int,
                       field: wp.array3d(dtype=wp.vec3)):
        m, lane = wp.tid()
        clear_stencil(marker_position[m], lane, wp.block_dim(), sphere_scene[marker_sphere[m]] * nx, nx, ny, nz,
                      field)

    return clear_stencils


# ---------------------------------------------------------------------------------------------------------------
# Per-sphere sums: the IB reaction, the marker coupling moments and the fluid momentum inside each sphere, made by
# a launch of their own after the last forcing iteration (sphere_sums).
# SPHERE_SUMS float64 values per sphere:
#   0-2 F = -sum F_l dV_l, 3-5 T = -sum r_l x F_l dV_l, 6 m_c, 7-9 s_c, 10-18 J_c (row-major),
#   19-21 internal linear momentum sum alpha rho u, 22-24 internal angular momentum sum alpha r x rho u
#   (rho u = rho u0 + f_IB / 2).

SPHERE_SUMS = 25
#: Where the internal linear and angular momentum start in a sphere's sums.
INTERNAL_LINEAR = 19
INTERNAL_ANGULAR = 22
vec25d = wp.types.vector(length=SPHERE_SUMS, dtype=wp.float64)
#: Threads per block of sphere_sums on a GPU; a sphere's box nodes and markers are covered by whole blocks.
SUM_LANES = 128


def sums_launch(spheres: int, width: int, markers_per_sphere: int, device) -> dict:
    """wp.launch keywords of sphere_sums: dim (S, blocks, lanes), block_dim = lanes, the blocks of a sphere covering
    max(width^3 box nodes, its markers); lanes = SUM_LANES on a GPU, 1 on the CPU (blocks of width 1, unless its CPU
    blocks are on: kernels.blocks)."""
    lanes = block_lanes(device, SUM_LANES)
    items = max(width ** 3, markers_per_sphere)
    return {"dim": (spheres, -(-items // lanes), lanes), "block_dim": lanes, "device": device}


@wp.func
def solid_fraction(cell: wp.vec3d, centre: wp.vec3d, radius: wp.float64):
    """Volume fraction of the unit cell around a node inside a sphere, from 4^3 sub-samples at offsets
    (-3/8, -1/8, 1/8, 3/8) per axis. The squared distance of a sub-sample is a sum of one term per axis, so the 64
    tests take 12 squares and 64 additions (no square roots)."""
    d = cell - centre
    distance = wp.length(d)
    h = wp.float64(0.8660254037844386)  # half diagonal of a unit cell
    fraction = wp.float64(0.0)
    if distance <= radius - h:
        fraction = wp.float64(1.0)
    elif distance < radius + h:
        sx = wp.vec4d()
        sy = wp.vec4d()
        sz = wp.vec4d()
        for a in range(4):
            offset = wp.float64(a) * wp.float64(0.25) - wp.float64(0.375)
            sx[a] = (d[0] + offset) * (d[0] + offset)
            sy[a] = (d[1] + offset) * (d[1] + offset)
            sz[a] = (d[2] + offset) * (d[2] + offset)
        limit = radius * radius
        inside = int(0)
        for a in range(4):
            for b in range(4):
                for e in range(4):
                    if sx[a] + sy[b] + sz[e] < limit:
                        inside += 1
        fraction = wp.float64(inside) / wp.float64(64.0)
    return fraction


@wp.struct
class StepSums:
    """What the first marker iteration of a step restarts (warpfibre.spheres builds it).

    sums: (S * SPHERE_SUMS,) float64, zeroed by the first iteration (the block of each sphere's first marker) for
    sphere_sums to add into; internal_linear_previous / internal_angular_previous (S,) vec3d, last step's internal
    momenta, which it copies into internal_linear_start / internal_angular_start: the loads of the step read the
    copies (kernels.rigid.step_loads) while each sphere's update writes its previous.
    """

    sums: wp.array(dtype=wp.float64)
    internal_linear_previous: wp.array(dtype=wp.vec3d)
    internal_angular_previous: wp.array(dtype=wp.vec3d)
    internal_linear_start: wp.array(dtype=wp.vec3d)
    internal_angular_start: wp.array(dtype=wp.vec3d)


@wp.func
def begin_sphere_sums(s: int, lane: int, step: StepSums):
    """Zero sphere s's sums and copy its last internal momenta into the start copies (its first marker's block)."""
    n = lane
    while n < SPHERE_SUMS:
        step.sums[s * SPHERE_SUMS + n] = wp.float64(0.0)
        n += wp.block_dim()
    if lane == 0:
        step.internal_linear_start[s] = step.internal_linear_previous[s]
        step.internal_angular_start[s] = step.internal_angular_previous[s]


def make_box_node_momentum(walls: int, storage: str = "fp32"):
    """box_node_momentum(item, centre, radius, b, o, width, populations, body_force, wall_lower, wall_upper, field,
    nx, ny, nz) -> (linear, angular): alpha rho u and alpha (x - x_p) x rho u at node `item` of a sphere box (first
    node o, width^3 nodes, k fastest), zero outside the sphere (alpha: solid_fraction); rho u = rho u0 from the
    streamed populations plus field / 2, the IB force at the node."""

    gather = make_gather(walls, storage)

    @wp.func
    def box_node_momentum(item: int, centre: wp.vec3d, radius: wp.float64, b: int, o: wp.vec3i, width: int,
                          populations: wp.array4d(dtype=population_dtype(storage)), body_force: wp.array(dtype=wp.vec3),
                          wall_lower: wp.array(dtype=wp.mat33), wall_upper: wp.array(dtype=wp.mat33),
                          field: wp.array3d(dtype=wp.vec3), nx: int, ny: int, nz: int):
        i = item / (width * width)
        j = (item / width) % width
        k = item % width
        cell = wp.vec3d(wp.float64(o[0] + i), wp.float64(o[1] + j), wp.float64(o[2] + k))
        alpha = solid_fraction(cell, centre, radius)
        linear = wp.vec3d()
        angular = wp.vec3d()
        if alpha > wp.float64(0.0):
            x = wrap_index(o[0] + i, nx)
            y = wrap_index(o[1] + j, ny)
            z = wrap_index(o[2] + k, nz)
            g = gather(populations, b, x, y, z, nx, ny, nz, wall_lower[b], wall_upper[b])
            drho, u0 = node_moments(g, body_force[b])
            mom = (1.0 + drho) * u0 + 0.5 * field[b * nx + x, y, z]
            linear = alpha * wp.vec3d(wp.float64(mom[0]), wp.float64(mom[1]), wp.float64(mom[2]))
            angular = wp.cross(cell - centre, linear)
        return linear, angular

    return box_node_momentum


@functools.cache
def sphere_sums_kernel(walls: int = 0, storage: str = "fp32"):
    """The SPHERE_SUMS values of each sphere, in float64, in a launch of their own after the last iteration; added to
    sums, which the first marker_iteration zeroed.

    Thread `item` of sphere s adds marker marker_offset[s] + item (its reaction -F_l dV_l, its torque and its share
    of the coupling moments m_c = sum 2 rho_l dV_l, s_c = sum 2 rho_l dV_l r_l, J_c = sum 2 rho_l dV_l
    (|r_l|^2 1 - r_l r_l^T) of the implicit particle update, kernels.rigid) and, with use_internal = 1, node `item`
    of the sphere's box: alpha rho u and alpha r x rho u with the IB-corrected u = u0 + f_IB/(2 rho) from the
    streamed populations (METHOD.md §2.6 (b)). Each block adds its lanes (a tile reduction) with one atomic per
    value: per-thread atomics onto one sphere's numbers serialise on a GPU.

    Kernel arguments: populations (Q, B*nx, ny, nz); body_force (B,) vec3; wall_lower, wall_upper (B,) mat33;
    force_field
    (B*nx, ny, nz) vec3 (this step's IB force, complete); sphere_position (S,) vec3d; sphere_radius (S,) float64;
    sphere_scene (S,) int32; half_width, width: the box (box_half_width, box_width); nx, ny, nz; use_internal;
    marker_position (M,) vec3, marker_force (M,) vec3, marker_volume, marker_density (M,) float32, marker_offset
    (S + 1,) int32; sums (S * SPHERE_SUMS,) float64.
    Launch: sums_launch(S, width, markers per sphere, device).
    """
    box_node_momentum = make_box_node_momentum(walls, storage)

    @wp.kernel(enable_backward=False, module="unique")
    def sphere_sums(
        populations: wp.array4d(dtype=population_dtype(storage)),
        body_force: wp.array(dtype=wp.vec3),
        wall_lower: wp.array(dtype=wp.mat33),
        wall_upper: wp.array(dtype=wp.mat33),
        force_field: wp.array3d(dtype=wp.vec3),
        sphere_position: wp.array(dtype=wp.vec3d),
        sphere_radius: wp.array(dtype=wp.float64),
        sphere_scene: wp.array(dtype=wp.int32),
        half_width: int,
        width: int,
        nx: int,
        ny: int,
        nz: int,
        use_internal: int,
        marker_position: wp.array(dtype=wp.vec3),
        marker_force: wp.array(dtype=wp.vec3),
        marker_volume: wp.array(dtype=wp.float32),
        marker_density: wp.array(dtype=wp.float32),
        marker_offset: wp.array(dtype=wp.int32),
        sums: wp.array(dtype=wp.float64),
    ):
        s, block, lane = wp.tid()
        item = block * wp.block_dim() + lane
        centre = sphere_position[s]
        acc = vec25d()
        m = marker_offset[s] + item
        if m < marker_offset[s + 1]:
            fv = marker_force[m] * marker_volume[m]
            f = wp.vec3d(wp.float64(fv[0]), wp.float64(fv[1]), wp.float64(fv[2]))
            p = marker_position[m]
            arm = wp.vec3d(wp.float64(p[0]), wp.float64(p[1]), wp.float64(p[2])) - centre
            t = wp.cross(arm, f)
            weight = wp.float64(2.0) * wp.float64(marker_density[m]) * wp.float64(marker_volume[m])
            inertia = weight * (wp.dot(arm, arm) * wp.identity(n=3, dtype=wp.float64) - wp.outer(arm, arm))
            for i in range(3):
                acc[i] = -f[i]
                acc[3 + i] = -t[i]
                acc[7 + i] = weight * arm[i]
                for j in range(3):
                    acc[10 + 3 * i + j] = inertia[i, j]
            acc[6] = weight
        if use_internal == 1 and item < width * width * width:
            linear, angular = box_node_momentum(item, centre, sphere_radius[s], sphere_scene[s],
                                                box_origin_of(centre, half_width), width, populations, body_force,
                                                wall_lower, wall_upper, force_field, nx, ny, nz)
            for a in range(3):
                acc[INTERNAL_LINEAR + a] = linear[a]
                acc[INTERNAL_ANGULAR + a] = angular[a]
        total = wp.tile_sum(wp.tile(acc), axis=1)
        wp.tile_atomic_add(sums, total, s * SPHERE_SUMS)

    return sphere_sums


@wp.func
def sphere_loads(s: int, sums: wp.array(dtype=wp.float64)):
    """The IB reaction of sphere s and its coupling moments from its sums (StepSums): (F, T, m_c, s_c, J_c)."""
    o = s * SPHERE_SUMS
    force = wp.vec3d(sums[o], sums[o + 1], sums[o + 2])
    torque = wp.vec3d(sums[o + 3], sums[o + 4], sums[o + 5])
    moment = wp.vec3d(sums[o + 7], sums[o + 8], sums[o + 9])
    inertia = wp.mat33d(sums[o + 10], sums[o + 11], sums[o + 12], sums[o + 13], sums[o + 14], sums[o + 15],
                        sums[o + 16], sums[o + 17], sums[o + 18])
    return force, torque, sums[o + 6], moment, inertia


@wp.func
def internal_momentum(s: int, sums: wp.array(dtype=wp.float64)):
    """The fluid momentum and angular momentum inside sphere s this step, from its sums (StepSums)."""
    o = s * SPHERE_SUMS
    lin = o + INTERNAL_LINEAR
    ang = o + INTERNAL_ANGULAR
    return wp.vec3d(sums[lin], sums[lin + 1], sums[lin + 2]), wp.vec3d(sums[ang], sums[ang + 1], sums[ang + 2])
