"""Where the particles start: sphere centres from a scene, and the checks on that layout (host only, no Warp)."""

from __future__ import annotations

import math

import numpy as np

from .scene import Scene, SceneError, Spheres, wall_axes, wall_mask

#: Round-off allowed in the layout checks (lattice spacings): touching spheres (a fibre with rod_ratio = 1, a gap of
#: -2e-15 after the chain's arithmetic) and a surface exactly at the wall margin are accepted at every radius.
LAYOUT_TOLERANCE = 1e-9

#: Random sequential addition (arrangement = 'random': spheres dropped one by one where they overlap none placed)
#: jams at a volume fraction of about 0.38 (0.384 for equal spheres in 3-D), approached ever more slowly: in a
#: 64^3 box with a = 3 it took 27 tries per sphere to reach 0.30 of the excluded spheres, 118 to reach 0.34 and 288
#: to reach 0.35, past the 200 per sphere that sphere_centres makes. Above this fraction a random arrangement is
#: refused at once instead of trying for minutes.
RANDOM_PACKING_LIMIT = 0.34
#: Past what random sequential addition reaches (or where the walls make it stall early), the spheres it could not
#: place are dropped at random anyway and the overlaps relaxed away (relax_overlaps), up to this fraction of the
#: excluded spheres; denser random arrangements are refused.
RELAXED_PACKING_LIMIT = 0.5
#: Tries per sphere that random placement makes before it gives up.
RANDOM_TRIES_PER_SPHERE = 200
#: Relaxation sweeps before a random arrangement is refused.
RELAXATION_SWEEPS = 3000
#: The surface gap random placement keeps between spheres (lattice spacings): each sphere excludes a sphere of
#: radius a + GAP / 2.
RANDOM_GAP = 2.0


class NeighbourGrid:
    """Placed sphere centres binned in cells at least one exclusion distance wide, so that a new centre is tested
    against the 27 cells around it only: random placement of N spheres in O(N) tests, not O(N^2), and the tests of
    a batch of candidates vectorised (thousands of spheres in seconds). Periodic along the axes without walls
    (minimum image), not across walls.

    Args:
        box: (3,) box lengths; distance: the smallest allowed centre distance; walls: the wall axes.
    """

    def __init__(self, box: np.ndarray, distance: float, walls: tuple[int, ...] = ()):
        self.box, self.distance = np.asarray(box, float), float(distance)
        self.cells = np.maximum(1, np.floor(self.box / max(self.distance, 1e-9))).astype(int)
        self.size = self.box / self.cells
        self.periodic = np.array([axis not in walls for axis in range(3)])
        # each cell's centres in slots (-1: empty); centres >= distance apart fit at most 8 times in a cell that
        # wide, more only in the coarse cells of a box narrower than two distances (the slots grow)
        self.slots = np.full((*self.cells, 8), -1, dtype=np.int64)
        self.points = np.empty((64, 3))
        self.count = 0
        self._offsets = np.array(list(np.ndindex(3, 3, 3))) - 1  # (27, 3)

    def _cells(self, c: np.ndarray) -> np.ndarray:
        """(K, 3) cells of (K, 3) centres (nodes from -1/2: the walls' faces are cell faces)."""
        index = np.floor((c + 0.5) / self.size).astype(int)
        return np.where(self.periodic, index % self.cells, np.clip(index, 0, self.cells - 1))

    def clear(self, centres: np.ndarray) -> np.ndarray:
        """(K,) whether each of (K, 3) centres keeps the distance from every placed centre."""
        centres = np.atleast_2d(centres)
        cells = self._cells(centres)[:, None, :] + self._offsets[None]  # (K, 27, 3)
        inside = np.all(self.periodic | ((cells >= 0) & (cells < self.cells)), axis=2)
        cells = np.where(self.periodic, cells % self.cells, np.clip(cells, 0, self.cells - 1))
        near = self.slots[cells[..., 0], cells[..., 1], cells[..., 2]]  # (K, 27, slots)
        near = np.where(inside[..., None], near, -1).reshape(len(centres), -1)
        d = self.points[np.maximum(near, 0)] - centres[:, None, :]
        d = np.where(self.periodic, d - self.box * np.round(d / self.box), d)
        close = (np.einsum("kij,kij->ki", d, d) < self.distance ** 2) & (near >= 0)
        return ~close.any(axis=1)

    def clear_of(self, centres: np.ndarray) -> bool:
        """Whether all of (K, 3) centres keep the distance from every placed centre."""
        return bool(self.clear(centres).all())

    def add(self, centres: np.ndarray) -> None:
        for c in np.atleast_2d(centres):
            if self.count == len(self.points):
                self.points = np.concatenate([self.points, np.empty_like(self.points)])
            self.points[self.count] = c
            cell = tuple(self._cells(c[None])[0])
            free = np.nonzero(self.slots[cell] < 0)[0]
            if len(free) == 0:
                self.slots = np.concatenate([self.slots, np.full_like(self.slots, -1)], axis=3)
                free = np.nonzero(self.slots[cell] < 0)[0]
            self.slots[cell + (int(free[0]),)] = self.count
            self.count += 1

    def placed(self) -> np.ndarray:
        """The centres added, (N, 3)."""
        return self.points[:self.count].copy()


def check_random_packing(scene: Scene, box: np.ndarray, walls: tuple[int, ...]) -> None:
    """Refuse a random arrangement past what random sequential addition reaches (RANDOM_PACKING_LIMIT), from the
    volume fraction of the excluded spheres, N 4/3 pi (a + g/2)^3 / V (g: spheres.gap), before any sphere is placed.

    V is the volume their centres may take grown by the excluded radius: the box, with n - 2 nodes across the
    walls (the centres keep a + 2 from each wall, the excluded spheres reach a + 1 beyond them).
    """
    spec = scene.spheres
    gap = spec.gap
    excluded = spec.radius + gap / 2.0
    extent = np.array(box, float)
    for axis in walls:
        extent[axis] -= 2.0
    volume = float(np.prod(np.maximum(extent, 0.0)))
    each = 4.0 / 3.0 * math.pi * excluded ** 3
    fraction = spec.count * each / volume if volume > 0 else math.inf
    if fraction <= RELAXED_PACKING_LIMIT:
        return
    solid = spec.count * 4.0 / 3.0 * math.pi * spec.radius ** 3 / float(np.prod(box))
    most = int(RELAXED_PACKING_LIMIT * volume / each)
    key, value = ("spheres.volume_fraction", spec.volume_fraction) if spec.volume_fraction else ("spheres.count",
                                                                                                spec.count)
    raise SceneError(scene.source, key, value, f"at most {most} spheres of radius {spec.radius:g} "
                     f"in {[int(n) for n in box]} without overlap with arrangement = 'random': random placement (gap "
                     f"{gap:g} between surfaces, spheres.gap) jams near a volume fraction of 0.38 of the spheres with "
                     f"half the gap, N 4/3 pi (a + {gap / 2:g})^3 / V; past it the overlaps are relaxed apart, up to "
                     f"{RELAXED_PACKING_LIMIT:g}; "
                     f"this count ({spec.count}) makes {fraction:.3g} (solid volume fraction {solid:.3g}); lower "
                     "spheres.gap (with [contacts]) or use arrangement = 'lattice' for denser packings")


def sphere_centres(scene: Scene) -> np.ndarray:
    """Sphere centres (S, 3) from the scene: listed, on a lattice, or random without overlap (seeded)."""
    spec = scene.spheres
    box = np.array(scene.domain.shape, dtype=float)
    if spec.arrangement == "positions":
        return np.array(spec.positions, dtype=float).reshape(-1, 3)
    count = spec.count
    if count == 0:
        raise SceneError(scene.source, "spheres.count", 0, f"must be > 0 with arrangement = {spec.arrangement!r}")
    if spec.arrangement == "lattice":
        per_axis = int(math.ceil(count ** (1.0 / 3.0) - 1e-9))
        grid = np.stack(np.meshgrid(*[np.arange(per_axis)] * 3, indexing="ij"), -1).reshape(-1, 3)[:count]
        return (grid + 0.5) * box / per_axis - 0.5
    rng = np.random.default_rng(scene.run.seed)
    walls = wall_axes(scene.domain.walls)
    low, high = np.zeros(3) - 0.5, box - 0.5
    for axis in walls:
        low[axis] += spec.radius + 2.0
        high[axis] -= spec.radius + 2.0
    check_random_packing(scene, box, walls)
    grid = NeighbourGrid(box, 2 * spec.radius + spec.gap, walls)
    tries, batch = 0, 256
    while tries < RANDOM_TRIES_PER_SPHERE * count:
        candidates = rng.uniform(low, high, (batch, 3))
        tries += batch
        # the batch against the placed centres at once, then each survivor against those the batch placed before it
        for c in candidates[grid.clear(candidates)]:
            if grid.clear_of(c):
                grid.add(c)
                if grid.count == count:
                    return grid.placed()
    # random sequential addition stalled: drop the rest anywhere and push the overlaps apart
    dropped = np.concatenate([grid.placed(), rng.uniform(low, high, (count - grid.count, 3))])
    relaxed, sweeps = relax_overlaps(dropped, 2 * spec.radius + spec.gap, box, wall_mask(walls), low, high)
    if relaxed is not None:
        return relaxed
    reached = grid.count * 4.0 / 3.0 * math.pi * spec.radius ** 3 / float(np.prod(box))
    key, value = ("spheres.volume_fraction", spec.volume_fraction) if spec.volume_fraction else ("spheres.count",
                                                                                                count)
    raise SceneError(scene.source, key, value, f"must fit in the box without overlap: only {grid.count} of "
                     f"{count} spheres of radius {spec.radius} found room (gap {spec.gap:g}) in "
                     f"{RANDOM_TRIES_PER_SPHERE * count} tries, a volume fraction of {reached:.3g}, and "
                     f"{sweeps} sweeps of relaxation left overlaps")


def relax_overlaps(centres: np.ndarray, reach: float, box: np.ndarray, walls: int, low: np.ndarray,
                   high: np.ndarray, sweeps: int = RELAXATION_SWEEPS) -> tuple[np.ndarray | None, int]:
    """Push apart every pair of centres closer than `reach` (minimum image along the periodic axes, bit k of walls:
    walls normal to axis k) until none is: each sweep moves both of a pair apart by half of what they lack of reach +
    0.05 (the margin keeps the sweeps from creeping up on reach without reaching it), each sphere by the mean of its
    pairs' pushes (a sum would overshoot where many overlap), then keeps the centres in [low, high] across the walls
    and wraps them along the periodic axes. Returns (the centres (S, 3), sweeps taken), or (None, sweeps) if overlaps
    remain after `sweeps` sweeps."""
    x = np.array(centres, float)
    box = np.asarray(box, float)
    periodic = np.array([not walls >> k & 1 for k in range(3)])
    target = reach + 0.05
    for sweep in range(sweeps):
        moves, partners = np.zeros_like(x), np.zeros(len(x))
        overlapping = False
        for first, distance in pair_distance_chunks(x, box, walls):
            rows, cols = np.nonzero(distance < target)
            if not len(rows):
                continue
            overlapping = overlapping or bool(np.any(distance[rows, cols] < reach))
            i = first + rows
            d = x[cols] - x[i]
            d[:, periodic] -= box[periodic] * np.round(d[:, periodic] / box[periodic])
            length = np.maximum(distance[rows, cols], 1e-9)
            push = (0.5 * (target - length) / length)[:, None] * d
            np.add.at(moves, i, -push)
            np.add.at(moves, cols, push)
            np.add.at(partners, i, 1.0)
            np.add.at(partners, cols, 1.0)
        if not overlapping:
            return x, sweep
        x = x + moves / np.maximum(partners, 1.0)[:, None]
        x[:, ~periodic] = np.clip(x[:, ~periodic], low[~periodic], high[~periodic])
        x[:, periodic] = (x[:, periodic] + 0.5) % box[periodic] - 0.5
    return None, sweeps


def periodic_difference(d: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Minimum-image difference vector(s)."""
    return d - box * np.round(d / box)


def check_sphere_layout(scene: Scene, centres: np.ndarray, bonded: set | None = None) -> list[str]:
    """Refuse overlapping spheres or spheres reaching into a wall's kernel support; warn on close pairs.

    bonded: pairs (i, j), i < j, of neighbours in a fibre: their gap (2 j - 2 a) is set by the rods, not warned.
    """
    spec, src = scene.spheres or Spheres(), scene.source
    bonded = bonded or set()
    box = np.array(scene.domain.shape, dtype=float)
    warnings = []
    walls = wall_axes(scene.domain.walls)
    origins = sphere_origins(scene)
    if len(origins) != len(centres):  # centres not from this scene's keys: name the spheres themselves
        origins = [(f"spheres.positions[{s}]", c.tolist()) for s, c in enumerate(centres)]

    def refuse(s: int, allowed: str):
        key, value = origins[s]
        derived = "" if value == centres[s].tolist() else f"it puts a sphere at {np.round(centres[s], 3).tolist()}, "
        raise SceneError(src, key, value, derived + allowed)

    for s, c in enumerate(centres):
        # periodic axes take any position (the kernels wrap it); across walls the sphere must be inside
        if not np.all(np.isfinite(c)):
            refuse(s, "must be finite")
        for axis in walls:
            if not -0.5 <= c[axis] <= box[axis] - 0.5:
                refuse(s, f"must lie between the walls, -0.5 .. {box[axis] - 0.5:g} along {'xyz'[axis]}")
            if min(c[axis] + 0.5, box[axis] - 0.5 - c[axis]) < spec.radius + 2.0 - LAYOUT_TOLERANCE:
                refuse(s, f"must keep the surface of a sphere of radius {spec.radius:g} (spheres.radius) at least 2 "
                       f"lattice spacings (the delta kernel support) from the walls normal to {'xyz'[axis]}")
    if np.min(box) < 2 * spec.radius + 4:
        raise SceneError(src, "spheres.radius", spec.radius, f"must leave room in the box {box.tolist()}: the box "
                         "needs at least 2a + 4 nodes per axis")
    close = []
    for i, j, gap in close_pairs(centres, spec.radius, box, wall_mask(walls), below=2.0):
        if gap < -LAYOUT_TOLERANCE:
            if (i, j) in bonded:  # neighbours of one fibre: their distance is 2 j, set by the rod ratio
                refuse(j, f"must not overlap its neighbour, sphere {i}, in the fibre (gap {gap:.3g}): fibres.rod_ratio "
                       "must be at least 1.0 (touching spheres)")
            refuse(j, f"must not overlap sphere {i} (placed by {origins[i][0]}; gap {gap:.3g}, radius "
                   f"{spec.radius:g})")
        if (i, j) not in bonded:
            close.append((gap, i, j))
    if 0 < len(close) <= 3:
        warnings += [f"spheres {i} and {j} start {gap:.2f} lattice spacings apart: their immersed-boundary stencils "
                     "overlap (force noise, METHOD.md §2.7)" for gap, i, j in close]
    elif close:  # a suspension: one line, not one per pair
        gap, i, j = min(close)
        warnings.append(f"{len(close)} sphere pairs start less than 2 lattice spacings apart (the closest, spheres {i} "
                        f"and {j}, {gap:.2f}): their immersed-boundary stencils overlap (force noise, METHOD.md §2.7)"
                        + ("" if scene.contacts is not None else "; [contacts] keeps such pairs apart"))
    return warnings


def fibre_chains(scene: Scene) -> list[tuple[np.ndarray, np.ndarray]]:
    """Sphere centres and joint positions of every fibre of every fibre table: (centres (N, 3), joints (N-1, 3))."""
    chains: list = []
    for index, spec in enumerate(scene.fibres):
        name = "fibres" if len(scene.fibres) == 1 else f"fibres[{index}]"
        chains += _table_chains(scene, spec, name, np.concatenate([c for c, _ in chains]) if chains else None)
    return chains


def straight_chain(centre: np.ndarray, direction: np.ndarray, count: int, rod: float, bend_angle: float = 0.0,
                   bend_axis: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A chain of spheres joined by rods of length `rod`: straight along `direction`, or with every joint bent by
    bend_angle radians about bend_axis (a circular arc), centred on `centre`.

    Returns:
        (centres (count, 3), joints (count - 1, 3)); every joint is at distance rod from both of its spheres.
    """
    direction = np.asarray(direction, float) / np.linalg.norm(direction)
    if bend_axis is None:
        trial = np.array([0.0, 0.0, 1.0]) if abs(direction[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        bend_axis = np.cross(direction, trial)
    bend_axis = np.asarray(bend_axis, float) / np.linalg.norm(bend_axis)
    points, joints = [np.zeros(3)], []
    heading = direction.copy()
    for _ in range(count - 1):
        joints.append(points[-1] + rod * heading)
        heading = rotate_about(heading, bend_axis, bend_angle)
        points.append(joints[-1] + rod * heading)
    points = np.array(points)
    shift = np.asarray(centre, float) - points.mean(axis=0)
    return points + shift, np.array(joints).reshape(-1, 3) + shift


def rotate_about(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation of v about the unit axis."""
    return v * np.cos(angle) + np.cross(axis, v) * np.sin(angle) + axis * np.dot(axis, v) * (1 - np.cos(angle))


def _table_chains(scene: Scene, spec, name: str, placed: np.ndarray | None) -> list[tuple[np.ndarray, np.ndarray]]:
    """The chains of one fibre table; random ones avoid the spheres already placed."""
    src = scene.source
    radius = scene.spheres.radius if scene.spheres is not None else 6.0
    rod = spec.rod_ratio * radius
    bend = math.radians(spec.bend_angle)
    box = np.array(scene.domain.shape, float)
    if spec.arrangement == "positions":
        if len(spec.positions) != spec.count:
            raise SceneError(src, f"{name}.positions", [list(p) for p in spec.positions],
                             f"must list fibres.count = {spec.count} centres (or use arrangement = 'random')")
        if len(spec.directions) not in (1, spec.count):
            raise SceneError(src, f"{name}.directions", [list(d) for d in spec.directions],
                             f"must give one axis or fibres.count = {spec.count} axes")
        chains = []
        for f, centre in enumerate(spec.positions):
            direction = np.array(spec.directions[0 if len(spec.directions) == 1 else f], float)
            if np.linalg.norm(direction) == 0:
                raise SceneError(src, f"{name}.directions", direction.tolist(), "must be non-zero vectors")
            if spec.bend_angle > 0 and np.linalg.norm(np.cross(direction, spec.bend_axis)) < 1e-9 * np.linalg.norm(
                    direction):
                raise SceneError(src, f"{name}.bend_axis", list(spec.bend_axis), "must be a non-zero axis not "
                                 f"parallel to the fibre axis {direction.tolist()} when fibres.bend_angle > 0")
            chains.append(straight_chain(np.array(centre), direction, spec.spheres, rod, bend,
                                         np.array(spec.bend_axis)))
        return chains
    rng = np.random.default_rng(scene.run.seed + 1 + len(placed if placed is not None else ()))
    chains = []
    walls = wall_axes(scene.domain.walls)
    gap = scene.spheres.gap if scene.spheres is not None else RANDOM_GAP
    grid = NeighbourGrid(box, 2 * radius + gap, walls)
    if placed is not None and len(placed):
        grid.add(placed)
    for _ in range(200 * spec.count):
        direction = rng.normal(size=3)
        centres, joints = straight_chain(rng.uniform(0, 1, 3) * box - 0.5, direction, spec.spheres, rod, bend,
                                         np.cross(direction, rng.normal(size=3)))
        if any(centres[:, k].min() < radius + 1.5 or centres[:, k].max() > box[k] - radius - 2.5 for k in walls):
            continue
        if not grid.clear_of(centres) or not _clear_of_itself(centres, 2 * radius + gap, box, wall_mask(walls)):
            continue
        chains.append((centres, joints))
        grid.add(centres)
        if len(chains) == spec.count:
            return chains
    earlier = 0 if placed is None else len(placed)
    reached = (earlier + len(chains) * spec.spheres) * 4.0 / 3.0 * math.pi * radius ** 3 / float(np.prod(box))
    key, value = (f"{name}.volume_fraction", spec.volume_fraction) if spec.volume_fraction else (f"{name}.count",
                                                                                                 spec.count)
    raise SceneError(src, key, value, f"must fit in the box without overlap: only {len(chains)} of {spec.count} "
                     f"fibres found room in {200 * spec.count} tries, a volume fraction of {reached:.3g}"
                     + (" with the spheres placed before them" if earlier else ""))


def _clear_of_itself(centres: np.ndarray, reach: float, box: np.ndarray, walls: int) -> bool:
    """Whether a chain's spheres two or more links apart keep at least `reach` between centres, periodic images
    included (a chain longer than a periodic box can meet itself)."""
    return not any(j - i >= 2 for i, j, _ in close_pairs(centres, reach / 2.0, box, walls, below=0.0))


def all_sphere_centres(scene: Scene) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    """Every sphere centre, fibre spheres first (fibre by fibre), then the free spheres of [spheres]; and the chains."""
    chains = fibre_chains(scene) if scene.fibres else []
    free = sphere_centres(scene) if scene.spheres is not None and (scene.spheres.positions or scene.spheres.count) \
        else np.empty((0, 3))
    fibre_centres = np.concatenate([c for c, _ in chains]) if chains else np.empty((0, 3))
    return np.concatenate([fibre_centres, free]), chains


def sphere_origins(scene: Scene) -> list[tuple[str, object]]:
    """For every sphere of all_sphere_centres (in its order): the scene key that placed it and that key's value, so
    that a refused layout names what the user gave (a fibre's centre, not the sphere centre derived from it)."""
    origins: list[tuple[str, object]] = []
    for index, spec in enumerate(scene.fibres or ()):
        name = "fibres" if len(scene.fibres) == 1 else f"fibres[{index}]"
        for f in range(spec.count):
            if spec.arrangement == "positions" and f < len(spec.positions):
                origin = (f"{name}.positions[{f}]", list(spec.positions[f]))
            else:
                origin = (f"{name}.arrangement (fibre {f})", spec.arrangement)
            origins += [origin] * spec.spheres
    if scene.spheres is not None:
        spec = scene.spheres
        if spec.arrangement == "positions":
            origins += [(f"spheres.positions[{s}]", list(p)) for s, p in enumerate(spec.positions)]
        else:
            origins += [(f"spheres.arrangement (sphere {s})", spec.arrangement) for s in range(spec.count)]
    return origins


def pair_distance_chunks(centres: np.ndarray, box, walls: int, chunk: int = 512):
    """Yield (first row, distances (rows, S)) of equal-sphere centres in chunks of rows, each pair (i < j) once: the
    other entries are inf. Minimum image along the periodic axes, not across the walls of the wall mask (bit k: walls
    normal to axis k).
    O(S^2) work in NumPy, about a second for 10^4 spheres."""
    centres = np.asarray(centres, float)
    period = np.array(box, float)
    for axis in range(3):
        if walls >> axis & 1:
            period[axis] = np.inf
    finite = np.isfinite(period)
    for first in range(0, max(len(centres) - 1, 0), chunk):
        rows = centres[first:first + chunk]
        d = centres[None, :, :] - rows[:, None, :]
        d[..., finite] -= period[finite] * np.round(d[..., finite] / period[finite])
        distance = np.linalg.norm(d, axis=-1)
        i, j = np.indices(distance.shape)
        distance[j <= i + first] = np.inf  # each pair once, no self-pairs
        yield first, distance


def close_pairs(centres: np.ndarray, radius: float, box, walls: int = 0,
                below: float = 2.0) -> list[tuple[int, int, float]]:
    """Every pair (i, j), i < j, of equal spheres whose surface gap |x_j - x_i| - 2a is below `below`, with the gap,
    in order of i then j."""
    pairs = []
    for first, distance in pair_distance_chunks(centres, box, walls):
        rows, cols = np.nonzero(distance - 2.0 * radius < below)
        pairs += [(first + int(r), int(c), float(distance[r, c] - 2.0 * radius)) for r, c in zip(rows, cols,
                                                                                              strict=True)]
    return sorted(pairs)


def smallest_gaps(centres: np.ndarray, radius: float, box: np.ndarray, walls: int = 0,
                  chunk: int = 512) -> tuple[tuple[int, int] | None, float]:
    """The pair (i, j), i < j, of equal spheres with the smallest surface gap |x_j - x_i| - 2a, and that gap.

    Minimum image along the periodic axes (not across the walls of the wall mask); the health check does it every
    K steps only.
    """
    best, best_pair = math.inf, None
    for first, distance in pair_distance_chunks(centres, box, walls, chunk):
        k = np.unravel_index(np.argmin(distance), distance.shape)
        if distance[k] - 2.0 * radius < best:
            best, best_pair = float(distance[k] - 2.0 * radius), (first + int(k[0]), int(k[1]))
    return best_pair, best
