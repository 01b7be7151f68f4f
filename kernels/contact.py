"""Near-pair search over the spheres: a cell list with periodic images and a fixed-capacity pair buffer.

Cells are at least one search range wide, so every pair within range lies in neighbouring cells (27 of
them, wrapped periodically along every axis; across walls the wrap finds no extra pairs because the wall
axis keeps positions inside). Pairs are written with a device-side counter; when the buffer is full the
counter keeps counting, so the host sees how many were needed and grows the buffer (overflow flag).
"""

import warp as wp


@wp.func
def cell_of(p: wp.vec3d, cell_size: wp.vec3d, cells: wp.vec3i):
    """Cell coordinates of a position, wrapped into the box."""
    cx = int(wp.floor(p[0] / cell_size[0])) % cells[0]
    cy = int(wp.floor(p[1] / cell_size[1])) % cells[1]
    cz = int(wp.floor(p[2] / cell_size[2])) % cells[2]
    return wp.vec3i((cx + cells[0]) % cells[0], (cy + cells[1]) % cells[1], (cz + cells[2]) % cells[2])


@wp.func
def minimum_image(d: wp.vec3d, box: wp.vec3d):
    """The periodic image of a difference vector closest to zero."""
    return wp.vec3d(d[0] - box[0] * wp.round(d[0] / box[0]), d[1] - box[1] * wp.round(d[1] / box[1]),
                    d[2] - box[2] * wp.round(d[2] / box[2]))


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
               box: wp.vec3d, gap_range: wp.float64, pairs: wp.array(dtype=wp.vec2i),
               pair_count: wp.array(dtype=wp.int32)):
    """Every pair (i < j) whose surface gap |x_j - x_i| - a_i - a_j (minimum image) is below gap_range.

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
                    if j > i:
                        d = minimum_image(position[j] - position[i], box)
                        if wp.length(d) - radius[i] - radius[j] < gap_range:
                            slot = wp.atomic_add(pair_count, 0, 1)
                            if slot < pairs.shape[0]:
                                pairs[slot] = wp.vec2i(i, j)
