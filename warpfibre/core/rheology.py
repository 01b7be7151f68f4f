"""What a suspension's rheology and structure are read from: the shear stress on the walls, the stresslets of the
spheres, and the radial distribution of their centres.

Lattice units throughout (rho_f = 1, so the dynamic viscosity mu equals nu).

Wall shear stress: from the plane-averaged velocity of the two node layers next to a half-way wall (at 1/2 and 3/2
from it) and the wall's velocity, with the quadratic through the three, du/dn at the wall = (9 (u_1 - U_w) -
(u_2 - U_w)) / 3: exact for the linear and parabolic profiles of Couette and Poiseuille flow.

Stresslet of a sphere: the symmetric, traceless first moment of the force the fluid exerts on it through its markers,
S = -sum_l [ (r_l F_l + F_l r_l) / 2 - (r_l . F_l) I / 3 ] dV_l, r_l = R_L n_l the marker's lever arm and F_l dV_l the
force the marker put into the fluid. With the interior fluid integrated, the markers' forces act on the sphere with
the fluid inside it as one body: in steady (or slow) flow that fluid moves rigidly and adds no stress of its own, so
this is the stresslet of the sphere, interior included (its inertial part, rho x a, is left out: it is of the order
of the particle Reynolds number).
"""

from __future__ import annotations

import numpy as np


def wall_shear_stress(velocity: np.ndarray, axis: int, flow: int, lower: float, upper: float,
                      viscosity: float) -> tuple[float, float]:
    """The shear stress mu du_flow/dn on the lower and upper wall normal to `axis` (the force per area the fluid puts
    on each wall along `flow`, positive along +flow), from velocity (nx, ny, nz, 3) and the walls' velocities along
    flow (lower, upper). Only the two node layers next to each wall are read: the whole field, or those four layers
    alone (Fluid.wall_layers)."""
    others = tuple(k for k in range(3) if k != axis)
    profile = velocity[..., flow].mean(axis=others)  # (n,), the nodes at k + 1/2 from the lower wall
    slope_lower = (9.0 * (profile[0] - lower) - (profile[1] - lower)) / 3.0
    slope_upper = (9.0 * (upper - profile[-1]) - (upper - profile[-2])) / 3.0
    # on the lower wall the fluid above pulls along +flow with mu du/dz; on the upper wall the fluid below pulls back
    return viscosity * slope_lower, -viscosity * slope_upper


def relative_viscosity(velocity: np.ndarray, axis: int, flow: int, lower: float, upper: float, viscosity: float,
                       rate: float) -> float:
    """eta_r = the mean wall shear stress over mu * rate, the two walls' stresses (equal and opposite in a steady
    shear) averaged as |sigma|."""
    below, above = wall_shear_stress(velocity, axis, flow, lower, upper, viscosity)
    return 0.5 * (abs(below) + abs(above)) / (viscosity * rate)


def sphere_stresslets(marker_force: np.ndarray, marker_volume: np.ndarray, marker_direction: np.ndarray,
                      marker_radius: np.ndarray, markers_per_sphere: int) -> np.ndarray:
    """(S, 3, 3) stresslets of the spheres from their markers (module docstring): marker_force (M, 3) F_l,
    marker_volume (M,), marker_direction (M, 3) n_l, marker_radius (S,) R_L; the markers of sphere s are
    s * markers_per_sphere ... (s + 1) * markers_per_sphere - 1."""
    spheres = len(marker_radius)
    arm = np.asarray(marker_direction, float) * np.repeat(np.asarray(marker_radius, float), markers_per_sphere)[:, None]
    force = np.asarray(marker_force, float) * np.asarray(marker_volume, float)[:, None]
    moment = -np.einsum("mi,mj->mij", arm, force).reshape(spheres, markers_per_sphere, 3, 3).sum(axis=1)
    symmetric = 0.5 * (moment + np.swapaxes(moment, 1, 2))
    trace = np.trace(symmetric, axis1=1, axis2=2)
    return symmetric - trace[:, None, None] * np.eye(3) / 3.0


def radial_distribution(centres: np.ndarray, box, walls: int = 0, bin_width: float = 0.5,
                        largest: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """g(r) of sphere centres (N, 3) in the box (minimum image along the axes without walls, bit k of `walls`: walls
    normal to axis k): (bin centres (K,), g (K,)), pairs counted in shells of bin_width up to `largest` (default half
    the smallest box length) over what an ideal gas of the same number density gives, 4 pi r^2 dr N (N - 1) / (2 V)
    per shell. With walls the ideal count ignores the wall's excluded volume: g falls below 1 at large r there."""
    from ..setup.layout import pair_distance_chunks

    centres = np.asarray(centres, float)
    box = np.asarray(box, float)
    largest = float(largest if largest is not None else 0.5 * box.min())
    edges = np.arange(0.0, largest + bin_width, bin_width)
    counts = np.zeros(len(edges) - 1)
    for _, distance in pair_distance_chunks(centres, box, walls):
        counts += np.histogram(distance[np.isfinite(distance)], bins=edges)[0]
    n, volume = len(centres), float(np.prod(box))
    shells = 4.0 / 3.0 * np.pi * (edges[1:] ** 3 - edges[:-1] ** 3)
    ideal = shells * n * (n - 1) / (2.0 * volume)
    return 0.5 * (edges[1:] + edges[:-1]), counts / np.maximum(ideal, 1e-300)
