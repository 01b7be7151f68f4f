"""The particle sub-steps of one lattice step: the fibre joint solver (device or host) with or without contacts.

SphereSystem calls it with the hydrodynamic loads of the step; tests and `warpfibre validate contacts` call it
directly, without fluid (granular runs: the loads are whatever the caller gives).

On the device the whole step is one launch of one thread block (kernels.particle_block): its threads share each
phase of every sub-step, contacts included, and meet at barriers between them; it stays inside the captured step.
On the host (the NumPy reference, warpfibre.fibres.advance_chains) the state is copied to the host and back. The
pair list is rebuilt on the device every few lattice steps (warpfibre.contacts says why that is safe).
"""

from __future__ import annotations

import numpy as np

from ..setup.derive import ContactParameters
from .contacts import ContactForces, FrictionHistory, contact_forces, friction_loads, pair_gaps, wall_gaps
from .fibres import ChainState, FibreSet, StepResult, advance_chains, fibre_subset
from .fluid import wp

#: The state and load arrays of ParticleUpdate.advance in its argument order (granular_update's dict keys).
ADVANCE_ARGUMENTS = ("load_force", "load_torque", "mass", "inertia", "moment", "position", "velocity",
                     "angular_velocity", "orientation")


class ParticleUpdate:
    """Advances all spheres (every sphere in a fibre; free spheres are fibres of one) by one lattice step.

    Args:
        fibres: the fibre structure.
        radius: (S,) sphere radii.
        device: Warp device of the state arrays.
        substeps, baumgarte, projection: the fibre solver options (warpfibre.fibres.advance_chains).
        quiet_substeps: with contacts, the sub-steps of a lattice step in which no listed pair is within the
            contacts' engage_gap (the adaptive sub-steps, kernels.contact); None: always `substeps`.
        solver: 'device' (kernels.particle_block, capturable) or 'host' (NumPy, one copy each way per step).
        contacts: contact parameters, or None for no contacts.
        box: (3,) periodic box lengths; walls: the wall mask, bit k for walls normal to axis k (contacts only).
        scene_index: (S,) scene of each sphere in a batch (contacts pair spheres of one scene only).
        wall_velocity: (B, 6, 3) each scene's wall face velocities (face 2 axis + side), for the friction against
            the walls; None: at rest.
    """

    def __init__(self, fibres: FibreSet, radius: np.ndarray, device: str, substeps: int = 1, baumgarte: float = 0.2,
                 projection: bool = True, solver: str = "host", contacts: ContactParameters | None = None,
                 box=None, walls: int = 0, scene_index: np.ndarray | None = None,
                 quiet_substeps: int | None = None, wall_velocity: np.ndarray | None = None):
        self.fibres, self.device = fibres, device
        self.radius = np.asarray(radius, float)
        self.substeps, self.baumgarte, self.projection = int(substeps), float(baumgarte), bool(projection)
        self.quiet_substeps = min(int(quiet_substeps or substeps), self.substeps) if contacts is not None else (
            self.substeps)
        self.device_fibres = None
        if solver == "device":
            from .fibre_device import DeviceFibres

            self.device_fibres = DeviceFibres(fibres, len(self.radius), device)
        self.contacts = None
        if contacts is not None:
            self.box, self.walls = np.asarray(box, float), int(walls)
            self.sphere_fibre = fibres.sphere_fibre(len(self.radius))
            self.contacts = ContactForces(contacts, self.radius, self.box, self.walls, device,
                                          scene_index=scene_index, sphere_fibre=self.sphere_fibre,
                                          wall_velocity=wall_velocity)
            # each sphere's wall face velocities, (S, 6, 3), for the host path's friction
            self.sphere_wall_velocity = self.contacts.wall_velocity_host[self.contacts.pairs.scene_index]
        self.rebuild_every = contacts.rebuild_every if contacts is not None else 1
        #: the host path's tangential springs (contacts.friction), per first sphere of the part a step advances
        self.friction_history: dict[int, FrictionHistory] = {}
        self._list_stale = True
        self.last_step: StepResult | None = None

    def advance(self, load_force, load_torque, mass, inertia, moment, position, velocity, angular_velocity,
                orientation, dt: float = 1.0, step: int | None = None, coupling=None) -> None:
        """Advance the state by dt in self.substeps sub-steps (self.quiet_substeps when no contact pair is engaged;
        in a batch, each scene by its own pairs), in place.

        step: the lattice step's index; the contact pair list is rebuilt when it is a multiple of rebuild_every
        (None: every call) or stale (mark_stale; in a Simulation, refresh made it already where `step` is not a
        rebuild step). coupling: kernels.rigid.SphereCoupling, device solver
        only: the kernel first computes the loads and masses from the IB sums into its arrays (which the load and
        mass arguments must be) and records the velocity changes at the end.

        Args:
            load_force, load_torque: (S,) vec3d loads held over the step (hydrodynamic + external).
            mass: (S,) float64 translational masses; inertia: (S,) mat33d; moment: (S,) vec3d (kernels.rigid).
            position, velocity, angular_velocity: (S,) vec3d; orientation: (S,) quatd (updated in place).
        """
        if coupling is not None and self.device_fibres is None:
            raise ValueError("the IB coupling runs inside the particle kernel: the device solver only")
        n, quiet = self.substeps, self.quiet_substeps
        if self.contacts is not None and (step is None or self._list_stale or step % self.rebuild_every == 0):
            self.contacts.update(position)
            self._list_stale = False
        if self.device_fibres is not None:
            self.device_fibres.advance_step(load_force, load_torque, mass, inertia, moment, position, velocity,
                                            angular_velocity, orientation, dt=dt, substeps=n, baumgarte=self.baumgarte,
                                            projection=self.projection, contacts=self.contacts, coupling=coupling,
                                            quiet_substeps=quiet)
            return
        state = ChainState(position=position.numpy(), velocity=velocity.numpy(),
                           angular_velocity=angular_velocity.numpy(), orientation=orientation.numpy())
        loads = {"force": load_force.numpy(), "torque": load_torque.numpy(), "mass": mass.numpy(),
                 "inertia": inertia.numpy(), "moment": moment.numpy()}
        if self.contacts is None:
            self.last_step = self._host_step(self.fibres, slice(None), n, None, state, loads, dt)
        else:
            pairs = self.contacts.pairs.pair_array()
            counts = np.full(self.contacts.scenes, n)
            if quiet < n:  # the adaptive sub-steps per scene, as kernels.contact.plan_substeps decides on the device
                _, gaps = pair_gaps(state.position, self.radius, pairs, self.box, self.walls)
                engage = self.contacts.params.engage_gap
                engaged = np.zeros(len(counts), bool)
                engaged[self.contacts.pairs.scene_index[pairs[gaps < engage, 0]]] = True
                near_wall, _, wall_gap = wall_gaps(state.position, self.radius, self.box, self.walls)
                engaged[self.contacts.pairs.scene_index[near_wall[wall_gap < engage]]] = True
                counts = np.where(engaged, n, quiet)
            if np.all(counts == counts[0]):
                self.last_step = self._host_step(self.fibres, slice(None), int(counts[0]), pairs, state, loads, dt)
            else:  # a batch whose scenes run different counts: each scene on its own, as alone
                self.last_step = self._host_scenes(counts, pairs, state, loads, dt)
        for array, values in ((position, state.position), (velocity, state.velocity),
                              (angular_velocity, state.angular_velocity), (orientation, state.orientation)):
            array.assign(values)

    def _host_step(self, fibres: FibreSet, spheres: slice, n: int, pairs: np.ndarray | None, state: ChainState,
                   loads: dict, dt: float) -> StepResult:
        """The NumPy step of `fibres`, whose spheres are state's `spheres` (updated in place), in n sub-steps; pairs
        (P, 2): their contact pairs, numbered within `spheres` (None: no contacts)."""
        part = ChainState(*(getattr(state, k)[spheres] for k in ("position", "velocity", "angular_velocity",
                                                                 "orientation")))
        force, mass = loads["force"][spheres], loads["mass"][spheres]
        contact = None
        if pairs is not None:
            radius, params, sphere_fibre = self.radius[spheres], self.contacts.params, self.sphere_fibre[spheres]
            history = self.friction_history.setdefault(spheres.start or 0, FrictionHistory())
            faces = self.sphere_wall_velocity[spheres]

            def contact(s: ChainState, dts: float):
                if params.friction == 0.0:
                    return contact_forces(s.position, s.velocity, force, mass, radius, pairs, params, self.box,
                                          self.walls, dts, sphere_fibre)
                tangential, torque = friction_loads(s.position, s.velocity, s.angular_velocity, mass, radius, pairs,
                                                    params, self.box, self.walls, dts, history, faces)
                normal = contact_forces(s.position, s.velocity, force, mass, radius, pairs, params, self.box,
                                        self.walls, dts, sphere_fibre, tangential)
                return normal + tangential, torque

        result = advance_chains(fibres, part, force, loads["torque"][spheres], mass, loads["inertia"][spheres], dt=dt,
                                substeps=n, baumgarte=self.baumgarte, projection=self.projection,
                                moment=loads["moment"][spheres], contacts=contact)
        for k in ("position", "velocity", "angular_velocity", "orientation"):
            getattr(state, k)[spheres] = getattr(part, k)
        return result

    def _host_scenes(self, counts: np.ndarray, pairs: np.ndarray, state: ChainState, loads: dict,
                     dt: float) -> StepResult:
        """_host_step for each scene b of a batch in counts[b] sub-steps (its spheres and fibres are contiguous), the
        joint forces gathered into one StepResult of all fibres."""
        sphere_scene = self.contacts.pairs.scene_index
        fibre_edges = np.searchsorted(sphere_scene[self.fibres.start], np.arange(len(counts) + 1))
        sphere_edges = np.searchsorted(sphere_scene, np.arange(len(counts) + 1))
        shape = (self.fibres.count, self.fibres.max_joints, 3)
        out = StepResult(joint_force=np.zeros(shape), joint_torque=np.zeros(shape),
                         bending_energy=np.zeros(self.fibres.count))
        pair_scene = sphere_scene[pairs[:, 0]]
        for b, n in enumerate(counts):
            f0, f1, s0, s1 = fibre_edges[b], fibre_edges[b + 1], sphere_edges[b], sphere_edges[b + 1]
            if f1 == f0:
                continue
            part = self._host_step(fibre_subset(self.fibres, f0, f1), slice(s0, s1), int(n),
                                   pairs[pair_scene == b] - s0, state, loads, dt)
            k = part.joint_force.shape[1]
            out.joint_force[f0:f1, :k], out.joint_torque[f0:f1, :k] = part.joint_force, part.joint_torque
            out.bending_energy[f0:f1] = part.bending_energy
        return out

    def mark_stale(self) -> None:
        """The positions were written outside a step: the contact pair list must be rebuilt before the next one."""
        self._list_stale = True

    def refresh(self, position, next_step: int) -> None:
        """Rebuild the pair list now if it is stale (at the start, after mark_stale) and lattice step `next_step`
        would not rebuild it anyway. Outside a recorded step: warpfibre.core.simulation.Simulation.advance calls it
        before it records or replays steps, so that a captured graph never bakes in a rebuild that only one step
        needed."""
        if self.contacts is not None and self._list_stale and next_step % self.rebuild_every != 0:
            self.contacts.update(position)
            self._list_stale = False

    def step_result(self) -> StepResult | None:
        """Joint forces and torques of the last step (host solver: kept; device solver: read back)."""
        if self.device_fibres is not None:
            return self.device_fibres.step_result()
        return self.last_step

    def check(self, position) -> bool:
        """Host check every K steps: grow the contact slots (cells, partners) on overflow (True: arrays changed, so a
        captured graph must be captured again)."""
        return self.contacts is not None and self.contacts.check(position)


def granular_update(position: np.ndarray, radius: np.ndarray, mass: np.ndarray, box, contacts: ContactParameters,
                    device: str, substeps: int, solver: str = "device", velocity: np.ndarray | None = None,
                    fibres: FibreSet | None = None, quiet_substeps: int | None = None, projection: bool = True,
                    walls: int = 0, wall_velocity: np.ndarray | None = None):
    """A ParticleUpdate and its device state for spheres without fluid (tests, validate contacts): every sphere a
    fibre of one unless `fibres` is given; inertia (2/5) M a^2, no IB moment; quiet_substeps, projection and walls
    (the wall mask: the faces at -1/2 and box - 1/2 of its axes are contact partners) as ParticleUpdate's;
    wall_velocity: (6, 3) the faces' velocities (face 2 axis + side), which the friction reads.

    Returns:
        (update, arrays) with arrays a dict of the state and load arrays advance() takes, by argument name
        (ADVANCE_ARGUMENTS).
    """
    from .fibres import build_fibres

    count = len(position)
    if fibres is None:
        fibres = build_fibres([(p[None, :], np.empty((0, 3))) for p in position], ["flexible"] * count,
                              [0.0] * count, [1.0] * count)
    update = ParticleUpdate(fibres, radius, device, substeps=substeps, solver=solver, contacts=contacts, box=box,
                            quiet_substeps=quiet_substeps, projection=projection, walls=walls,
                            wall_velocity=None if wall_velocity is None else np.reshape(wall_velocity, (1, 6, 3)))

    def vec(values):
        return wp.array(np.asarray(values, float), dtype=wp.vec3d, device=device)

    zeros = np.zeros((count, 3))
    arrays = {"load_force": vec(zeros), "load_torque": vec(zeros),
              "mass": wp.array(np.asarray(mass, float), dtype=wp.float64, device=device),
              "inertia": wp.array(np.array([np.eye(3) * 0.4 * m * r * r for m, r in zip(mass, radius, strict=True)]),
                                  dtype=wp.mat33d, device=device),
              "moment": vec(zeros), "position": vec(position), "velocity": vec(zeros if velocity is None else velocity),
              "angular_velocity": vec(zeros),
              "orientation": wp.array(np.tile([0.0, 0.0, 0.0, 1.0], (count, 1)), dtype=wp.quatd, device=device)}
    return update, arrays
