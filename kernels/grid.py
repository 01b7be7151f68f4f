"""Lattice helpers the fluid, immersed-boundary and near-region kernels share: periodic indices, the streaming pull
with the half-way walls, and the sphere boxes.

Populations are arrays shaped (Q, B*nx, ny, nz), float32 or 16 bits (kernels.storage): B scenes of nx*ny*nz nodes
side by side along x, z fastest (kernels.lbm). Along a wall axis a source outside [0, n) lies beyond a half-way
wall: the population is bounced back from the node itself, with the moving-wall term 6 w_i rho_w c_i . u_w
(rho_w = 1), METHOD.md §1 and Krüger et al. §5.3.
"""

import math

import warp as wp

from .lattice import OPPOSITE, VELOCITIES, WEIGHTS, Q, populations_vector
from .storage import make_population_access, population_dtype


@wp.func
def wrap_index(i: int, n: int):
    """Periodic node index for any integer i."""
    r = i % n
    return wp.where(r < 0, r + n, r)


#: The wall mask of a fully periodic lattice (bit k of a wall mask: half-way walls normal to axis k).
NO_WALLS = 0


@wp.func
def wrap_below(s: int, n: int):
    """Periodic index for s >= -1."""
    return wp.where(s < 0, s + n, s)


@wp.func
def wrap_above(s: int, n: int):
    """Periodic index for s <= n."""
    return wp.where(s >= n, s - n, s)


def make_gather(walls: int, storage: str = "fp32"):
    """Return a wp.func that pulls the 19 pre-collision populations of one node (streaming + walls).

    walls: the wall mask (bit k: walls at -1/2 and n_k - 1/2 normal to axis k). Only the axes it names compile
    wall code, so a periodic lattice streams exactly as it did without walls.
    storage: how the source buffer stores them (kernels.storage); the func returns float32 deviations.

    The func takes the scene's face velocities as two mat33, row k the velocity of the lower / upper face normal to
    axis k. A population whose source lies beyond two or three faces at once (a diagonal link at an edge of a
    duct or a corner of a box) is bounced back from the node with the mean of those faces' velocities.
    """
    on = tuple(bool(walls >> k & 1) for k in range(3))
    load, _ = make_population_access(storage)

    @wp.func
    def gather(src: wp.array4d(dtype=population_dtype(storage)), b: int, x: int, y: int, z: int, nx: int, ny: int,
               nz: int, wall_lower: wp.mat33, wall_upper: wp.mat33):
        g = populations_vector()
        xg = b * nx + x
        for i in range(Q):
            cx = wp.static(VELOCITIES[i][0])
            cy = wp.static(VELOCITIES[i][1])
            cz = wp.static(VELOCITIES[i][2])
            sx = x - cx
            sy = y - cy
            sz = z - cz
            # the faces this direction's source can lie beyond: the lower one for c_k = +1, the upper for -1
            faces = wp.static(int(on[0] and cx != 0) + int(on[1] and cy != 0) + int(on[2] and cz != 0))
            crossed = int(0)
            uw = wp.vec3(0.0)
            if wp.static(on[0] and cx == 1):
                if sx < 0:
                    crossed += 1
                    uw = uw + wall_lower[0]
            if wp.static(on[0] and cx == -1):
                if sx >= nx:
                    crossed += 1
                    uw = uw + wall_upper[0]
            if wp.static(on[1] and cy == 1):
                if sy < 0:
                    crossed += 1
                    uw = uw + wall_lower[1]
            if wp.static(on[1] and cy == -1):
                if sy >= ny:
                    crossed += 1
                    uw = uw + wall_upper[1]
            if wp.static(on[2] and cz == 1):
                if sz < 0:
                    crossed += 1
                    uw = uw + wall_lower[2]
            if wp.static(on[2] and cz == -1):
                if sz >= nz:
                    crossed += 1
                    uw = uw + wall_upper[2]
            if wp.static(cx == 1):
                sx = wrap_below(sx, nx)
            if wp.static(cx == -1):
                sx = wrap_above(sx, nx)
            if wp.static(cy == 1):
                sy = wrap_below(sy, ny)
            if wp.static(cy == -1):
                sy = wrap_above(sy, ny)
            if wp.static(cz == 1):
                sz = wrap_below(sz, nz)
            if wp.static(cz == -1):
                sz = wrap_above(sz, nz)
            if wp.static(faces > 0):
                if crossed > 0:
                    c = wp.vec3(float(cx), float(cy), float(cz))
                    if wp.static(faces > 1):
                        uw = uw / float(crossed)
                    bounced = load(src, wp.static(OPPOSITE[i]), xg, y, z)
                    g[i] = bounced + float(wp.static(6.0 * WEIGHTS[i])) * wp.dot(c, uw)
                else:
                    g[i] = load(src, i, b * nx + sx, sy, sz)
            else:
                g[i] = load(src, i, b * nx + sx, sy, sz)
        return g

    return gather


# ---------------------------------------------------------------------------------------------------------------
# Sphere boxes (METHOD.md §2.6).
#
# Each sphere owns a cubic box of `width` nodes around it that holds every node its markers' stencils
# touch and every node inside it: sphere_sums walks it for the fluid
# momentum inside the sphere.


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
