"""The near region of the immersed boundaries: the bricks of nodes where a step's IB force may be non-zero.

The fluid step of a scene with spheres splits in two launches (warpfibre.near): the far part, every node outside the
near bricks, reads no force field and has no data dependence on this step's IB work, so it runs while the IB
kernels run on a second stream; the near part, the listed bricks, runs after them with the force field. A node's
update is the same code in either part, so the split step equals the single launch (tests/test_near_region.py).

Bricks are BRICK_X x BRICK_Y x BRICK_Z = 4 x 4 x 8 nodes of one scene (z fastest, as the populations are laid out);
a scene of (nx, ny, nz) nodes has (nbx, nby, nbz) = ceil(n / brick) bricks per axis (the last one may be partial),
and brick g = ((b nbx + x / 4) nby + y / 4) nbz + z / 8 for node (x, y, z) of scene b.

A NearSet is one step's list. Its flags hold, per brick, the generation that last listed it: a brick is near in the
current generation iff flags[g] == generation[0], so a new list needs no clearing pass (begin_near_set counts the
generation up and empties the list, mark_near_bricks lists the bricks of every sphere box once).
"""

import warp as wp

from .grid import box_origin_of, wrap_index

BRICK_X = 4
BRICK_Y = 4
BRICK_Z = 8
BRICK_NODES = BRICK_X * BRICK_Y * BRICK_Z


@wp.struct
class NearSet:
    """One step's near bricks: flags (B * nbx * nby * nbz,) int32 generation stamps; generation (1,) int32; bricks
    (capacity,) int32 brick indices, the first count[0] valid; count (1,) int32; nbx, nby, nbz bricks per axis."""

    flags: wp.array(dtype=wp.int32)
    generation: wp.array(dtype=wp.int32)
    bricks: wp.array(dtype=wp.int32)
    count: wp.array(dtype=wp.int32)
    nbx: int
    nby: int
    nbz: int


@wp.func
def brick_of(b: int, x: int, y: int, z: int, near: NearSet):
    """The brick holding node (x, y, z) of scene b."""
    return ((b * near.nbx + x / BRICK_X) * near.nby + y / BRICK_Y) * near.nbz + z / BRICK_Z


@wp.func
def is_near(b: int, x: int, y: int, z: int, near: NearSet):
    """Whether node (x, y, z) of scene b lies in a listed brick of the current generation."""
    return near.flags[brick_of(b, x, y, z, near)] == near.generation[0]


@wp.func
def brick_node(slot: int, lane: int, near: NearSet, nx: int, ny: int, nz: int):
    """Node `lane` (0 .. BRICK_NODES - 1, z fastest) of listed brick `slot`: (b, x, y, z, valid); valid is False past
    the list's count or the scene's end (a partial brick)."""
    valid = slot < near.count[0]
    g = int(0)
    if valid:
        g = near.bricks[slot]
    bz = g % near.nbz
    rest = g / near.nbz
    by = rest % near.nby
    rest = rest / near.nby
    bx = rest % near.nbx
    b = rest / near.nbx
    x = bx * BRICK_X + lane / (BRICK_Y * BRICK_Z)
    y = by * BRICK_Y + (lane / BRICK_Z) % BRICK_Y
    z = bz * BRICK_Z + lane % BRICK_Z
    return b, x, y, z, valid and x < nx and y < ny and z < nz


@wp.kernel(enable_backward=False)
def begin_near_set(near: NearSet):
    """A new generation with an empty list (one thread)."""
    near.generation[0] = near.generation[0] + 1
    near.count[0] = 0


@wp.kernel(enable_backward=False)
def mark_near_bricks(sphere_position: wp.array(dtype=wp.vec3d), sphere_scene: wp.array(dtype=wp.int32),
                     half_width: int, nx: int, ny: int, nz: int, near: NearSet):
    """List every brick that meets a sphere's box (kernels.grid.box_origin_of, `width` = dim nodes per axis: the
    markers' stencils and the cells inside the sphere), each once. Launch dim (S, width, width, width): the thread
    of a box node lists its brick if the node is the first of the box or of its brick along every axis, so that one
    thread per brick and box tries, and the generation stamp (atomic exchange) keeps bricks shared by boxes single."""
    s, i, j, k = wp.tid()
    o = box_origin_of(sphere_position[s], half_width)
    x = wrap_index(o[0] + i, nx)
    y = wrap_index(o[1] + j, ny)
    z = wrap_index(o[2] + k, nz)
    if (i == 0 or x % BRICK_X == 0) and (j == 0 or y % BRICK_Y == 0) and (k == 0 or z % BRICK_Z == 0):
        g = brick_of(sphere_scene[s], x, y, z, near)
        stamp = near.generation[0]
        if wp.atomic_exch(near.flags, g, stamp) != stamp:
            slot = wp.atomic_add(near.count, 0, 1)
            if slot < near.bricks.shape[0]:  # (NearRegion.capacity bounds the count; never write past it)
                near.bricks[slot] = g
