"""Sphere contacts (METHOD.md §5): near-pair search, soft-sphere repulsion and radial lubrication, on the device
(kernels.contact) and as a NumPy reference (contact_forces).

Every sphere pair counts: spheres of different fibres, free spheres, and spheres of one fibre, adjacent ones
included (they come within range only at bends past psi_max). Per particle sub-step dt_s, for a pair (1, 2)
with n from 1 to 2 and surface gap h:

    repulsion    F_1 = -[k_r (h_r - h) + c w] n          for h < h_r   (c = 0, conservative, unless
                                                                        contacts.restitution < 1: the dashpot
                                                                        c = 2 zeta sqrt(k_r m*) on the approach
                                                                        speed w = (U_1 - U_2).n)
    lubrication  F_1 = -zeta / (1 + zeta dt_s / m_s) v*_n n   for h < h_c,
                 zeta = 6 pi mu a*^2 (1/h_e - 1/h_c), h_e = max(h, h_min), F_2 = -F_1.
    cohesion     F_1 = +F(h) n                            for h < h_a (contacts.cohesion: constant or van der
                                                                        Waals, ContactParameters.cohesion_at; not
                                                                        between a fibre's joined neighbours), taken
                                                                        with the repulsion at the sub-step's start

v*_n = (U*_1 - U*_2).n is the approach velocity predicted over the sub-step from the current velocities, the
loads and the repulsion (everything but the joint impulses). Why this form:

* For one free pair (m_s = m* = M_1 M_2 / (M_1 + M_2)) it is exactly the implicit pairwise update of METHOD.md
  §5.2: the relative normal velocity becomes v*_n / (1 + zeta dt_s / m*), a factor in (0, 1] for any zeta:
  unconditionally stable, never reversing the approach, and with the right steady state (under a constant
  load F the approach speed settles at F / zeta, which a force from the *old* velocity would overestimate by
  the factor 1 + zeta dt_s / m*).
* Pairs are evaluated all at once (no Gauss-Seidel sweeps, so one thread per pair with atomics). A sphere in
  several lubricated pairs could then be over-corrected; splitting each sphere's mass over its n lubrication
  partners, m_s = 1 / (n_1 / M_1 + n_2 / M_2), prevents it: with K = sum_p c_p g_p g_p^T (g_p the pair's
  normal Jacobian, c_p the coefficient above), Cauchy-Schwarz gives v^T dt_s K v < sum_i M_i |v_i|^2 for every
  v, so the velocity update I - dt_s M^-1 K has eigenvalues in (0, 1]: kinetic energy never grows from
  lubrication, however many pairs touch a sphere. The joint solve after it is an M-orthogonal projection
  (norm 1), so the fibre's sub-step keeps the bound.
* Repulsion is evaluated at the sub-step's start positions and integrated with the symplectic Euler
  sub-steps: energy is conserved to O(dt_s^2) without drift (dry restitution 1), given dt_s <= t_c / 20.

With the adaptive sub-steps a lattice step runs the repulsion's many sub-steps only when a listed pair is within
the engage gap at its start; the other, quiet, steps take the fibres' own count, and in them the repulsion is zero
throughout.

The pair list is rebuilt every rebuild_every lattice steps (derive.pair_list_interval: 1 to 8), not per
sub-step: it lists pairs with gaps below the force range plus a skin (contacts.skin). Within K steps a gap
shrinks by at most |U_1 - U_2| K dt <= 2 max|U| K (lattice speeds are ~0.01-0.05; K is chosen so that this stays
below the skin, 1 lattice spacing by default, at the scene's largest expected speed), so no pair can enter the
force range unlisted; the host checks this with the measured speeds, and the buffer's overflow flag, at every
diagnostics step (Simulation.check_health).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..kernels import contact as kc
from ..setup.derive import COHESION_NONE, ContactParameters
from .fluid import wp


class ContactList:
    """Each sphere's partners: the spheres closer than a surface gap, found on the device.

    Args:
        radius: (S,) sphere radii.
        box: (3,) periodic box lengths (lattice units).
        gap_range: surface gap below which a pair is listed (the force range plus a skin).
        device: Warp device; slots: partner slots per sphere at first (grown on overflow); cell_slots: sphere slots
            per cell at first (None: default_cell_slots; grown on overflow).
        walls: the wall mask (bit k: walls normal to axis k, no periodic image along it); 0 when fully periodic.
        scene_index: (S,) scene of each sphere in a batch (None: one scene); only pairs within a scene are listed.
    Attributes:
        scene_index (S,) (host), sphere_scene (S,) (device): each sphere's scene; scenes: B, their count.
        partner_start, degree (S,), partner (S slots,): the CSR partner list the force kernels walk (partner_start[i]
        = i slots, fixed); most, most_in_cell (1,): the most partners a sphere, spheres a cell, has had beyond its
        slots (kernels.contact.find_partners, bin_spheres).
    """

    def __init__(self, radius: np.ndarray, box, gap_range: float, device: str, slots: int = 16,
                 walls: int = 0, scene_index: np.ndarray | None = None, cell_slots: int | None = None):
        self.device, self.gap_range, self.walls = device, float(gap_range), int(walls)
        self.box = np.asarray(box, float)
        self.count = len(radius)
        reach = 2.0 * float(np.max(radius)) + self.gap_range
        self.cells = np.maximum(np.floor(self.box / reach).astype(int), 1)
        self.cell_size = self.box / self.cells
        self.radius = wp.array(np.asarray(radius, float), dtype=wp.float64, device=device)
        self.scene_index = np.zeros(self.count, np.int32) if scene_index is None else np.asarray(scene_index, np.int32)
        self.scenes = int(self.scene_index.max()) + 1 if self.count else 1
        self.sphere_scene = wp.array(self.scene_index, dtype=wp.int32, device=device)
        # every scene of a batch its own cells (kernels.contact.bin_spheres)
        n_cells = self.scenes * int(np.prod(self.cells))
        self.sphere_cell = wp.zeros(self.count, dtype=wp.int32, device=device)
        self.cell_count = wp.zeros(n_cells, dtype=wp.int32, device=device)
        self.degree = wp.zeros(self.count, dtype=wp.int32, device=device)
        # overflow: the most partners of a sphere, spheres in a cell, raised only past the slots
        self.most = wp.zeros(1, dtype=wp.int32, device=device)
        self.most_in_cell = wp.zeros(1, dtype=wp.int32, device=device)
        self._allocate(int(slots), cell_slots or default_cell_slots(self.cell_size, float(np.min(radius)),
                                                                    self.count))
        self.grown = 0

    def _allocate(self, slots: int, cell_slots: int) -> None:
        for name, items in (("partner", self.count * slots), ("cell", self.cell_count.shape[0] * cell_slots)):
            if items >= 2 ** 31:  # the kernels index the slots with int32
                raise ValueError(f"the contact {name} slots would need {items} entries, past int32 indexing: "
                                 f"fewer spheres per batch, or a smaller contacts.skin")
        self.slots, self.cell_slots = slots, cell_slots
        self.partner_start = wp.array(np.arange(self.count, dtype=np.int32) * slots, dtype=wp.int32,
                                      device=self.device)
        self.partner = wp.zeros(max(self.count * slots, 1), dtype=wp.int32, device=self.device)
        self.cell_members = wp.zeros(self.cell_count.shape[0] * cell_slots, dtype=wp.int32, device=self.device)

    def update(self, position) -> None:
        """Rebuild the cells and the partner lists from (S,) vec3d positions (launches only, capturable)."""
        dev, cells, size = self.device, wp.vec3i(*self.cells.tolist()), wp.vec3d(*self.cell_size.tolist())
        self.cell_count.zero_()
        wp.launch(kc.bin_spheres, dim=self.count, device=dev,
                  inputs=[position, size, cells, self.cell_slots, self.sphere_scene, self.sphere_cell,
                          self.cell_count, self.cell_members, self.most_in_cell])
        wp.launch(kc.find_partners, dim=self.count, device=dev,
                  inputs=[position, self.radius, self.sphere_cell, self.cell_slots, self.cell_count,
                          self.cell_members, cells, wp.vec3d(*self.box.tolist()), self.walls, self.gap_range,
                          self.sphere_scene, self.slots, self.degree, self.partner, self.most])

    def overflow(self) -> tuple[int, int]:
        """The most spheres a cell, and partners a sphere, has had (kernels.contact.bin_spheres, find_partners): past
        cell_slots or slots, the last search overflowed."""
        return int(self.most_in_cell.numpy()[0]), int(self.most.numpy()[0])

    def check_overflow(self, position) -> bool:
        """Host check (every K steps): if a cell had more spheres or a sphere more partners than slots, grow them
        with room and search again (True: the arrays changed)."""
        grew = False
        while True:  # a cell that overflowed hid some partners, so a search with more slots may need more still
            in_cell, partners = self.overflow()
            if in_cell <= self.cell_slots and partners <= self.slots:
                self.grown += int(grew)
                return grew
            self._allocate(max(self.slots, partners + max(4, partners // 2)),
                           max(self.cell_slots, in_cell + max(2, in_cell // 2)))
            self.update(position)
            grew = True

    def pair_array(self) -> np.ndarray:
        """The listed pairs (P, 2) with i < j, sorted, on the host."""
        degree = self.degree.numpy()
        partner = self.partner.numpy()[: self.count * self.slots].reshape(self.count, self.slots)
        listed = np.arange(self.slots)[None, :] < degree[:, None]
        i = np.broadcast_to(np.arange(self.count)[:, None], listed.shape)[listed]
        j = partner[listed]
        i, j = i[j > i], j[j > i]
        order = np.lexsort((j, i))
        return np.stack([i[order], j[order]], axis=1).astype(int).reshape(-1, 2)


def default_cell_slots(cell_size: np.ndarray, radius: float, count: int) -> int:
    """Sphere slots per cell that spheres of radius `radius` cannot fill without overlapping: the centres, at
    least 2a apart, fit at most once in each cube of side 2a / sqrt(3), so at most prod(floor(cell / side) + 1)
    times in a cell (each scene of a batch has its own cells); never more than the spheres there are."""
    side = 2.0 * radius / np.sqrt(3.0)
    return int(min(count, np.prod(np.floor(np.asarray(cell_size) / side) + 1)))


def default_slots(radius: np.ndarray, gap_range: float) -> int:
    """Partner slots per sphere that equal spheres cannot fill: the spheres of radius a whose centres lie within
    2a + gap_range of one sphere's centre, packed at a random close packing (volume fraction 0.64) in that shell,
    at least 16 (about 12 touching neighbours, the kissing number); an overflow grows them."""
    a = float(np.min(radius))
    reach = 2.0 * float(np.max(radius)) + gap_range
    shell = 4.0 / 3.0 * np.pi * ((reach + a) ** 3 - a ** 3)
    return max(16, int(np.ceil(0.64 * shell / (4.0 / 3.0 * np.pi * a ** 3) / 8.0)) * 8)


class ContactForces:
    """Contact forces on the device: the pair list (rebuilt every few lattice steps) and what the one-block particle
    kernel computes the per-sub-step forces into.

    Args:
        params: the scene's derived contact parameters.
        radius: (S,) sphere radii; box: (3,) box lengths; walls: the wall mask (bit k: walls normal to axis k).
        device: Warp device; scene_index: (S,) scene of each sphere in a batch (None: one scene).
    Attributes:
        contact_force: (S,) vec3d, the last sub-step's repulsion + lubrication on each sphere.
        wall_velocity_host: (B, 6, 3) each scene's wall face velocities (face 2 axis + side; the friction's walls).
        repulsion, partners_lubricated: (S,) scratch of the one-block particle kernel (kernel_set).
        scenes: B, the scenes of a batch (1 for one scene); schedule (B,): the sub-steps each scene's lattice step
        ran (the adaptive sub-steps, planned inside the particle kernel).
    """

    def __init__(self, params: ContactParameters, radius: np.ndarray, box, walls: int, device: str,
                 slots: int | None = None, scene_index: np.ndarray | None = None,
                 sphere_fibre: np.ndarray | None = None, wall_velocity: np.ndarray | None = None):
        self.params, self.device = params, device
        count = len(radius)
        # each sphere's fibre, for the cohesion's joined neighbours (FibreSet.sphere_fibre; None: every sphere free);
        # a placeholder without cohesion, which never reads it
        cohesive = params.cohesion != COHESION_NONE
        fibre = np.full(count, -1, np.int32) if sphere_fibre is None else np.asarray(sphere_fibre, np.int32)
        self.sphere_fibre = wp.array(fibre if cohesive else np.full(1, -1, np.int32), dtype=wp.int32, device=device)
        self.pairs = ContactList(radius, box, params.search_range, device,
                                 slots or default_slots(np.asarray(radius, float), params.search_range), walls,
                                 scene_index)
        self.contact_force = wp.zeros(count, dtype=wp.vec3d, device=device)
        # scratch of the one-block particle kernel: each sphere's repulsion and lubrication-partner count
        self.repulsion = wp.zeros(count, dtype=wp.vec3d, device=device)
        self.partners_lubricated = wp.zeros(count, dtype=wp.int32, device=device)
        # per scene of a batch: the sub-steps of the current lattice step (adaptive sub-steps), so each scene runs the
        # count it runs alone
        self.scenes = self.pairs.scenes
        self.schedule = wp.full(self.scenes, params.substeps, dtype=wp.int32, device=device)
        # friction: each listed pair's tangential spring (in its partner slot) and each sphere's contact torque, with
        # the list's previous state to carry the springs across a rebuild; placeholders without friction
        self.friction = params.friction > 0.0
        self.torque = wp.zeros(count if self.friction else 1, dtype=wp.vec3d, device=device)
        self._allocate_springs()
        # against the walls: a spring per sphere and face, and each scene's face velocities (B, 6, 3) (zero: at rest)
        walled = self.friction and walls != 0
        self.wall_spring = wp.zeros(6 * count if walled else 1, dtype=wp.vec3d, device=device)
        faces = np.zeros((self.pairs.scenes, 6, 3)) if wall_velocity is None else np.asarray(wall_velocity, float)
        self.wall_velocity_host = faces.reshape(self.pairs.scenes, 6, 3)
        self.wall_velocity = wp.array(self.wall_velocity_host.reshape(-1, 3) if walled else np.zeros((1, 3)),
                                      dtype=wp.vec3d, device=device)
        self._kernel_set = None

    def _allocate_springs(self) -> None:
        items = len(self.pairs.partner) if self.friction else 1
        self.spring = wp.zeros(items, dtype=wp.vec3d, device=self.device)
        self.old_spring = wp.zeros(items, dtype=wp.vec3d, device=self.device)
        self.old_partner = wp.zeros(items, dtype=wp.int32, device=self.device)
        self.old_degree = wp.zeros(self.pairs.count if self.friction else 1, dtype=wp.int32, device=self.device)

    def update(self, position) -> None:
        """Rebuild the pair list (every ContactParameters.rebuild_every lattice steps), the friction's springs
        carried to the new slots (kernels.contact.carry_springs; launches only, capturable)."""
        if not self.friction:
            self.pairs.update(position)
            return
        lst = self.pairs
        wp.copy(self.old_partner, lst.partner)
        wp.copy(self.old_degree, lst.degree)
        wp.copy(self.old_spring, self.spring)
        lst.update(position)
        wp.launch(kc.carry_springs, dim=lst.count, device=self.device,
                  inputs=[lst.partner_start, lst.degree, lst.partner, self.old_degree, self.old_partner,
                          self.old_spring, self.spring])

    def kernel_set(self):
        """The pair lists, parameters and per-sphere scratch as the one-block particle kernel reads them
        (kernels.contact.ContactSet; its force array is contact_force); made again once check() grew the
        buffer, since it holds the arrays of its making."""
        if (self._kernel_set is not None and self._kernel_set.partner is self.pairs.partner
                and self._kernel_set.spring is self.spring):
            return self._kernel_set
        p, lst = self.params, self.pairs
        c = kc.ContactSet()
        c.partner_start, c.degree, c.partner, c.radius = lst.partner_start, lst.degree, lst.partner, lst.radius
        c.box, c.walls = wp.vec3d(*lst.box.tolist()), lst.walls
        c.repulsion_range, c.stiffness = p.repulsion_range, p.stiffness if p.repulsion else 0.0
        c.damping = p.damping_ratio if p.repulsion else 0.0
        c.lubrication, c.viscosity = int(p.lubrication), p.viscosity
        c.cutoff, c.saturation_gap = p.cutoff, p.saturation_gap
        c.repulsion, c.partners_lubricated, c.force = self.repulsion, self.partners_lubricated, self.contact_force
        c.engage_gap, c.schedule = p.engage_gap, self.schedule
        c.scene, c.scenes = lst.sphere_scene, self.scenes
        c.cohesion, c.cohesion_force, c.cohesion_range = p.cohesion, p.cohesion_force, p.cohesion_range
        c.sphere_fibre = self.sphere_fibre
        c.friction, c.tangential_stiffness = p.friction, p.tangential_stiffness
        c.spring, c.torque = self.spring, self.torque
        c.wall_spring, c.wall_velocity = self.wall_spring, self.wall_velocity
        self._kernel_set = c
        return c

    def check(self, position) -> bool:
        """Host check every K steps: grow the partner slots if they overflowed (True: arrays changed, recapture); with
        friction the springs move to the grown slots by their partners, on the host."""
        if not self.friction:
            return self.pairs.check_overflow(position)
        lst = self.pairs
        in_cell, partners = lst.overflow()
        if in_cell <= lst.cell_slots and partners <= lst.slots:
            return False  # (no copy of the lists to the host where nothing grows)
        before = (lst.slots, lst.degree.numpy(), lst.partner.numpy(), self.spring.numpy())
        grew = lst.check_overflow(position)
        if grew:
            slots, degree, partner, spring = before
            kept = {(i, int(partner[i * slots + k])): spring[i * slots + k]
                    for i in range(lst.count) for k in range(degree[i])}
            self._allocate_springs()
            new_degree, new_partner = lst.degree.numpy(), lst.partner.numpy()
            moved = np.zeros((len(new_partner), 3))
            for i in range(lst.count):
                for k in range(new_degree[i]):
                    moved[i * lst.slots + k] = kept.get((i, int(new_partner[i * lst.slots + k])), 0.0)
            self.spring.assign(moved)
        return grew


# --- NumPy reference ---------------------------------------------------------------------------------------------


def minimum_image(d: np.ndarray, box: np.ndarray, walls: int = 0) -> np.ndarray:
    """Periodic minimum image of difference vectors (..., 3), not wrapped along the axes of the wall mask."""
    out = d - box * np.round(d / box)
    for axis in range(3):
        if walls >> axis & 1:
            out[..., axis] = d[..., axis]
    return out


def pair_gaps(position: np.ndarray, radius: np.ndarray, pairs: np.ndarray, box, walls: int = 0):
    """Unit vectors n (P, 3) from the first sphere of each pair to the second, and the surface gaps h (P,)."""
    i, j = pairs[:, 0], pairs[:, 1]
    d = minimum_image(position[j] - position[i], np.asarray(box, float), walls)
    distance = np.linalg.norm(d, axis=1)
    return d / distance[:, None], distance - radius[i] - radius[j]


def wall_gaps(position: np.ndarray, radius: np.ndarray, box, walls: int):
    """Every sphere's gap to every wall face of the wall mask: (sphere (F,), n (F, 3) the unit normal from the
    sphere towards the face, h (F,) the surface gap), the faces at -1/2 and box - 1/2 of each wall axis."""
    box, count = np.asarray(box, float), len(position)
    spheres, normals, gaps = [], [], []
    for axis in range(3):
        if walls >> axis & 1:
            lower, upper = position[:, axis] + 0.5 - radius, box[axis] - 0.5 - position[:, axis] - radius
            for sign, h in ((-1.0, lower), (1.0, upper)):
                n = np.zeros((count, 3))
                n[:, axis] = sign
                spheres.append(np.arange(count))
                normals.append(n)
                gaps.append(h)
    if not spheres:
        return np.zeros(0, int), np.zeros((0, 3)), np.zeros(0)
    return np.concatenate(spheres), np.concatenate(normals), np.concatenate(gaps)


class PairForces(NamedTuple):
    """The contact forces of a sub-step pair by pair (contact_pair_forces): pair (i[p], j[p]) with unit normal n[p]
    from i to j and gap h[p] puts -along[p] n[p] on sphere i and +along[p] n[p] on j (along > 0 pushes them apart);
    wall contact k puts -wall_along[k] wall_normal[k] on sphere wall_sphere[k] (wall_normal towards the wall)."""

    i: np.ndarray
    j: np.ndarray
    n: np.ndarray
    h: np.ndarray
    along: np.ndarray
    wall_sphere: np.ndarray
    wall_normal: np.ndarray
    wall_along: np.ndarray


def joined_pairs(pairs: np.ndarray, sphere_fibre: np.ndarray | None) -> np.ndarray:
    """(P,) bool: which pairs (i, j) are neighbours joined in one fibre (no cohesion between them)."""
    pairs = np.asarray(pairs, int).reshape(-1, 2)
    if sphere_fibre is None or not len(pairs):
        return np.zeros(len(pairs), bool)
    fi, fj = sphere_fibre[pairs[:, 0]], sphere_fibre[pairs[:, 1]]
    return (fi >= 0) & (fi == fj) & (np.abs(pairs[:, 0] - pairs[:, 1]) == 1)


def contact_pair_forces(position: np.ndarray, velocity: np.ndarray, load_force: np.ndarray, mass: np.ndarray,
                        radius: np.ndarray, pairs: np.ndarray, params: ContactParameters, box, walls: int,
                        dt: float, sphere_fibre: np.ndarray | None = None,
                        tangential: np.ndarray | None = None) -> PairForces:
    """Repulsion, cohesion and lubrication of every candidate pair and wall contact for a sub-step of length dt
    (module docstring; contact_forces sums them onto the spheres). position, velocity, load_force: (S, 3); mass,
    radius: (S,); pairs: (P, 2) candidate pairs (i, j); sphere_fibre: (S,) each sphere's fibre (-1: free; None: all
    free), which the cohesion reads for the joined neighbours; tangential: (S, 3) the friction's forces of the
    sub-step (friction_loads), which the lubrication's predicted velocities include as the repulsion's. dt = 0 gives
    the lubrication of the current velocities."""
    pairs = np.asarray(pairs, int).reshape(-1, 2)
    i, j = pairs[:, 0], pairs[:, 1]
    n, h = pair_gaps(position, radius, pairs, box, walls) if len(pairs) else (np.zeros((0, 3)), np.zeros(0))
    w, wn, wh = wall_gaps(position, radius, box, walls)
    along, wall_along = np.zeros(len(h)), np.zeros(len(wh))
    if params.repulsion:
        h_r = params.repulsion_range
        along += np.where(h < h_r, params.stiffness * (h_r - h), 0.0)
        wall_along += np.where(wh < h_r, params.stiffness * (h_r - wh), 0.0)
        if params.damping_ratio > 0.0:  # the dashpot, in the sub-steps that start within h_r (implicit_dashpot)
            def dashpot(reduced, gap, approach):
                return np.where(gap < h_r, _implicit_dashpot(params.damping_ratio, params.stiffness, reduced, dt)
                                * approach, 0.0)

            along += dashpot(mass[i] * mass[j] / (mass[i] + mass[j]), h, ((velocity[i] - velocity[j]) * n).sum(1))
            wall_along += dashpot(mass[w], wh, (velocity[w] * wn).sum(axis=1))
    if params.cohesion != COHESION_NONE:  # the attraction pulls the pair together: negative along
        along -= np.where(joined_pairs(pairs, sphere_fibre), 0.0, params.cohesion_at(h))
    if params.lubrication:
        near, wall_near = h < params.cutoff, wh < params.cutoff
        partners = (np.bincount(i[near], minlength=len(mass)) + np.bincount(j[near], minlength=len(mass))
                    + np.bincount(w[wall_near], minlength=len(mass)))
        repulsion = _summed(PairForces(i, j, n, h, along, w, wn, wall_along), len(mass))
        if tangential is not None:
            repulsion = repulsion + tangential
        predicted = velocity + dt * (load_force + repulsion) / mass[:, None]
        he = np.maximum(h[near], params.saturation_gap)
        a_star = radius[i[near]] * radius[j[near]] / (radius[i[near]] + radius[j[near]])
        zeta = 6.0 * np.pi * params.viscosity * a_star ** 2 * (1.0 / he - 1.0 / params.cutoff)
        split_mass = 1.0 / (partners[i[near]] / mass[i[near]] + partners[j[near]] / mass[j[near]])
        vn = ((predicted[i[near]] - predicted[j[near]]) * n[near]).sum(axis=1)
        along[near] += zeta / (1.0 + zeta * dt / split_mass) * vn
        # sphere-plane: a* = a, the wall at rest along its normal, the sphere's mass split over its partners
        ws = w[wall_near]
        he = np.maximum(wh[wall_near], params.saturation_gap)
        zeta = 6.0 * np.pi * params.viscosity * radius[ws] ** 2 * (1.0 / he - 1.0 / params.cutoff)
        vn = (predicted[ws] * wn[wall_near]).sum(axis=1)
        wall_along[wall_near] += zeta / (1.0 + zeta * dt * partners[ws] / mass[ws]) * vn
    return PairForces(i, j, n, h, along, w, wn, wall_along)


def _summed(forces: PairForces, spheres: int) -> np.ndarray:
    """(S, 3) the pair and wall forces of a PairForces summed onto the spheres."""
    total = np.zeros((spheres, 3))
    np.add.at(total, forces.i, -forces.along[:, None] * forces.n)
    np.add.at(total, forces.j, forces.along[:, None] * forces.n)
    np.add.at(total, forces.wall_sphere, -forces.wall_along[:, None] * forces.wall_normal)
    return total


def contact_forces(position: np.ndarray, velocity: np.ndarray, load_force: np.ndarray, mass: np.ndarray,
                   radius: np.ndarray, pairs: np.ndarray, params: ContactParameters, box, walls: int,
                   dt: float, sphere_fibre: np.ndarray | None = None,
                   tangential: np.ndarray | None = None) -> np.ndarray:
    """Repulsion + lubrication on every sphere, (S, 3), for a sub-step of length dt: the reference of the particle
    kernel's contact phases (module docstring; the wall faces of the wall mask are partners of every sphere).
    position, velocity, load_force: (S, 3); mass, radius: (S,); pairs: (P, 2) candidate pairs (i, j); sphere_fibre
    and tangential as contact_pair_forces'."""
    return _summed(contact_pair_forces(position, velocity, load_force, mass, radius, pairs, params, box, walls, dt,
                                       sphere_fibre, tangential), len(mass))


class FrictionHistory:
    """The tangential springs of the pairs in contact, for the NumPy reference (friction_loads): springs[(i, j)]
    (i < j) is the pair's spring xi as sphere i sees it (sphere j holds -xi); a pair that leaves the repulsion range
    is dropped. The device keeps the same springs in the pairs' partner slots (kernels.contact.friction_loads)."""

    def __init__(self):
        self.springs: dict[tuple, np.ndarray] = {}  # (i, j) pairs, ('wall', i, face) wall contacts


def friction_loads(position: np.ndarray, velocity: np.ndarray, angular_velocity: np.ndarray, mass: np.ndarray,
                   radius: np.ndarray, pairs: np.ndarray, params: ContactParameters, box, walls: int, dt: float,
                   history: FrictionHistory,
                   wall_velocity: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The friction's force and torque on every sphere, (S, 3) each, for a sub-step of length dt from the sub-step's
    start state, updating the springs of `history`: the reference of kernels.contact.friction_loads and
    wall_friction (their docstrings have the law), pair by pair from the first sphere's side, then every sphere
    against the wall faces. wall_velocity: (S, 6, 3) the velocity of each face as each sphere's scene has it (face 2
    axis + side; None: at rest)."""
    force, torque = np.zeros((len(mass), 3)), np.zeros((len(mass), 3))
    pairs = np.asarray(pairs, int).reshape(-1, 2)
    kept = {}
    if len(pairs):
        n_all, h_all = pair_gaps(position, radius, pairs, box, walls)
        for (i, j), n, h in zip(pairs, n_all, h_all, strict=True):
            if h >= params.repulsion_range:
                continue
            key = (i, j) if i < j else (j, i)
            sign = 1.0 if i < j else -1.0
            reduced = mass[i] * mass[j] / (mass[i] + mass[j])
            relative = velocity[i] - velocity[j]
            push = params.stiffness * (params.repulsion_range - h)
            if params.damping_ratio > 0.0:
                push += _implicit_dashpot(params.damping_ratio, params.stiffness, reduced, dt) * relative @ n
            lever = (h + radius[i] + radius[j]) / (radius[i] + radius[j])  # to the contact point: r_i + r_j = |d|
            slip = relative + np.cross((lever * radius[i]) * angular_velocity[i]
                                       + (lever * radius[j]) * angular_velocity[j], n)
            slip = slip - (slip @ n) * n
            xi = sign * history.springs.get(key, np.zeros(3))
            length = np.linalg.norm(xi)
            xi = xi - (xi @ n) * n
            turned = np.linalg.norm(xi)
            if turned > 0.0:
                xi = xi * (length / turned)
            f_t, xi = _coulomb_spring(xi + dt * slip, slip, push, 2.0 / 7.0 * reduced, params, dt)
            kept[key] = sign * xi
            force[i] += f_t
            force[j] -= f_t
            torque[i] += (lever * radius[i]) * np.cross(n, f_t)
            torque[j] += (lever * radius[j]) * np.cross(n, f_t)
    spheres, normals, gaps = wall_gaps(position, radius, box, walls)
    faces = [2 * axis + side for axis in range(3) if walls >> axis & 1 for side in (0, 1)]
    for k, (i, n, h) in enumerate(zip(spheres, normals, gaps, strict=True)):
        if h >= params.repulsion_range:
            continue
        face = faces[k // len(mass)]
        relative = velocity[i] - (0.0 if wall_velocity is None else wall_velocity[i, face])
        push = params.stiffness * (params.repulsion_range - h)
        if params.damping_ratio > 0.0:
            push += _implicit_dashpot(params.damping_ratio, params.stiffness, mass[i], dt) * relative @ n
        lever = radius[i] + h
        slip = relative + np.cross(lever * angular_velocity[i], n)
        slip = slip - (slip @ n) * n
        xi = history.springs.get(("wall", i, face), np.zeros(3))
        f_t, xi = _coulomb_spring(xi - (xi @ n) * n + dt * slip, slip, push, 2.0 / 7.0 * mass[i], params, dt)
        kept[("wall", i, face)] = xi
        force[i] += f_t
        torque[i] += lever * np.cross(n, f_t)
    history.springs = kept
    return force, torque


def _coulomb_spring(xi: np.ndarray, slip: np.ndarray, push: float, tangential_mass: float,
                    params: ContactParameters, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """kernels.contact.coulomb_spring: (F_t, xi') of a grown spring xi, cut to the Coulomb limit."""
    dashpot = 0.0
    if params.damping_ratio > 0.0:
        dashpot = _implicit_dashpot(params.damping_ratio, params.tangential_stiffness, tangential_mass, dt)
    f_t = -params.tangential_stiffness * xi - dashpot * slip
    limit = params.friction * max(push, 0.0)
    magnitude = np.linalg.norm(f_t)
    if magnitude > limit:
        f_t = f_t * (limit / magnitude)
        xi = -(f_t + dashpot * slip) / params.tangential_stiffness
    return f_t, xi


def _implicit_dashpot(damping: float, stiffness: float, reduced, dt: float):
    """kernels.contact.implicit_dashpot: c / (1 + c dt / 2m*), c = 2 zeta sqrt(k m*)."""
    c = 2.0 * damping * np.sqrt(stiffness * reduced)
    return c / (1.0 + c * dt / (2.0 * reduced))
