"""What a suspension's rheology and structure are read from: the shear stress on the walls, the stresslets of the
spheres, and the radial distribution of their centres.

Lattice units throughout (rho_f = 1, so the dynamic viscosity mu equals nu).

Wall shear stress: the momentum the fluid gives each wall in a step, counted link by link (momentum exchange). A
population f*_i leaving the wall layer toward a half-way wall comes back as f*_i + 6 w_i (-c_i) . u_w (kernels.grid),
so the wall takes c_i (2 f*_i - 6 w_i c_i . u_w) from it; summed over the wall's nodes and the five links of each,
over the wall's area. It reads the stored post-collision populations of the one layer next to each wall, and holds
whatever forces act on that layer (a sphere near the wall, a body force). (The velocity profile's slope near the wall
is not enough: near a sphere's disturbance a half-way wall slips, and in a suspension spheres reach the first
layers; for one sphere of a = 6 in 64 x 64 x 96 the quadratic through the wall read eta_r - 1 9.3 % low.)

Stresslet of a sphere: the symmetric, traceless first moment of the force the fluid exerts on it through its markers,
S = -sum_l [ (r_l F_l + F_l r_l) / 2 - (r_l . F_l) I / 3 ] dV_l, r_l = R_L n_l the marker's lever arm and F_l dV_l the
force the marker put into the fluid. With the interior fluid integrated, the markers' forces act on the sphere with
the fluid inside it as one body: in steady (or slow) flow that fluid moves rigidly and adds no stress of its own, so
this is the stresslet of the sphere, interior included (its inertial part, rho x a, is left out: it is of the order
of the particle Reynolds number).

Stresslet of a fibre: the same sum over all its spheres' markers with the lever arms measured from the fibre's centre,
r_l = (x_s - x_c) + R_L n_l (x_s unwrapped along the chain). The spheres of a fibre carry forces the joints balance;
their own stresslets miss the moment of those forces, sym((x_s - x_c) F_s), which for a rod in shear is most of its
stress. Free spheres in contact: the contact forces between bodies add -sum_pairs sym(r_ij F_ij) (r_ij = x_i - x_j,
F_ij the force on i; Batchelor 1977), contact_stress. The particle stress of a suspension is
(sum of the bodies' stresslets + the contact stress) / V.
"""

from __future__ import annotations

import numpy as np


def wall_momentum_exchange(populations: np.ndarray, axis: int, lower: np.ndarray,
                           upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(force per area on the lower wall (3,), on the upper one (3,)) normal to `axis`, from the post-collision
    populations of the two wall layers, (Q, ..) with the layer next to the lower wall and the one next to the upper
    wall along axis + 1 (Fluid.wall_populations; deviations from the weights), and the walls' velocities (3,)
    (module docstring). A wall moving along the flow that the fluid pulls forward takes a positive force."""
    from ..kernels.lattice import VELOCITIES, WEIGHTS

    others = tuple(k + 1 for k in range(3) if k != axis)
    plane = np.moveaxis(np.asarray(populations, float).mean(axis=others), 0, -1)  # (2 layers, Q)
    forces = []
    for layer, towards, wall in ((0, -1, np.asarray(lower, float)), (1, 1, np.asarray(upper, float))):
        force = np.zeros(3)
        for i, c in enumerate(VELOCITIES):
            if c[axis] == towards:
                c = np.array(c, float)
                force += c * (2.0 * plane[layer, i] - 6.0 * WEIGHTS[i] * np.dot(c, wall))
        forces.append(force)
    return forces[0], forces[1]


def relative_viscosity(populations: np.ndarray, axis: int, flow: int, lower: np.ndarray, upper: np.ndarray,
                       viscosity: float, rate: float) -> float:
    """eta_r = the walls' mean shear stress over mu * rate (wall_momentum_exchange), the two walls' stresses (equal
    and opposite in a steady shear) averaged as |sigma|."""
    below, above = wall_momentum_exchange(populations, axis, lower, upper)
    return 0.5 * (abs(below[flow]) + abs(above[flow])) / (viscosity * rate)


def sphere_stresslets(marker_force: np.ndarray, marker_volume: np.ndarray, marker_direction: np.ndarray,
                      marker_radius: np.ndarray, markers_per_sphere: int,
                      offsets: np.ndarray | None = None) -> np.ndarray:
    """(S, 3, 3) stresslets of the spheres from their markers (module docstring): marker_force (M, 3) F_l,
    marker_volume (M,), marker_direction (M, 3) n_l, marker_radius (S,) R_L; the markers of sphere s are
    s * markers_per_sphere ... (s + 1) * markers_per_sphere - 1. offsets (S, 3), each sphere's centre from its body's
    (chain_offsets), join the lever arms: the spheres of a fibre then sum to the fibre's stresslet."""
    spheres = len(marker_radius)
    arm = np.asarray(marker_direction, float) * np.repeat(np.asarray(marker_radius, float), markers_per_sphere)[:, None]
    if offsets is not None:
        arm = arm + np.repeat(np.asarray(offsets, float), markers_per_sphere, axis=0)
    force = np.asarray(marker_force, float) * np.asarray(marker_volume, float)[:, None]
    moment = -np.einsum("mi,mj->mij", arm, force).reshape(spheres, markers_per_sphere, 3, 3).sum(axis=1)
    return _symmetric_traceless(moment)


def _symmetric_traceless(moment: np.ndarray) -> np.ndarray:
    symmetric = 0.5 * (moment + np.swapaxes(moment, -1, -2))
    trace = np.trace(symmetric, axis1=-2, axis2=-1)
    return symmetric - trace[..., None, None] * np.eye(3) / 3.0


def chain_offsets(position: np.ndarray, starts, lengths, box, walls: int = 0) -> np.ndarray:
    """(S, 3) each sphere's centre from its fibre's centre, the chain unwrapped across periodic faces by the minimum
    image of each link; zero for spheres of no chain (free spheres). position (S, 3); starts, lengths: the chains'
    first sphere and sphere count."""
    from .contacts import minimum_image

    offsets = np.zeros((len(position), 3))
    box = np.asarray(box, float)
    for start, length in zip(starts, lengths, strict=True):
        if length > 1:
            links = minimum_image(np.diff(position[start:start + length], axis=0), box, walls)
            chain = np.concatenate([np.zeros((1, 3)), np.cumsum(links, axis=0)])
            offsets[start:start + length] = chain - chain.mean(axis=0)
    return offsets


def contact_stress(n: np.ndarray, distance: np.ndarray, along: np.ndarray) -> np.ndarray:
    """(3, 3) the symmetric traceless part of -sum_pairs r_ij F_ij of the contact forces between spheres: pair p
    with unit normal n[p] from i to j, centre distance distance[p] and force -along[p] n[p] on i (along > 0 pushes
    apart; warpfibre.core.contacts.PairForces), so r_ij F_ij = distance along n n. Repulsion adds compression."""
    moment = -np.einsum("p,pi,pj->ij", np.asarray(distance, float) * np.asarray(along, float), n, n)
    return _symmetric_traceless(moment)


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
