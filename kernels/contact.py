"""Sphere contacts on the device (METHOD.md §5): near-pair search, soft-sphere repulsion, implicit lubrication.

Pair search: a cell list with periodic images and fixed-capacity partner slots. Cells are at least one search
range wide, so every pair within range lies in neighbouring cells (27 of them, wrapped periodically along every
axis; along a wall axis the minimum image does not wrap, so no pair is found across the walls), and each cell holds
its spheres in fixed slots (bin_spheres). Each sphere finds its own partners (find_partners; a pair is found from
both ends) into its own slots of a CSR list with a fixed stride (partner_start[i] = i slots). No pair buffer, no
counts to scan: 3 graph nodes (a zeroing of the cell counts and two launches) where the pair buffer, its cell list
and its CSR took 13. A cell or a sphere with more members than slots raises a device-side maximum, so the host sees
how many were needed and grows the slots (the overflow flag).

Per particle sub-step (inside the one-block particle kernel, kernels.particle_block) each sphere sums over its
partners
    repulsion     F_1 = -k_r (h_r - h) n for h < h_r
    lubrication   F_1 = -zeta / (1 + zeta dt_s / m_s) v*_n n for h < h_c (linearly implicit)
    cohesion      F_1 = +F(h) n for h < h_a (contacts.cohesion; not between a fibre's joined neighbours)
with n the unit vector from sphere 1 to 2, h the surface gap, v*_n = (U*_1 - U*_2).n the predicted approach
velocity (loads and repulsion of both spheres) and m_s the reduced mass with each sphere's mass split over its
lubrication partners (warpfibre.contacts explains why that update is unconditionally stable). The two spheres of a
pair compute its force with n and -n, so the pair's forces cancel exactly; no atomics, nothing to zero.

Walls: each face of a wall axis (the half-way planes at -1/2 and n - 1/2) is a partner of every sphere, with the
sphere-plane forms (the wall has infinite mass and no normal velocity): the same repulsion k_r (h_r - h), and
lubrication with a* = a (the sphere-plane limit of a_1 a_2 / (a_1 + a_2), Nguyen & Ladd 2002), zeta = 6 pi mu a^2
(1/h_e - 1/h_c), applied as -zeta / (1 + zeta dt_s / m_s) (U*.n) n with m_s the sphere's mass over its lubrication
partners, walls counted among them (so the stability bound of the pairs holds with the walls too).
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
def minimum_image(d: wp.vec3d, box: wp.vec3d, walls: int):
    """The periodic image of a difference vector closest to zero (no wrap along the axes of the wall mask)."""
    out = d
    for k in range(3):
        # the division (a float64 divide: a few dozen dependent instructions on a GPU) only for a component at
        # least half a box long; below that the rounded ratio is 0
        if ((walls >> k) & 1) == 0 and wp.float64(2.0) * wp.abs(d[k]) >= box[k]:
            out[k] = d[k] - box[k] * wp.round(d[k] / box[k])
    return out


@wp.kernel(enable_backward=False)
def bin_spheres(position: wp.array(dtype=wp.vec3d), cell_size: wp.vec3d, cells: wp.vec3i, cell_slots: int,
                sphere_scene: wp.array(dtype=wp.int32), sphere_cell: wp.array(dtype=wp.int32),
                cell_count: wp.array(dtype=wp.int32), cell_members: wp.array(dtype=wp.int32),
                most_in_cell: wp.array(dtype=wp.int32)):
    """Each sphere into a slot of its cell: sphere_cell[s] its cell c, cell_members[c cell_slots + k] for k <
    cell_count[c] (zeroed first). Every scene of a batch has its own cells (c counts from scene b's first,
    b * cells[0] cells[1] cells[2]), so a search never meets another scene's spheres. A cell with more spheres
    than slots keeps the first and raises most_in_cell[0] to its count (atomic max; only grows), for the host to
    grow the slots. Fixed slots need no scan of the counts. Launch: S."""
    s = wp.tid()
    c = cell_of(position[s], cell_size, cells)
    index = ((sphere_scene[s] * cells[0] + c[0]) * cells[1] + c[1]) * cells[2] + c[2]
    sphere_cell[s] = index
    slot = wp.atomic_add(cell_count, index, 1)
    if slot < cell_slots:
        cell_members[index * cell_slots + slot] = s
    else:
        wp.atomic_max(most_in_cell, 0, slot + 1)


@wp.func
def gap_below(squared: wp.float64, reach: wp.float64, gap: wp.float64):
    """Whether a pair at squared centre distance `squared` with radii summing to `reach` has a surface gap below
    `gap` (|d| - reach < gap, any sign of gap), without the square root."""
    limit = reach + gap
    return limit > wp.float64(0.0) and squared < limit * limit


@wp.kernel(enable_backward=False)
def find_partners(position: wp.array(dtype=wp.vec3d), radius: wp.array(dtype=wp.float64),
                  sphere_cell: wp.array(dtype=wp.int32), cell_slots: int,
                  cell_count: wp.array(dtype=wp.int32), cell_members: wp.array(dtype=wp.int32), cells: wp.vec3i,
                  box: wp.vec3d, walls: int, gap_range: wp.float64, sphere_scene: wp.array(dtype=wp.int32),
                  slots: int, degree: wp.array(dtype=wp.int32), partner: wp.array(dtype=wp.int32),
                  most: wp.array(dtype=wp.int32)):
    """Each sphere's partners: every sphere j != i of its scene whose surface gap |x_j - x_i| - a_i - a_j (minimum
    image) is below gap_range, into i's `slots` slots of partner (partner[i slots + k], k < degree[i]).

    sphere_scene: (S,) scene of each sphere in a batch: each scene has its own cells (bin_spheres), so spheres of
    different scenes, which share one box of coordinates, never meet. A pair is found from both of its
    spheres, so each thread writes only its own slots and count: no atomics, no scan, nothing to zero. A sphere
    with more partners than slots keeps the first `slots` and raises most[0] to its count (atomic max; most[0] only
    grows, and the host grows the slots when it exceeds them: the overflow flag). The cells: bin_spheres.
    Launch: S (one thread per sphere, over the 27 surrounding cells).
    """
    i = wp.tid()
    c = sphere_cell[i]
    cz = c % cells[2]
    cy = (c / cells[2]) % cells[1]
    cx = (c / (cells[1] * cells[2])) % cells[0]
    scene_first = sphere_scene[i] * cells[0]  # the scene's first x layer of cells
    # with fewer than three cells along an axis the 27 offsets would visit a cell twice
    nx = wp.min(cells[0], 3)
    ny = wp.min(cells[1], 3)
    nz = wp.min(cells[2], 3)
    found = int(0)
    first = i * slots
    for a in range(nx):
        for b in range(ny):
            for e in range(nz):
                ox = (cx + a - 1 + cells[0]) % cells[0]
                oy = (cy + b - 1 + cells[1]) % cells[1]
                oz = (cz + e - 1 + cells[2]) % cells[2]
                other = ((scene_first + ox) * cells[1] + oy) * cells[2] + oz
                for k in range(wp.min(cell_count[other], cell_slots)):
                    j = cell_members[other * cell_slots + k]
                    if j != i:
                        d = minimum_image(position[j] - position[i], box, walls)
                        if gap_below(wp.dot(d, d), radius[i] + radius[j], gap_range):
                            if found < slots:
                                partner[first + found] = j
                            found += 1
    degree[i] = wp.min(found, slots)
    if found > slots:
        wp.atomic_max(most, 0, found)


@wp.kernel(enable_backward=False)
def carry_springs(partner_start: wp.array(dtype=wp.int32), degree: wp.array(dtype=wp.int32),
                  partner: wp.array(dtype=wp.int32), old_degree: wp.array(dtype=wp.int32),
                  old_partner: wp.array(dtype=wp.int32), old_spring: wp.array(dtype=wp.vec3d),
                  spring: wp.array(dtype=wp.vec3d)):
    """The tangential springs across a rebuild of the partner lists: each new slot of sphere i takes the spring its
    partner had in i's old list (the same slots, partner_start[i] = i slots), a pair new to the list none. A pair
    in contact stays listed (the list reaches past h_r by the skin), so no contact loses its spring. Launch: S."""
    i = wp.tid()
    first = partner_start[i]
    for k in range(degree[i]):
        j = partner[first + k]
        kept = wp.vec3d()
        for m in range(old_degree[i]):
            if old_partner[first + m] == j:
                kept = old_spring[first + m]
        spring[first + k] = kept


@wp.func
def wall_gap(p: wp.vec3d, a: wp.float64, box: wp.vec3d, axis: int, side: int):
    """Surface gap of a sphere (centre p, radius a) to the wall face at -1/2 (side 0) or box[axis] - 1/2 (side 1)."""
    half = wp.float64(0.5)
    return wp.where(side == 0, p[axis] + half - a, box[axis] - half - p[axis] - a)


@wp.func
def implicit_dashpot(damping: wp.float64, stiffness: wp.float64, reduced_mass: wp.float64, dt: wp.float64):
    """The coefficient c / (1 + c dt_s / (2 m*)) of the dashpot c = 2 zeta sqrt(k_r m*) applied to the sub-step's
    start velocity: for a free pair the relative velocity then decays by the trapezoidal factor (1 - c dt_s / 2m*) /
    (1 + c dt_s / 2m*), second order in dt_s (the explicit c w made e low by about zeta omega dt_s ln(1/e))."""
    c = wp.float64(2.0) * damping * wp.sqrt(stiffness * reduced_mass)
    return c / (wp.float64(1.0) + c * dt / (wp.float64(2.0) * reduced_mass))


@wp.func
def repulsion_push(gap: wp.float64, approach: wp.float64, reduced_mass: wp.float64, repulsion_range: wp.float64,
                   stiffness: wp.float64, damping: wp.float64, dt: wp.float64):
    """The repulsion's push k_r (h_r - h) of a contact at gap h < h_r, with the dashpot implicit_dashpot on its
    approach speed where the damping ratio is above 0 (m*: the pair's reduced mass, a sphere's mass at a wall)."""
    push = stiffness * (repulsion_range - gap)
    if damping > wp.float64(0.0):
        push = push + implicit_dashpot(damping, stiffness, reduced_mass, dt) * approach
    return push


@wp.func
def wall_repulsion_and_count(p: wp.vec3d, v: wp.vec3d, m: wp.float64, a: wp.float64, box: wp.vec3d, walls: int,
                             repulsion_range: wp.float64, stiffness: wp.float64, damping: wp.float64,
                             lubrication_cutoff: wp.float64, dt: wp.float64):
    """The repulsion (spring and, with damping ratio zeta > 0, the dashpot of repulsion_and_count with m* = m: the
    wall does not move) of the wall faces of the wall mask on a sphere (centre p, velocity v, mass m, radius a), and
    how many of them are within the lubrication cut-off."""
    force = wp.vec3d()
    count = int(0)
    for axis in range(3):
        if ((walls >> axis) & 1) != 0:
            for side in range(2):
                h = wall_gap(p, a, box, axis, side)
                if h < repulsion_range:
                    # away from the face: +axis from the lower one, -axis from the upper one
                    push = repulsion_push(h, wp.where(side == 0, -v[axis], v[axis]), m, repulsion_range, stiffness,
                                          damping, dt)
                    force[axis] = force[axis] + wp.where(side == 0, push, -push)
                if h < lubrication_cutoff:
                    count += 1
    return force, count


@wp.func
def wall_lubrication(p: wp.vec3d, a: wp.float64, ui: wp.vec3d, count_i: int, mi: wp.float64, box: wp.vec3d,
                     walls: int, viscosity: wp.float64, cutoff: wp.float64, saturation_gap: wp.float64,
                     dt: wp.float64):
    """The linearly implicit sphere-plane lubrication of every wall face within the cut-off on a sphere with
    predicted velocity ui, count_i lubrication partners and mass mi: per face -zeta / (1 + zeta dt count_i / mi)
    (ui . n) n, n the outward normal towards the face, zeta = 6 pi mu a^2 (1/h_e - 1/h_c) written over one
    denominator as in lubrication_pair: num mi / (den mi + num dt count_i), num = 6 pi mu a^2 (h_c - h_e),
    den = h_e h_c."""
    force = wp.vec3d()
    for axis in range(3):
        if ((walls >> axis) & 1) != 0:
            for side in range(2):
                h = wall_gap(p, a, box, axis, side)
                if h < cutoff:
                    he = wp.max(h, saturation_gap)
                    num = SIX_PI * viscosity * a * a * (cutoff - he)
                    den = he * cutoff
                    # the approach speed towards the face: -u_axis towards the lower face, +u_axis the upper
                    approach = wp.where(side == 0, -ui[axis], ui[axis])
                    magnitude = num * mi / (den * mi + num * dt * wp.float64(count_i)) * approach
                    force[axis] = force[axis] + wp.where(side == 0, magnitude, -magnitude)
    return force


@wp.func
def pair_geometry(i: int, j: int, position: wp.array(dtype=wp.vec3d), radius: wp.array(dtype=wp.float64),
                  box: wp.vec3d, walls: int):
    """Unit vector n from sphere i to j (minimum image) and the surface gap h = |x_j - x_i| - a_i - a_j."""
    d = minimum_image(position[j] - position[i], box, walls)
    distance = wp.length(d)
    return d * (wp.float64(1.0) / distance), distance - radius[i] - radius[j]


# --- the contact force per sphere -------------------------------------------------------------------------------
# Each sphere walks its own partner list (kernels.particle_block's two contact phases per sub-step: the repulsion and
# lubrication-partner count, then the lubrication), so no atomics and no zeroed accumulators.


@wp.func
def repulsion_and_count(i: int, first: int, stride: int, partner_start: wp.array(dtype=wp.int32),
                        degree: wp.array(dtype=wp.int32), partner: wp.array(dtype=wp.int32),
                        position: wp.array(dtype=wp.vec3d), velocity: wp.array(dtype=wp.vec3d),
                        mass: wp.array(dtype=wp.float64), radius: wp.array(dtype=wp.float64), box: wp.vec3d,
                        walls: int, repulsion_range: wp.float64, stiffness: wp.float64, damping: wp.float64,
                        lubrication_cutoff: wp.float64, dt: wp.float64):
    """Sphere i's soft-sphere repulsion from its partners first, first + stride, ... of its list, and how many of
    them are within the lubrication cut-off (lubrication partners): all of them with (0, 1), a lane's share with
    (lane, wp.block_dim()). With damping ratio zeta > 0 the repulsion has a dashpot on the approach speed w,
    implicit_dashpot (m* = m_i m_j / (m_i + m_j)), for a restitution e < 1, in the sub-steps that start within h_r.

    The range tests compare squared distances (gap_below), so the square root and the reciprocal of a pair's
    distance are taken only for a pair within the repulsion range: in a quiet step none is, and this walk runs once
    per partner of every lubricated partner."""
    force = wp.vec3d()
    count = int(0)
    k = first
    while k < degree[i]:
        j = partner[partner_start[i] + k]
        d = minimum_image(position[j] - position[i], box, walls)
        squared = wp.dot(d, d)
        reach = radius[i] + radius[j]
        if gap_below(squared, reach, repulsion_range):
            distance = wp.sqrt(squared)
            h = distance - radius[i] - radius[j]
            n = d * (wp.float64(1.0) / distance)
            reduced = mass[i] * mass[j] / (mass[i] + mass[j])
            push = repulsion_push(h, wp.dot(velocity[i] - velocity[j], n), reduced, repulsion_range, stiffness,
                                  damping, dt)
            force = force - push * n
        if gap_below(squared, reach, lubrication_cutoff):
            count += 1
        k += stride
    return force, count


@wp.func
def lubrication_pair(i: int, j: int, n: wp.vec3d, h: wp.float64, ui: wp.vec3d, count_i: int, count_j: int,
                     repulsion_j: wp.vec3d, velocity_j: wp.vec3d, load_j: wp.vec3d, mi: wp.float64, mj: wp.float64,
                     radius: wp.array(dtype=wp.float64), viscosity: wp.float64, cutoff: wp.float64,
                     saturation_gap: wp.float64, dt: wp.float64):
    """The linearly implicit lubrication force on sphere i from partner j at gap h < h_c along n (i to j): ui is
    i's predicted velocity, count_i / count_j the two spheres' lubrication-partner counts (each sphere's mass is
    split over them), repulsion_j j's repulsion; velocity_j, load_j and mi, mj: j's velocity and load, the two
    translational masses (j's predicted velocity is velocity_j + dt (load_j + repulsion_j) / mj).

    With a* = a_i a_j / (a_i + a_j), zeta = 6 pi mu a*^2 (1/h_e - 1/h_c) and the split mass m_s = 1 / (c_i/m_i +
    c_j/m_j), the factor zeta / (1 + zeta dt / m_s) is written over one common denominator: num / (den + num dt c)
    with num = 6 pi mu (a_i a_j)^2 (h_c - h_e), den = (a_i + a_j)^2 h_e h_c and c = c_i/m_i + c_j/m_j, and that
    times m_i m_j: num m_i m_j / (den m_i m_j + num dt (c_i m_j + c_j m_i)).
    Two float64 divisions per pair (this one and j's predicted velocity) instead of eleven: on a GPU each is a
    chain of a few dozen dependent instructions, and in the one-block particle kernel few warps hide them."""
    he = wp.max(h, saturation_gap)
    ri = radius[i]
    rj = radius[j]
    masses = mi * mj
    num = SIX_PI * viscosity * (ri * rj) * (ri * rj) * (cutoff - he)
    den = (ri + rj) * (ri + rj) * he * cutoff
    shares = wp.float64(count_i) * mj + wp.float64(count_j) * mi
    uj = velocity_j + (dt / mj) * (load_j + repulsion_j)
    return -(num * masses) / (den * masses + num * dt * shares) * wp.dot(ui - uj, n) * n


# --- adaptive sub-steps -------------------------------------------------------------------------------------------
# The repulsion needs dt_s <= t_c / 20 (derive.contact_substeps), the rest of the particle step far fewer sub-steps
# (the lubrication is linearly implicit, stable at any dt_s). So a lattice step runs the repulsion's count only when
# a listed pair is within ContactParameters.engage_gap (h_r plus the most a gap can close in one step) at its start;
# every other step takes the fibres' own count. The count lives in a device array with one entry per scene of a batch
# (the schedule), so the choice is made on the device inside the captured step, and each scene of a batch runs the
# count it would run alone (the scenes share no pair).


@wp.func
def pair_engaged(i: int, partner_start: wp.array(dtype=wp.int32), degree: wp.array(dtype=wp.int32),
                 partner: wp.array(dtype=wp.int32), position: wp.array(dtype=wp.vec3d),
                 radius: wp.array(dtype=wp.float64), box: wp.vec3d, walls: int, engage_gap: wp.float64):
    """1 if any partner of sphere i, or a wall face, is closer than engage_gap (surface gap), else 0: a
    squared-distance test (gap_below), no square root per partner."""
    start = partner_start[i]
    found = int(0)
    for k in range(degree[i]):
        j = partner[start + k]
        d = minimum_image(position[j] - position[i], box, walls)
        if gap_below(wp.dot(d, d), radius[i] + radius[j], engage_gap):
            found = 1
    for axis in range(3):  # the wall faces are partners of every sphere
        if ((walls >> axis) & 1) != 0:
            for side in range(2):
                if wall_gap(position[i], radius[i], box, axis, side) < engage_gap:
                    found = 1
    return found


# --- the contact phases of the one-block particle kernel (kernels.particle_block) ---------------------------------


@wp.struct
class ContactSet:
    """The contact pair lists and parameters as the block kernel reads them (warpfibre.core.contacts builds it).

    partner_start, degree (S,), partner: each sphere's partners (CSR, rebuilt every few lattice steps). radius (S,);
    box, walls: the periodic box and the wall mask (bit k: walls normal to axis k, whose faces are partners of every
    sphere; 0: none). repulsion_range h_r, stiffness k_r (0: no repulsion), damping zeta of its dashpot (0: elastic);
    lubrication (0/1), viscosity mu, cutoff
    h_c, saturation_gap. Scratch per sphere: repulsion (the
    sub-step's soft-sphere force), partners_lubricated (its lubrication-partner count); force: the sub-step's
    total contact force (kept for diagnostics). engage_gap and schedule (B,): the adaptive sub-steps, per scene of a
    batch; schedule[b] ends holding the count scene b's step ran. scene (S,): each sphere's scene; scenes: B (1 for
    one scene). cohesion (0 none, 1 constant, 2 van der Waals; warpfibre.setup.derive.ContactParameters.cohesion_at),
    cohesion_force F_p, cohesion_range h_a; sphere_fibre (S,): each sphere's fibre (-1: free), read with cohesion
    only, so that the joined neighbours of a fibre do not attract (a length-1 array without). friction mu_f (0: none),
    tangential_stiffness k_t; spring (S slots,): each listed pair's tangential spring in the slot of its partner,
    torque (S,): the sub-step's contact torque (friction_loads; length-1 arrays without friction); with walls,
    wall_spring (6 S,): each sphere's spring against face 2 axis + side, and wall_velocity (6 B,): each scene's
    face velocities (the faces of the wall mask; length-1 arrays without friction or walls).
    """

    partner_start: wp.array(dtype=wp.int32)
    degree: wp.array(dtype=wp.int32)
    partner: wp.array(dtype=wp.int32)
    radius: wp.array(dtype=wp.float64)
    box: wp.vec3d
    walls: int
    repulsion_range: wp.float64
    stiffness: wp.float64
    damping: wp.float64
    lubrication: int
    viscosity: wp.float64
    cutoff: wp.float64
    saturation_gap: wp.float64
    repulsion: wp.array(dtype=wp.vec3d)
    partners_lubricated: wp.array(dtype=wp.int32)
    force: wp.array(dtype=wp.vec3d)
    engage_gap: wp.float64
    schedule: wp.array(dtype=wp.int32)
    scene: wp.array(dtype=wp.int32)
    scenes: int
    cohesion: int
    cohesion_force: wp.float64
    cohesion_range: wp.float64
    sphere_fibre: wp.array(dtype=wp.int32)
    friction: wp.float64
    tangential_stiffness: wp.float64
    spring: wp.array(dtype=wp.vec3d)
    torque: wp.array(dtype=wp.vec3d)
    wall_spring: wp.array(dtype=wp.vec3d)
    wall_velocity: wp.array(dtype=wp.vec3d)


#: contacts.cohesion's van der Waals law as ContactSet.cohesion holds it (the kernels import no host code:
#: warpfibre.setup.derive.COHESION_VAN_DER_WAALS is the same number, a test holds them equal)
COHESION_VAN_DER_WAALS = wp.constant(2)


@wp.func
def cohesion_pull(s: int, c: ContactSet, position: wp.array(dtype=wp.vec3d)):
    """The attraction on sphere s from its partners within the cohesion range h_a, joined neighbours of one fibre
    excluded: F(h) n towards each partner, F = F_p (constant law) or F_p (1/h_e^2 - 1/h_a^2) / (1/h_r^2 - 1/h_a^2)
    with h_e = max(h, h_r) (van der Waals). Like the repulsion, the two spheres of a pair compute it with n and -n:
    the pair's forces cancel exactly."""
    force = wp.vec3d()
    h_r = c.repulsion_range
    h_a = c.cohesion_range
    scale = c.cohesion_force
    if c.cohesion == COHESION_VAN_DER_WAALS:
        scale = c.cohesion_force / (wp.float64(1.0) / (h_r * h_r) - wp.float64(1.0) / (h_a * h_a))
    fibre = c.sphere_fibre[s]
    start = c.partner_start[s]
    for k in range(c.degree[s]):
        j = c.partner[start + k]
        if fibre >= 0 and c.sphere_fibre[j] == fibre and wp.abs(j - s) == 1:
            continue
        d = minimum_image(position[j] - position[s], c.box, c.walls)
        squared = wp.dot(d, d)
        if gap_below(squared, c.radius[s] + c.radius[j], h_a):
            distance = wp.sqrt(squared)
            pull = scale
            if c.cohesion == COHESION_VAN_DER_WAALS:
                he = wp.max(distance - c.radius[s] - c.radius[j], h_r)
                pull = scale * (wp.float64(1.0) / (he * he) - wp.float64(1.0) / (h_a * h_a))
            force = force + (pull / distance) * d
    return force


#: The reduced mass of the tangential motion of two touching solid spheres is 2/7 of the translational one: a
#: tangential impulse P changes the contact's slip velocity by P (1/m_1 + 1/m_2) (1 + a^2 / k^2), k^2 = (2/5) a^2.
TANGENTIAL_MASS_RATIO = wp.constant(wp.float64(2.0 / 7.0))


@wp.func
def coulomb_spring(xi: wp.vec3d, slip: wp.vec3d, push: wp.float64, tangential_mass: wp.float64, c: ContactSet,
                   dt: wp.float64):
    """(F_t, xi'): the tangential spring-dashpot force -k_t xi - c_t v_t of a contact whose spring is xi (already
    grown by the slip v_t dt), cut to the Coulomb limit mu_f max(push, 0) with the spring shortened to match
    (Cundall-Strack); c_t the restitution's dashpot with the tangential mass."""
    dashpot = wp.float64(0.0)
    if c.damping > wp.float64(0.0):
        dashpot = implicit_dashpot(c.damping, c.tangential_stiffness, tangential_mass, dt)
    f_t = -c.tangential_stiffness * xi - dashpot * slip
    limit = c.friction * wp.max(push, wp.float64(0.0))
    magnitude = wp.length(f_t)
    if magnitude > limit:
        f_t = f_t * (limit / magnitude)
        xi = -(f_t + dashpot * slip) * (wp.float64(1.0) / c.tangential_stiffness)
    return f_t, xi


@wp.func
def wall_friction(s: int, c: ContactSet, position: wp.array(dtype=wp.vec3d), velocity: wp.array(dtype=wp.vec3d),
                  angular_velocity: wp.array(dtype=wp.vec3d), mass: wp.array(dtype=wp.float64), dt: wp.float64):
    """friction_loads' law against each wall face of the wall mask within h_r: the wall of infinite mass moving at
    its face velocity (m* = m, m_t = (2/7) m), the contact point on the face (lever a + h), the spring in
    c.wall_spring[6 s + 2 axis + side]."""
    force = wp.vec3d()
    torque = wp.vec3d()
    m = mass[s]
    a = c.radius[s]
    scene_faces = c.scene[s] * 6
    for axis in range(3):
        if ((c.walls >> axis) & 1) != 0:
            for side in range(2):
                face = 2 * axis + side
                h = wall_gap(position[s], a, c.box, axis, side)
                if h >= c.repulsion_range:
                    c.wall_spring[6 * s + face] = wp.vec3d()
                    continue
                n = wp.vec3d()
                n[axis] = wp.where(side == 0, wp.float64(-1.0), wp.float64(1.0))  # towards the face
                relative = velocity[s] - c.wall_velocity[scene_faces + face]
                push = repulsion_push(h, wp.dot(relative, n), m, c.repulsion_range, c.stiffness, c.damping, dt)
                lever = a + h
                slip = relative + wp.cross(lever * angular_velocity[s], n)
                slip = slip - wp.dot(slip, n) * n
                xi = c.wall_spring[6 * s + face]
                xi = xi - wp.dot(xi, n) * n + dt * slip  # (the face's normal never turns)
                f_t, xi = coulomb_spring(xi, slip, push, TANGENTIAL_MASS_RATIO * m, c, dt)
                c.wall_spring[6 * s + face] = xi
                force = force + f_t
                torque = torque + lever * wp.cross(n, f_t)
    return force, torque


@wp.func
def friction_loads(s: int, c: ContactSet, position: wp.array(dtype=wp.vec3d), velocity: wp.array(dtype=wp.vec3d),
                   angular_velocity: wp.array(dtype=wp.vec3d), mass: wp.array(dtype=wp.float64), dt: wp.float64):
    """The tangential contact force and its torque on sphere s from its partners within the repulsion range h_r
    (Cundall & Strack 1979). The slip velocity at the contact v_t is the relative surface velocity U_s - U_j +
    (r_s Omega_s + r_j Omega_j) x n less its normal part, r_s = |d| a_s / (a_s + a_j) the lever to the contact
    point. The pair's spring xi (kept in s's slot of the partner), turned into the present tangent plane at its
    length, grows by v_t dt; F_t = -k_t xi - c_t v_t, c_t the dashpot of the restitution's damping ratio with m_t =
    (2/7) m*, and where |F_t| exceeds mu_f F_n (F_n the repulsion's push, not below 0) it slides: F_t is cut to
    mu_f F_n and the spring to the length that gives it. The torque r_s n x F_t. A pair leaving h_r forgets its
    spring. The two spheres of a pair compute mirrored values (n and -n, xi and -xi), so forces cancel exactly and
    the torques conserve angular momentum (the levers sum to the distance). The wall faces: wall_friction."""
    force = wp.vec3d()
    torque = wp.vec3d()
    h_r = c.repulsion_range
    start = c.partner_start[s]
    for k in range(c.degree[s]):
        j = c.partner[start + k]
        d = minimum_image(position[j] - position[s], c.box, c.walls)
        squared = wp.dot(d, d)
        if not gap_below(squared, c.radius[s] + c.radius[j], h_r):
            c.spring[start + k] = wp.vec3d()
            continue
        distance = wp.sqrt(squared)
        n = d * (wp.float64(1.0) / distance)
        reduced = mass[s] * mass[j] / (mass[s] + mass[j])
        relative = velocity[s] - velocity[j]
        push = repulsion_push(distance - c.radius[s] - c.radius[j], wp.dot(relative, n), reduced, h_r, c.stiffness,
                              c.damping, dt)
        # the contact point divides the line of centres in the ratio of the radii: levers that sum to the distance,
        # so that the pair's torques conserve angular momentum whatever the gap
        lever = distance / (c.radius[s] + c.radius[j])
        slip = relative + wp.cross((lever * c.radius[s]) * angular_velocity[s]
                                   + (lever * c.radius[j]) * angular_velocity[j], n)
        slip = slip - wp.dot(slip, n) * n
        xi = c.spring[start + k]
        length = wp.length(xi)
        xi = xi - wp.dot(xi, n) * n
        turned = wp.length(xi)
        if turned > wp.float64(0.0):
            xi = xi * (length / turned)
        xi = xi + dt * slip
        f_t, xi = coulomb_spring(xi, slip, push, TANGENTIAL_MASS_RATIO * reduced, c, dt)
        c.spring[start + k] = xi
        force = force + f_t
        torque = torque + (lever * c.radius[s]) * wp.cross(n, f_t)
    if c.walls != 0:
        wall_force, wall_torque = wall_friction(s, c, position, velocity, angular_velocity, mass, dt)
        force = force + wall_force
        torque = torque + wall_torque
    return force, torque


@wp.func
def contact_repulsion(s: int, c: ContactSet, position: wp.array(dtype=wp.vec3d), velocity: wp.array(dtype=wp.vec3d),
                      angular_velocity: wp.array(dtype=wp.vec3d), mass: wp.array(dtype=wp.float64), dt: wp.float64):
    """Sphere s's soft-sphere repulsion (with the cohesion and the friction, if any: the forces of the sub-step's
    start state; the friction's torque into c.torque) and lubrication-partner count into the scratch of c (the
    dashpots, if any, from the start velocities of the sub-step of length dt)."""
    lub_cutoff = wp.where(c.lubrication != 0, c.cutoff, wp.float64(-1.0))
    force, count = repulsion_and_count(s, 0, 1, c.partner_start, c.degree, c.partner, position, velocity, mass,
                                       c.radius, c.box, c.walls, c.repulsion_range, c.stiffness, c.damping,
                                       lub_cutoff, dt)
    if c.walls != 0:
        wall_force, wall_count = wall_repulsion_and_count(position[s], velocity[s], mass[s], c.radius[s], c.box,
                                                          c.walls, c.repulsion_range, c.stiffness, c.damping,
                                                          lub_cutoff, dt)
        force = force + wall_force
        count += wall_count
    if c.cohesion != 0:
        force = force + cohesion_pull(s, c, position)
    if c.friction > wp.float64(0.0):
        tangential, torque = friction_loads(s, c, position, velocity, angular_velocity, mass, dt)
        force = force + tangential
        c.torque[s] = torque
    c.repulsion[s] = force
    c.partners_lubricated[s] = count


@wp.func
def contact_total(s: int, c: ContactSet, position: wp.array(dtype=wp.vec3d), velocity: wp.array(dtype=wp.vec3d),
                  load_force: wp.array(dtype=wp.vec3d), mass: wp.array(dtype=wp.float64), dt: wp.float64):
    """Repulsion plus linearly implicit lubrication on sphere s (kernels.contact's module docstring), from the
    scratch contact_repulsion filled for every sphere; into c.force."""
    repulsion_i = c.repulsion[s]
    count_i = c.partners_lubricated[s]
    lub = wp.vec3d()
    if c.lubrication != 0 and count_i > 0:
        ui = velocity[s] + (dt / mass[s]) * (load_force[s] + repulsion_i)
        start = c.partner_start[s]
        for k in range(c.degree[s]):
            j = c.partner[start + k]
            n, h = pair_geometry(s, j, position, c.radius, c.box, c.walls)
            if h < c.cutoff:
                lub = lub + lubrication_pair(s, j, n, h, ui, count_i, c.partners_lubricated[j], c.repulsion[j],
                                             velocity[j], load_force[j], mass[s], mass[j], c.radius, c.viscosity,
                                             c.cutoff, c.saturation_gap, dt)
        if c.walls != 0:
            lub = lub + wall_lubrication(position[s], c.radius[s], ui, count_i, mass[s], c.box, c.walls, c.viscosity,
                                         c.cutoff, c.saturation_gap, dt)
    c.force[s] = repulsion_i + lub
