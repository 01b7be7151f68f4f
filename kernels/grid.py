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
from .storage import make_dithered_store, make_population_access, next_dither_word, population_dtype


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


#: How a buffer holds a lattice's populations between steps (Fluid: two-buffer streaming keeps "pull"; in-place
#: streaming alternates "swapped" and "local"):
#:   pull      slot i of node x: the post-collision f*_i(x); a step pulls f_i(x) from x - c_i
#:   swapped   slot opp(i) of node x: f*_i(x) (in-place, after its local step); pulled like "pull", slots swapped
#:   local     slot i of node x: the pre-collision f_i(x), streamed and bounced back already (in-place, after its
#:             pull step)
LAYOUTS = ("pull", "swapped", "local")


def _make_links(walls: int, storage: str, scatter: bool, layout: str = "pull"):
    """The walk over a node's 19 links that streaming and the half-way walls share (make_gather, make_scatter).

    The gather looks at each direction's source x - c_i; the scatter at its target x + c_i, which is the source of the
    opposite direction, so it walks the signed directions -c_i through the same code. A link beyond a face (beyond
    two or three at an edge or a corner: the mean of their velocities) comes back at the node itself in the opposite
    slot with the moving-wall term 6 w_i c . u_w of its signed direction c."""
    on = tuple(bool(walls >> k & 1) for k in range(3))
    load, _ = make_population_access(storage)
    store = make_dithered_store(storage)
    sign = -1 if scatter else 1
    swapped = layout == "swapped"  # a bool the kernels' hashes see, as they see the wall mask
    populations = wp.array4d(dtype=population_dtype(storage))

    @wp.func
    def links(a: populations, g: populations_vector, b: int, x: int, y: int, z: int, nx: int, ny: int, nz: int,
              wall_lower: wp.mat33, wall_upper: wp.mat33, word: wp.uint32):
        xg = b * nx + x
        for i in range(Q):
            cx = wp.static(sign * VELOCITIES[i][0])
            cy = wp.static(sign * VELOCITIES[i][1])
            cz = wp.static(sign * VELOCITIES[i][2])
            sx = x - cx
            sy = y - cy
            sz = z - cz
            # the faces this link can lie beyond: the lower one for c_k = +1, the upper for -1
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
            bounce = False
            if wp.static(faces > 0):  # a periodic direction compiles no wall branch at all
                bounce = crossed > 0
            if bounce:
                if wp.static(faces > 1):
                    uw = uw / float(crossed)
                moving = float(wp.static(6.0 * WEIGHTS[i])) * wp.dot(wp.vec3(float(cx), float(cy), float(cz)), uw)
                if wp.static(scatter):
                    store(a, wp.static(OPPOSITE[i]), xg, y, z, g[i] + moving, word)
                else:
                    g[i] = load(a, wp.static(i if swapped else OPPOSITE[i]), xg, y, z) + moving
            else:
                if wp.static(scatter):
                    store(a, i, b * nx + sx, sy, sz, g[i], word)
                else:
                    g[i] = load(a, wp.static(OPPOSITE[i] if swapped else i), b * nx + sx, sy, sz)
            if wp.static(scatter):
                word = next_dither_word(word)
        return g

    return links


def make_gather(walls: int, storage: str = "fp32", layout: str = "pull"):
    """Return a wp.func that gives the 19 pre-collision populations of one node (streaming + walls).

    walls: the wall mask (bit k: walls at -1/2 and n_k - 1/2 normal to axis k). Only the axes it names compile
    wall code, so a periodic lattice streams exactly as it did without walls.
    storage: how the buffer stores them (kernels.storage); the func returns float32 deviations.
    layout: how the buffer holds them (LAYOUTS): "pull" and "swapped" pull from the neighbours, "local" reads the
    node's own slots.

    The func takes the scene's face velocities as two mat33, row k the velocity of the lower / upper face normal to
    axis k. A population whose source lies beyond two or three faces at once (a diagonal link at an edge of a
    duct or a corner of a box) is bounced back from the node with the mean of those faces' velocities.
    """
    if layout not in LAYOUTS:
        raise ValueError(f"layout = {layout!r}: must be one of {', '.join(LAYOUTS)}")
    populations = wp.array4d(dtype=population_dtype(storage))
    if layout == "local":
        load, _ = make_population_access(storage)

        @wp.func
        def gather_local(src: populations, b: int, x: int, y: int, z: int, nx: int, ny: int, nz: int,
                         wall_lower: wp.mat33, wall_upper: wp.mat33):
            g = populations_vector()
            for i in range(Q):
                g[i] = load(src, i, b * nx + x, y, z)
            return g

        return gather_local
    links = _make_links(walls, storage, False, layout)

    @wp.func
    def gather(src: populations, b: int, x: int, y: int, z: int, nx: int, ny: int, nz: int, wall_lower: wp.mat33,
               wall_upper: wp.mat33):
        return links(src, populations_vector(), b, x, y, z, nx, ny, nz, wall_lower, wall_upper, wp.uint32(0))

    return gather


def make_scatter(walls: int, storage: str = "fp32"):
    """Return a wp.func scatter(dst, out, b, x, y, z, nx, ny, nz, wall_lower, wall_upper, word) that streams a node's
    post-collision populations out (in-place streaming's pull step): out[i] to slot i of x + c_i, the next step's
    pre-collision f_i there ("local" layout), or, beyond a wall, back to slot opp(i) of x with the moving-wall term.
    word: the node's first random word for 16-bit storage's stochastic rounding (kernels.storage.dither_words), one
    word per direction in order, as the two-buffer step takes them."""
    return _make_links(walls, storage, True)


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
