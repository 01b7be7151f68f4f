"""Sphere contacts on the device (METHOD.md §5): near-pair search, soft-sphere repulsion, implicit lubrication.

Pair search: a cell list with periodic images and a fixed-capacity pair buffer. Cells are at least one
search range wide, so every pair within range lies in neighbouring cells (27 of them, wrapped periodically
along every axis; along a wall axis the minimum image does not wrap, so no pair is found across the walls).
Pairs are written with a device-side counter; when the buffer is full the counter keeps counting, so the
host sees how many were needed and grows the buffer (overflow flag).

Forces, per particle sub-step, over the listed pairs (launch dim: the buffer capacity, threads past the
count return, so the launch is the same every step and capturable):
    repulsion_and_partners   F_1 = -k_r (h_r - h) n for h < h_r; counts each sphere's lubrication partners
    lubrication              F_1 = -zeta / (1 + zeta dt_s / m_s) v*_n n for h < h_c (linearly implicit)
with n the unit vector from sphere 1 to 2, h the surface gap, v*_n = (U*_1 - U*_2).n the predicted approach
velocity and m_s the reduced mass with each sphere's mass split over its partners (warpfibre.contacts
explains why that update is unconditionally stable). Forces accumulate per sphere with float64 atomics.
"""

import math

import warp as wp

SIX_PI = wp.constant(wp.float64(6.0 * math.pi))


@wp.func
def cell_of(p: wp.vec3d, cell_size: wp.vec3d, cells: wp.vec3i):
    """Cell coordinates of a position, wrapped into the box."""
    cx = int(wp.floor(p[0] / cell_size[0])) % cells[0]
    cy = int(wp.floor(p[1] / cell_size[1])) % cells[1]
    cz = int(wp.floor(p[2] / cell_size[2])) % cells[2]
    return wp.vec3i((cx + cells[0]) % cells[0], (cy + cells[1]) % cells[1], (cz + cells[2]) % cells[2])


@wp.func
def minimum_image(d: wp.vec3d, box: wp.vec3d, wall_axis: int):
    """The periodic image of a difference vector closest to zero (no wrap along wall_axis; -1: fully periodic)."""
    out = d
    for k in range(3):
        if k != wall_axis:
            out[k] = d[k] - box[k] * wp.round(d[k] / box[k])
    return out


@wp.kernel(enable_backward=False)
def count_cells(position: wp.array(dtype=wp.vec3d), cell_size: wp.vec3d, cells: wp.vec3i,
                sphere_cell: wp.array(dtype=wp.int32), cell_count: wp.array(dtype=wp.int32)):
    """Cell index of each sphere and the number of spheres per cell (zero cell_count first). Launch: S."""
    s = wp.tid()
    c = cell_of(position[s], cell_size, cells)
    index = (c[0] * cells[1] + c[1]) * cells[2] + c[2]
    sphere_cell[s] = index
    wp.atomic_add(cell_count, index, 1)


@wp.kernel(enable_backward=False)
def fill_cells(sphere_cell: wp.array(dtype=wp.int32), cell_start: wp.array(dtype=wp.int32),
               cell_fill: wp.array(dtype=wp.int32), cell_members: wp.array(dtype=wp.int32)):
    """Sphere indices grouped by cell (cell_start: exclusive prefix sum of the counts; zero cell_fill). Launch: S."""
    s = wp.tid()
    c = sphere_cell[s]
    slot = wp.atomic_add(cell_fill, c, 1)
    cell_members[cell_start[c] + slot] = s


@wp.kernel(enable_backward=False)
def find_pairs(position: wp.array(dtype=wp.vec3d), radius: wp.array(dtype=wp.float64),
               sphere_cell: wp.array(dtype=wp.int32), cell_start: wp.array(dtype=wp.int32),
               cell_count: wp.array(dtype=wp.int32), cell_members: wp.array(dtype=wp.int32), cells: wp.vec3i,
               box: wp.vec3d, wall_axis: int, gap_range: wp.float64, sphere_scene: wp.array(dtype=wp.int32),
               pairs: wp.array(dtype=wp.vec2i), pair_count: wp.array(dtype=wp.int32)):
    """Every pair (i < j) of one scene whose surface gap |x_j - x_i| - a_i - a_j (minimum image) is below gap_range.

    sphere_scene: (S,) scene of each sphere in a batch. The scenes share one box of coordinates and so one cell
    list; spheres of different scenes sit in the same cells but never pair.
    pairs: (capacity,) output; pair_count[0]: the number of pairs found (may exceed capacity: overflow).
    Launch: S (one thread per sphere i, looking at partners j > i in the 27 surrounding cells).
    """
    i = wp.tid()
    c = sphere_cell[i]
    cz = c % cells[2]
    cy = (c / cells[2]) % cells[1]
    cx = c / (cells[1] * cells[2])
    # with fewer than three cells along an axis the 27 offsets would visit a cell twice
    nx = wp.min(cells[0], 3)
    ny = wp.min(cells[1], 3)
    nz = wp.min(cells[2], 3)
    for a in range(nx):
        for b in range(ny):
            for e in range(nz):
                ox = (cx + a - 1 + cells[0]) % cells[0]
                oy = (cy + b - 1 + cells[1]) % cells[1]
                oz = (cz + e - 1 + cells[2]) % cells[2]
                other = (ox * cells[1] + oy) * cells[2] + oz
                for k in range(cell_start[other], cell_start[other] + cell_count[other]):
                    j = cell_members[k]
                    if j > i and sphere_scene[j] == sphere_scene[i]:
                        d = minimum_image(position[j] - position[i], box, wall_axis)
                        if wp.length(d) - radius[i] - radius[j] < gap_range:
                            slot = wp.atomic_add(pair_count, 0, 1)
                            if slot < pairs.shape[0]:
                                pairs[slot] = wp.vec2i(i, j)


@wp.func
def pair_geometry(i: int, j: int, position: wp.array(dtype=wp.vec3d), radius: wp.array(dtype=wp.float64),
                  box: wp.vec3d, wall_axis: int):
    """Unit vector n from sphere i to j (minimum image) and the surface gap h = |x_j - x_i| - a_i - a_j."""
    d = minimum_image(position[j] - position[i], box, wall_axis)
    distance = wp.length(d)
    return d / distance, distance - radius[i] - radius[j]


@wp.kernel(enable_backward=False)
def repulsion_and_partners(pairs: wp.array(dtype=wp.vec2i), pair_count: wp.array(dtype=wp.int32),
                           position: wp.array(dtype=wp.vec3d), radius: wp.array(dtype=wp.float64), box: wp.vec3d,
                           wall_axis: int, repulsion_range: wp.float64, stiffness: wp.float64,
                           lubrication_cutoff: wp.float64, repulsion_force: wp.array(dtype=wp.vec3d),
                           partners: wp.array(dtype=wp.int32)):
    """Soft-sphere repulsion of every listed pair into repulsion_force (S,) and the number of pairs of each sphere
    within the lubrication cut-off into partners (S,) (both zeroed before). Launch dim: the pair capacity."""
    p = wp.tid()
    if p >= wp.min(pair_count[0], pairs.shape[0]):
        return
    i = pairs[p][0]
    j = pairs[p][1]
    n, h = pair_geometry(i, j, position, radius, box, wall_axis)
    if h < repulsion_range:
        f = stiffness * (repulsion_range - h) * n
        wp.atomic_sub(repulsion_force, i, f)
        wp.atomic_add(repulsion_force, j, f)
    if h < lubrication_cutoff:
        wp.atomic_add(partners, i, 1)
        wp.atomic_add(partners, j, 1)


@wp.kernel(enable_backward=False)
def lubrication(pairs: wp.array(dtype=wp.vec2i), pair_count: wp.array(dtype=wp.int32),
                position: wp.array(dtype=wp.vec3d), radius: wp.array(dtype=wp.float64), box: wp.vec3d,
                wall_axis: int, velocity: wp.array(dtype=wp.vec3d), load_force: wp.array(dtype=wp.vec3d),
                repulsion_force: wp.array(dtype=wp.vec3d), mass: wp.array(dtype=wp.float64),
                partners: wp.array(dtype=wp.int32), viscosity: wp.float64, cutoff: wp.float64,
                saturation_gap: wp.float64, dt: wp.float64, contact_force: wp.array(dtype=wp.vec3d)):
    """Radial lubrication (Nguyen & Ladd) of every listed pair with h < cutoff, added to contact_force (S,).

    zeta = 6 pi mu a*^2 (1/h_e - 1/h_c), h_e = max(h, saturation_gap), a* = a_1 a_2 / (a_1 + a_2). The force is
    -zeta / (1 + zeta dt / m_s) v*_n n on sphere 1, its opposite on 2, with v*_n the approach velocity predicted
    over the sub-step from the velocities, the loads and the repulsion (mass: (S,) translational masses).
    Launch dim: the pair capacity.
    """
    p = wp.tid()
    if p >= wp.min(pair_count[0], pairs.shape[0]):
        return
    i = pairs[p][0]
    j = pairs[p][1]
    n, h = pair_geometry(i, j, position, radius, box, wall_axis)
    if h >= cutoff:
        return
    he = wp.max(h, saturation_gap)
    reduced_radius = radius[i] * radius[j] / (radius[i] + radius[j])
    zeta = SIX_PI * viscosity * reduced_radius * reduced_radius * (
        wp.float64(1.0) / he - wp.float64(1.0) / cutoff)
    split_mass = wp.float64(1.0) / (wp.float64(partners[i]) / mass[i] + wp.float64(partners[j]) / mass[j])
    ui = velocity[i] + dt * (load_force[i] + repulsion_force[i]) / mass[i]
    uj = velocity[j] + dt * (load_force[j] + repulsion_force[j]) / mass[j]
    f = zeta / (wp.float64(1.0) + zeta * dt / split_mass) * wp.dot(ui - uj, n) * n
    wp.atomic_sub(contact_force, i, f)
    wp.atomic_add(contact_force, j, f)
