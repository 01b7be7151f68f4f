"""Lattice helpers the fluid, immersed-boundary and near-region kernels share: periodic indices, the streaming pull
with the half-way walls, and the sphere boxes.

Populations are float32 arrays shaped (Q, B*nx, ny, nz): B scenes of nx*ny*nz nodes side by side along x, z fastest
(kernels.lbm). Along a wall axis a source outside [0, n) lies beyond a half-way wall: the population is bounced back
from the node itself, with the moving-wall term 6 w_i rho_w c_i . u_w (rho_w = 1), METHOD.md §1 and Krüger et al.
§5.3.
"""

import math

import warp as wp

from .lattice import OPPOSITE, VELOCITIES, WEIGHTS, Q, populations_vector


@wp.func
def wrap_index(i: int, n: int):
    """Periodic node index for any integer i."""
    r = i % n
    return wp.where(r < 0, r + n, r)


#: The wall axis of a fully periodic lattice.
NO_WALLS = -1


@wp.func
def wrap_below(s: int, n: int):
    """Periodic index for s >= -1."""
    return wp.where(s < 0, s + n, s)


@wp.func
def wrap_above(s: int, n: int):
    """Periodic index for s <= n."""
    return wp.where(s >= n, s - n, s)


def make_gather(wall_axis: int):
    """Return a wp.func that pulls the 19 pre-collision populations of one node (streaming + walls)."""

    @wp.func
    def gather(src: wp.array4d(dtype=wp.float32), b: int, x: int, y: int, z: int, nx: int, ny: int, nz: int,
               wall_lower: wp.vec3, wall_upper: wp.vec3):
        g = populations_vector()
        xg = b * nx + x
        for i in range(Q):
            cx = wp.static(VELOCITIES[i][0])
            cy = wp.static(VELOCITIES[i][1])
            cz = wp.static(VELOCITIES[i][2])
            sx = x - cx
            sy = y - cy
            sz = z - cz
            # Which side, if any, this direction's source can cross along the wall axis:
            # +1 the lower wall (source below 0), -1 the upper wall (source at n), 0 neither.
            cw = wp.static(0 if wall_axis == NO_WALLS else VELOCITIES[i][max(wall_axis, 0)])
            crossed = False
            if wp.static(cw == 1):
                if wp.static(wall_axis == 0):
                    crossed = sx < 0
                elif wp.static(wall_axis == 1):
                    crossed = sy < 0
                else:
                    crossed = sz < 0
            if wp.static(cw == -1):
                if wp.static(wall_axis == 0):
                    crossed = sx >= nx
                elif wp.static(wall_axis == 1):
                    crossed = sy >= ny
                else:
                    crossed = sz >= nz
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
            if wp.static(cw != 0):
                if crossed:
                    c = wp.vec3(float(cx), float(cy), float(cz))
                    uw = wall_lower
                    if wp.static(cw == -1):
                        uw = wall_upper
                    g[i] = src[wp.static(OPPOSITE[i]), xg, y, z] + float(wp.static(6.0 * WEIGHTS[i])) * wp.dot(c, uw)
                else:
                    g[i] = src[i, b * nx + sx, sy, sz]
            else:
                g[i] = src[i, b * nx + sx, sy, sz]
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
