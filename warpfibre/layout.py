"""Where the particles start: sphere centres from a scene, and the checks on that layout (host only, no Warp)."""

from __future__ import annotations

import math

import numpy as np

from .scene import Scene, SceneError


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
    wall = "xyz".index(scene.domain.walls) if scene.domain.walls != "none" else -1
    low, high = np.zeros(3) - 0.5, box - 0.5
    if wall >= 0:
        low[wall] += spec.radius + 2.0
        high[wall] -= spec.radius + 2.0
    accepted = np.empty((0, 3))
    for _ in range(200 * count):
        c = rng.uniform(low, high)
        if len(accepted) == 0 or np.min(np.linalg.norm(periodic_difference(accepted - c, box), axis=1)) >= \
                2 * spec.radius + 2.0:
            accepted = np.vstack([accepted, c])
            if len(accepted) == count:
                return accepted
    centres = accepted
    raise SceneError(scene.source, "spheres.count", count, f"must fit in the box without overlap: only "
                     f"{len(centres)} spheres of radius {spec.radius} found room (gap 2) in {200 * count} tries")


def periodic_difference(d: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Minimum-image difference vector(s)."""
    return d - box * np.round(d / box)


def check_sphere_layout(scene: Scene, centres: np.ndarray) -> list[str]:
    """Refuse overlapping spheres or spheres reaching into a wall's kernel support; warn on close pairs."""
    spec, src = scene.spheres, scene.source
    box = np.array(scene.domain.shape, dtype=float)
    warnings = []
    wall = "xyz".index(scene.domain.walls) if scene.domain.walls != "none" else -1
    for s, c in enumerate(centres):
        if np.any(c < -0.5) or np.any(c > box - 0.5):
            raise SceneError(src, f"spheres.positions[{s}]", list(c),
                             f"must lie inside the box 0 .. n-1 = {list(box - 1)}")
        if wall >= 0 and min(c[wall] + 0.5, box[wall] - 0.5 - c[wall]) < spec.radius + 2.0:
            raise SceneError(src, f"spheres.positions[{s}]", list(c),
                             f"must keep the sphere surface at least 2 lattice spacings (the delta kernel support) "
                             f"from the walls normal to {scene.domain.walls}")
    if np.min(box) < 2 * spec.radius + 4:
        raise SceneError(src, "spheres.radius", spec.radius, f"must leave room in the box {list(box)}: the box needs "
                         f"at least 2a + 4 nodes per axis")
    for i in range(len(centres)):
        for j in range(i + 1, len(centres)):
            gap = np.linalg.norm(periodic_difference(centres[j] - centres[i], box)) - 2 * spec.radius
            if gap < 0:
                raise SceneError(src, f"spheres.positions[{j}]", list(centres[j]), f"must not overlap sphere {i} "
                                 f"(gap {gap:.3g})")
            if gap < 2.0:
                warnings.append(f"spheres {i} and {j} start {gap:.2f} lattice spacings apart: their immersed-boundary "
                                "stencils overlap (force noise, METHOD.md §2.7)")
    return warnings
