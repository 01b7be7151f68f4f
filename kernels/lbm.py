"""Fused pull stream-collide for D3Q19, and the kernels that share its streaming rule.

Layout: populations are float32 arrays shaped (Q, B*nx, ny, nz): B scenes of nx*ny*nz nodes side by
side along x (DESIGN.md principle 5), z fastest. Launches are 4-D over (B, nx, ny, nz), so a node
knows its scene without an integer division; per-scene run-time numbers (relaxation rates, body
force, wall velocities) are arrays indexed by scene, so a sweep over them never recompiles.

Each buffer holds post-collision populations. A step pulls f_i(x) from x - c_i of the source buffer
(streaming, with the half-way walls: kernels.grid.make_gather), collides, and writes the destination buffer at
x.

Kernels are built by cached factories keyed by the scene's structure (wall axis, force field, linear
forcing), so a fully periodic scene compiles no wall code, a scene without a force field never reads one, and
only a turbulence scene computes the linear force and its block reductions (kernels.forcing).
"""

import functools
from typing import Any

import warp as wp

from .forcing import STATISTICS_SUMS, add_linear_force, reduce_step_sums, vec8d
from .grid import make_gather
from .lattice import VELOCITIES, WEIGHTS, Q, collide_trt, equilibrium_deviation, node_moments
from .near import NearSet, brick_node, is_near
from .storage import (
    dither_words,
    make_dithered_store,
    make_population_access,
    next_dither_word,
    population_dtype,
    rounds_stochastically,
)


def make_node_force(has_force_field: bool):
    @wp.func
    def node_force(force_field: wp.array3d(dtype=wp.vec3), body_force: wp.vec3, xg: int, y: int, z: int):
        f = body_force
        if wp.static(has_force_field):
            f = f + force_field[xg, y, z]
        return f

    return node_force


@functools.cache
def stream_collide_kernel(walls: int, has_force_field: bool, linear_forcing: bool = False,
                          reduce_sums: bool = True, region: str = "all", storage: str = "fp32"):
    """The fused stream-collide kernel for one scene structure (reduce_sums: with linear forcing, also sum this
    step's drho, rho u and rho |u|^2 for the forcing update; the steps between updates run the kernel without).

    region: "all" every node; "far" every node outside the near bricks of `near` (kernels.near), reading no force
    field (the IB force is zero there); "near" the listed bricks of `near`, launch dim (capacity, BRICK_NODES) with
    block_dim BRICK_NODES on a GPU, so that a block is one brick of one scene for the forcing sums. A node's update
    is the same code in every region; the step counter counts in "all" and "near".
    storage: how src and dst store the populations (kernels.storage); the node's arithmetic is float32 in every one.

    Kernel arguments:
        src, dst: populations (Q, B*nx, ny, nz) of population_dtype(storage), deviations from the weights; read /
            written.
        force_field: per-node force density (B*nx, ny, nz) vec3; read only if has_force_field.
        omega_plus, omega_minus: (B,) float32 even / odd relaxation rates (BGK: equal).
        body_force: (B,) vec3 uniform force density per scene.
        walls: the wall mask (kernels.grid.make_gather); wall_lower, wall_upper: (B,) mat33, row k the velocity of
            the face at -1/2 / n_k - 1/2 normal to axis k.
        forcing_state: (B, kernels.forcing.FORCING_STATE) float64, the coefficient and mean of the linear force;
            read only with linear_forcing.
        step_sums: (B * kernels.forcing.STEP_SUMS,) float64, this step's sums for kernels.forcing.update_forcing;
            accumulated only with linear_forcing and reduce_sums (then launch with a block size that divides
            nx*ny*nz).
        step_counter: (1,) int32, incremented once per launch (the device-side step count).
        dither_seed: (2,) int32, the seeds of the stochastic rounding of 16-bit storage: a step reads slot parity
            (Fluid.phase: which buffer is the source) and writes the next step's seed into the other slot, so no
            thread reads what this launch writes. Unused in fp32.
        nx, ny, nz: nodes of one scene.
        near: kernels.near.NearSet, read in the "far" and "near" regions only.
    Launch dim: (B, nx, ny, nz); "near": (capacity, BRICK_NODES).
    """
    if region not in ("all", "far", "near"):
        raise ValueError(f"region = {region!r}: must be 'all', 'far' or 'near'")
    gather = make_gather(walls, storage)
    store = make_dithered_store(storage)
    stochastic = rounds_stochastically(storage)
    populations = wp.array4d(dtype=population_dtype(storage))
    node_force = make_node_force(has_force_field and region != "far")

    @wp.func
    def node_state(src: populations, force_field: wp.array3d(dtype=wp.vec3),
                   body_force: wp.array(dtype=wp.vec3), wall_lower: wp.array(dtype=wp.mat33),
                   wall_upper: wp.array(dtype=wp.mat33), forcing_state: wp.array2d(dtype=wp.float64), b: int, x: int,
                   y: int, z: int, nx: int, ny: int, nz: int):
        """The streamed populations of node (x, y, z) of scene b, drho, the shifted velocity and the total force."""
        g = gather(src, b, x, y, z, nx, ny, nz, wall_lower[b], wall_upper[b])
        force = node_force(force_field, body_force[b], b * nx + x, y, z)
        drho, u = node_moments(g, force)
        if wp.static(linear_forcing):
            u, force = add_linear_force(drho, u, force, forcing_state, b)
        return g, drho, u, force

    @wp.func
    def collide_and_store(g: Any, drho: float, u: wp.vec3, force: wp.vec3, omega_plus: float, omega_minus: float,
                          dst: populations, xg: int, x: int, y: int, z: int, ny: int, nz: int, seed: int):
        out = collide_trt(g, drho, u, force, omega_plus, omega_minus)
        if wp.static(stochastic):
            # one random stream per node of its scene (the same in a batch as alone), a new one every step
            word = dither_words(seed, (x * ny + y) * nz + z)
            for i in range(Q):
                store(dst, i, xg, y, z, out[i], word)
                word = next_dither_word(word)
        else:
            for i in range(Q):
                store(dst, i, xg, y, z, out[i], wp.uint32(0))

    @wp.kernel(enable_backward=False, module="unique")
    def stream_collide(src: populations, dst: populations,
                       force_field: wp.array3d(dtype=wp.vec3), omega_plus: wp.array(dtype=wp.float32),
                       omega_minus: wp.array(dtype=wp.float32), body_force: wp.array(dtype=wp.vec3),
                       wall_lower: wp.array(dtype=wp.mat33), wall_upper: wp.array(dtype=wp.mat33),
                       forcing_state: wp.array2d(dtype=wp.float64), step_sums: wp.array(dtype=wp.float64),
                       step_counter: wp.array(dtype=wp.int32), dither_seed: wp.array(dtype=wp.int32), parity: int,
                       nx: int, ny: int, nz: int, near: NearSet):
        seed = int(0)
        if wp.static(stochastic):
            seed = dither_seed[parity]
        if wp.static(region == "all"):
            b, x, y, z = wp.tid()
            g, drho, u, force = node_state(src, force_field, body_force, wall_lower, wall_upper, forcing_state, b,
                                           x, y, z, nx, ny, nz)
            if wp.static(linear_forcing and reduce_sums):  # before the stores: cheaper (kernels.forcing)
                reduce_step_sums(drho, u, step_sums, b)
            collide_and_store(g, drho, u, force, omega_plus[b], omega_minus[b], dst, b * nx + x, x, y, z, ny, nz,
                              seed)
            if b == 0 and x == 0 and y == 0 and z == 0:
                step_counter[0] = step_counter[0] + 1
                if wp.static(stochastic):
                    dither_seed[1 - parity] = seed + 1
        else:
            if wp.static(region == "far"):
                b, x, y, z = wp.tid()
                active = not is_near(b, x, y, z, near)
            else:
                slot, lane = wp.tid()
                if slot == 0 and lane == 0:
                    step_counter[0] = step_counter[0] + 1
                    if wp.static(stochastic):
                        dither_seed[1 - parity] = seed + 1
                if slot >= near.count[0]:  # past the list: the whole block (one slot) leaves, reduction and all
                    return
                b, x, y, z, active = brick_node(slot, lane, near, nx, ny, nz)
            # a node outside this region adds zeros to the block's forcing sums (every thread of a block reduces)
            drho = float(0.0)
            u = wp.vec3()
            if active:
                g, drho_node, u_node, force = node_state(src, force_field, body_force, wall_lower, wall_upper,
                                                         forcing_state, b, x, y, z, nx, ny, nz)
                drho = drho_node
                u = u_node
                collide_and_store(g, drho_node, u_node, force, omega_plus[b], omega_minus[b], dst, b * nx + x, x, y,
                                  z, ny, nz, seed)
            if wp.static(linear_forcing and reduce_sums):
                reduce_step_sums(drho, u, step_sums, b)

    return stream_collide


@functools.cache
def moments_kernel(walls: int, has_force_field: bool, storage: str = "fp32"):
    """Density and shifted velocity of every node from the pre-collision (streamed) populations.

    Same arguments as stream_collide_kernel, with density (B*nx, ny, nz) float32 and velocity
    (B*nx, ny, nz) vec3 as outputs instead of dst and the relaxation rates.
    """
    gather = make_gather(walls, storage)
    node_force = make_node_force(has_force_field)

    @wp.kernel(enable_backward=False, module="unique")
    def moments(src: wp.array4d(dtype=population_dtype(storage)), force_field: wp.array3d(dtype=wp.vec3),
                body_force: wp.array(dtype=wp.vec3), wall_lower: wp.array(dtype=wp.mat33),
                wall_upper: wp.array(dtype=wp.mat33), nx: int, ny: int, nz: int,
                density: wp.array3d(dtype=wp.float32), velocity: wp.array3d(dtype=wp.vec3)):
        b, x, y, z = wp.tid()
        xg = b * nx + x
        g = gather(src, b, x, y, z, nx, ny, nz, wall_lower[b], wall_upper[b])
        drho, u = node_moments(g, node_force(force_field, body_force[b], xg, y, z))
        density[xg, y, z] = 1.0 + drho
        velocity[xg, y, z] = u

    return moments


@functools.cache
def statistics_kernel(walls: int, has_force_field: bool, linear_forcing: bool, storage: str = "fp32"):
    """A pass over the current populations that sums, per scene: drho, rho u, rho u_i^2 and the squared
    strain rate S:S from the non-equilibrium stress (METHOD.md §6.4):

        S = -(3 omega+ / (2 rho)) [sum_i c_i c_i (f_i - f_i^eq) + (F u + u F) / 2],

    with the pre-collision populations, the shifted velocity and the total force (linear forcing included, with the
    coefficient and mean the next step will use): the state is read exactly as the next step reads it.

    The non-equilibrium estimate carries a bias from the odd non-equilibrium moments streamed into the stress: it
    grows with the TRT magic parameter and as tau approaches 1/2 (measured at tau = 0.512, 32^3, a smooth random
    field: +40 % at Lambda = 3/16, +7 % with BGK), so it is reported beside the estimate from velocity gradients
    (kernels.forcing.strain_square_sums over the velocity written here) and the energy budget.

    Kernel arguments: src (Q, B*nx, ny, nz); force_field; body_force, wall_lower, wall_upper, omega_plus (B,);
    forcing_state (B, FORCING_STATE); nx, ny, nz; sums (B * STATISTICS_SUMS,) float64, accumulated (zero it first);
    velocity (B*nx, ny, nz) vec3, written: the shifted velocity (linear force included).
    Launch dim: (B, nx, ny, nz) with a block size that divides nx*ny*nz.
    """
    gather = make_gather(walls, storage)
    node_force = make_node_force(has_force_field)

    @wp.kernel(enable_backward=False, module="unique")
    def turbulence_statistics(src: wp.array4d(dtype=population_dtype(storage)), force_field: wp.array3d(dtype=wp.vec3),
                              body_force: wp.array(dtype=wp.vec3), wall_lower: wp.array(dtype=wp.mat33),
                              wall_upper: wp.array(dtype=wp.mat33), omega_plus: wp.array(dtype=wp.float32),
                              forcing_state: wp.array2d(dtype=wp.float64), nx: int, ny: int, nz: int,
                              sums: wp.array(dtype=wp.float64), velocity: wp.array3d(dtype=wp.vec3)):
        b, x, y, z = wp.tid()
        xg = b * nx + x
        g = gather(src, b, x, y, z, nx, ny, nz, wall_lower[b], wall_upper[b])
        force = node_force(force_field, body_force[b], xg, y, z)
        drho, u = node_moments(g, force)
        if wp.static(linear_forcing):
            u, force = add_linear_force(drho, u, force, forcing_state, b)
        velocity[xg, y, z] = u
        rho = 1.0 + drho
        # second moment of the populations minus its equilibrium part drho/3 I + rho u u
        pi = wp.mat33(0.0)
        for i in range(Q):
            c = wp.vec3(float(wp.static(VELOCITIES[i][0])), float(wp.static(VELOCITIES[i][1])),
                        float(wp.static(VELOCITIES[i][2])))
            pi += g[i] * wp.outer(c, c)
        neq = pi - (drho / 3.0) * wp.identity(3, dtype=float) - rho * wp.outer(u, u)
        neq += 0.5 * (wp.outer(force, u) + wp.outer(u, force))
        strain = (-1.5 * omega_plus[b] / rho) * neq
        ss = wp.float64(wp.ddot(strain, strain))
        rd = wp.float64(rho)
        ud = wp.vec3d(wp.float64(u[0]), wp.float64(u[1]), wp.float64(u[2]))
        values = vec8d(wp.float64(drho), rd * ud[0], rd * ud[1], rd * ud[2],
                       rd * ud[0] * ud[0], rd * ud[1] * ud[1], rd * ud[2] * ud[2], ss)
        total = wp.tile_sum(wp.tile(values), axis=1)
        wp.tile_atomic_add(sums, total, b * STATISTICS_SUMS)

    return turbulence_statistics


@functools.cache
def equilibrium_init_kernel(has_force_field: bool, storage: str = "fp32"):
    """Fill a population buffer with the equilibrium of given density and velocity fields.

    The stored populations carry the momentum rho u - F/2, so that the shifted velocity of the first
    step equals the requested u (METHOD.md §1.3). Writes at x directly: the buffer is read by the
    next step's pull as post-collision populations, and equilibrium is invariant under collision.
    Launch dim: (B, nx, ny, nz).
    """
    node_force = make_node_force(has_force_field)
    _, store = make_population_access(storage)

    @wp.kernel(enable_backward=False, module="unique")
    def equilibrium_init(density: wp.array3d(dtype=wp.float32), velocity: wp.array3d(dtype=wp.vec3),
                         force_field: wp.array3d(dtype=wp.vec3), body_force: wp.array(dtype=wp.vec3), nx: int,
                         dst: wp.array4d(dtype=population_dtype(storage))):
        b, x, y, z = wp.tid()
        xg = b * nx + x
        rho = density[xg, y, z]
        u = velocity[xg, y, z] - 0.5 * node_force(force_field, body_force[b], xg, y, z) / rho
        for i in range(Q):
            c = wp.vec3(float(wp.static(VELOCITIES[i][0])), float(wp.static(VELOCITIES[i][1])),
                        float(wp.static(VELOCITIES[i][2])))
            store(dst, i, xg, y, z, equilibrium_deviation(float(wp.static(WEIGHTS[i])), c, rho - 1.0, u))

    return equilibrium_init


@functools.cache
def shift_equilibrium_kernel(storage: str = "fp32"):
    """The kernel shift_equilibrium below for one storage format (kernels.storage)."""
    load, store = make_population_access(storage)

    @wp.kernel(enable_backward=False, module="unique")
    def shift_equilibrium(density_old: wp.array3d(dtype=wp.float32), velocity_old: wp.array3d(dtype=wp.vec3),
                          density_new: wp.array3d(dtype=wp.float32), velocity_new: wp.array3d(dtype=wp.vec3),
                          nx: int, ny: int, nz: int, populations: wp.array4d(dtype=population_dtype(storage))):
        """Move every node's equilibrium from (rho, u)_old to (rho, u)_new and keep its non-equilibrium part, in a fully
        periodic lattice: f_i(x) += f_i^eq(new) - f_i^eq(old) for the populations x will pull next step.

        The fields are those of the streamed populations (Fluid.moments), while the buffer holds post-collision
        populations before streaming: the change for direction i at x goes to the buffer at x - c_i, which is where x
        pulls it from. (Adding it at x itself would shift each direction's share by one cell, a scramble of the
        shortest waves that grows over repeated changes.) Launch dim: (B, nx, ny, nz).
        """
        b, x, y, z = wp.tid()
        xg = b * nx + x
        ro = density_old[xg, y, z] - 1.0
        rn = density_new[xg, y, z] - 1.0
        uo = velocity_old[xg, y, z]
        un = velocity_new[xg, y, z]
        for i in range(Q):
            cx = wp.static(VELOCITIES[i][0])
            cy = wp.static(VELOCITIES[i][1])
            cz = wp.static(VELOCITIES[i][2])
            c = wp.vec3(float(cx), float(cy), float(cz))
            w = float(wp.static(WEIGHTS[i]))
            sx = b * nx + (x - cx + nx) % nx
            sy = (y - cy + ny) % ny
            sz = (z - cz + nz) % nz
            shift = equilibrium_deviation(w, c, rn, un) - equilibrium_deviation(w, c, ro, uo)
            store(populations, i, sx, sy, sz, load(populations, i, sx, sy, sz) + shift)

    return shift_equilibrium


@wp.kernel(enable_backward=False)
def field_totals(density: wp.array3d(dtype=wp.float32), velocity: wp.array3d(dtype=wp.vec3), nx: int,
                 totals: wp.array2d(dtype=wp.float64), speed_max: wp.array(dtype=wp.float32),
                 nonfinite: wp.array(dtype=wp.int32), density_min: wp.array(dtype=wp.float32),
                 density_max: wp.array(dtype=wp.float32)):
    """Per-scene float64 sums of mass, momentum and kinetic energy, the largest speed, non-finite count, and the
    density range of the finite nodes.

    One thread per (b, x, z) walks y, so neighbouring threads read neighbouring addresses.
    totals: (B, 5) float64 accumulated (mass, px, py, pz, kinetic energy); zero it first.
    speed_max: (B,) float32, atomic max of |u|; nonfinite: (B,) int32 count of non-finite nodes.
    density_min, density_max: (B,) float32 atomic min / max of rho; fill them with +inf / -inf first.
    Launch dim: (B, nx, nz).
    """
    b, x, z = wp.tid()
    xg = b * nx + x
    mass = wp.float64(0.0)
    px = wp.float64(0.0)
    py = wp.float64(0.0)
    pz = wp.float64(0.0)
    energy = wp.float64(0.0)
    vmax = float(0.0)
    rmin = float(1.0e30)
    rmax = float(-1.0e30)
    bad = int(0)
    for y in range(density.shape[1]):
        rho = density[xg, y, z]
        u = velocity[xg, y, z]
        speed2 = wp.dot(u, u)
        if wp.isfinite(rho) and wp.isfinite(speed2):
            r = wp.float64(rho)
            mass += r
            px += r * wp.float64(u[0])
            py += r * wp.float64(u[1])
            pz += r * wp.float64(u[2])
            energy += wp.float64(0.5) * r * wp.float64(speed2)
            vmax = wp.max(vmax, wp.sqrt(speed2))
            rmin = wp.min(rmin, rho)
            rmax = wp.max(rmax, rho)
        else:
            bad += 1
    wp.atomic_add(totals, b, 0, mass)
    wp.atomic_add(totals, b, 1, px)
    wp.atomic_add(totals, b, 2, py)
    wp.atomic_add(totals, b, 3, pz)
    wp.atomic_add(totals, b, 4, energy)
    wp.atomic_max(speed_max, b, vmax)
    wp.atomic_min(density_min, b, rmin)
    wp.atomic_max(density_max, b, rmax)
    if bad > 0:
        wp.atomic_add(nonfinite, b, bad)
