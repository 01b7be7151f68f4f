"""Rigid spheres coupled to the fluid by multi-direct immersed-boundary forcing (METHOD.md §2-3).

State on the device (S spheres, M markers; float64 for the particle dynamics, METHOD.md §1.4):
    position, velocity, angular_velocity (S,) vec3d; orientation (S,) quatd (body to world)
    hydro_force, hydro_torque (S,) vec3d: the hydrodynamic load of the last step
    marker_direction (M,) vec3 unit vectors; marker_sphere (M,) int32; markers of sphere s are contiguous
Each step, before the fluid step, runs these stages (warpfibre.core.plan; all launches, graph-capturable):
    force_and_sums      N_s x (interpolate, force increment, spread: kernels.ibm.marker_iteration; the first also
                        places the markers, gathers their stencil moments and clears the last step's force), then the
                        per-sphere sums of the loads, the coupling moments and the internal fluid momentum
                        (kernels.ibm.sphere_sums)
    update_free         free spheres: the rigid-body update and move with the implicit marker correction in one
                        launch (kernels.rigid.update_and_correct_kernel)
    advance_particles   with fibres (free spheres are fibres of one): the particle sub-steps (kernels.particle_block,
                        or the NumPy reference between the loads and the velocity record), then
    correct             the implicit marker correction (kernels.ibm.marker_correction_kernel)
N_s + 2 launches for free spheres and an even N_s, N_s + 3 for an odd one (the clearing before the first iteration).
The force field keeps the IB force of the last step until the next step clears it; `release()` clears it at once
(Fluid.settle_forces calls it before the fluid's fields are read between steps).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..kernels import grid, ibm, rigid
from ..setup.derive import ContactParameters
from ..setup.markers import fibonacci_directions, marker_count, marker_retraction, marker_volume
from ..setup.scene import Spheres
from .fibres import FibreSet
from .fluid import Fluid, wp
from .particles import ParticleUpdate

MODES = {"free": rigid.FREE, "fixed": rigid.FIXED, "prescribed": rigid.PRESCRIBED}


@dataclass(frozen=True)
class SphereProperties:
    """Derived per-sphere constants (lattice units)."""

    radius: float
    marker_radius: float
    marker_count: int
    marker_volume: float
    mass: float  # rho_s V
    inertia: float  # (2/5) M a^2
    fluid_mass: float  # rho_f V (rho_f = 1)

    @classmethod
    def of(cls, spec: Spheres, tau: float) -> SphereProperties:
        """The constants of spheres of `spec` in a fluid of relaxation time tau (the retraction may depend on it)."""
        volume = 4.0 / 3.0 * math.pi * spec.radius**3
        mass = spec.density_ratio * volume
        count = marker_count(spec)
        retraction = marker_retraction(spec, tau)
        return cls(
            radius=spec.radius,
            marker_radius=spec.radius - retraction,
            marker_count=count,
            marker_volume=marker_volume(spec.radius, retraction, count),
            mass=mass,
            inertia=0.4 * mass * spec.radius**2,
            fluid_mass=volume,
        )


class SphereSystem:
    """Spheres of one scene (or batch) on the device, and their immersed-boundary coupling to a Fluid.

    Args:
        spec: the [spheres] section.
        centres: (S, 3) initial positions.
        fluid: the Fluid they are coupled to (must have a force field).
        scene_index: (S,) scene of each sphere in a batch (zeros for one scene).
        fibres: the fibre structure when spheres form fibres (every sphere in one; free spheres are fibres of a
            single sphere); the particle update then runs through the fibre solver.
        fibre_options: substeps, quiet_substeps, baumgarte, projection, and solver: 'device'
            (kernels.particle_block, capturable) or 'host' (warpfibre.fibres, NumPy, one copy each way per step).
        contacts: lubrication and repulsion between all spheres (warpfibre.contacts); needs `fibres`.
    """

    #: The (S,) device arrays a run needs to continue (warpfibre.core.state.State): the motion, the internal
    #: momenta of the last step (the rigid-body update differences them) and the last hydrodynamic loads.
    STATE_ARRAYS = ("position", "velocity", "angular_velocity", "orientation", "internal_linear_previous",
                    "internal_angular_previous", "hydro_force", "hydro_torque")

    def __init__(
        self,
        spec: Spheres,
        centres: np.ndarray,
        fluid: Fluid,
        scene_index: np.ndarray | None = None,
        fibres: FibreSet | None = None,
        fibre_options: dict | None = None,
        contacts: ContactParameters | None = None,
    ):
        if not fluid.has_force_field:
            raise ValueError("spheres need a fluid with a force field")
        self.spec = spec
        self.fluid = fluid
        self.device = device = fluid.device
        self.count = s_count = len(centres)
        scenes = np.zeros(s_count, np.int32) if scene_index is None else np.asarray(scene_index, np.int32)
        # per scene of the batch: the marker shell follows each scene's tau (the count does not: markers.marker_count)
        per_scene = [SphereProperties.of(spec, f.tau) for f in fluid.parameters]
        #: the properties of the first scene (all but the marker radius and volume are the same in every scene)
        self.properties = p = per_scene[0]
        self.marker_total = m_count = s_count * p.marker_count

        def array(values, dtype):
            return wp.array(np.asarray(values), dtype=dtype, device=device)

        self.position = array(centres.astype(np.float64), wp.vec3d)
        self.velocity = array(np.tile(np.array(spec.velocity, np.float64), (s_count, 1)), wp.vec3d)
        self.angular_velocity = array(np.tile(np.array(spec.angular_velocity, np.float64), (s_count, 1)), wp.vec3d)
        self.orientation = array(np.tile([0.0, 0.0, 0.0, 1.0], (s_count, 1)), wp.quatd)
        self.hydro_force = wp.zeros(s_count, dtype=wp.vec3d, device=device)
        self.hydro_torque = wp.zeros(s_count, dtype=wp.vec3d, device=device)
        self.sphere_scene = array(scenes, wp.int32)
        self.sphere_radius = array(np.full(s_count, p.radius), wp.float64)
        self.marker_radius = array(np.array([per_scene[b].marker_radius for b in scenes], np.float32), wp.float32)
        self.marker_sphere = array(np.repeat(np.arange(s_count, dtype=np.int32), p.marker_count), wp.int32)
        self.marker_offset = array(np.arange(s_count + 1, dtype=np.int32) * p.marker_count, wp.int32)
        directions = np.tile(fibonacci_directions(p.marker_count), (s_count, 1)).astype(np.float32)
        self.marker_direction = array(directions, wp.vec3)
        self.marker_volume = array(np.repeat(np.array([per_scene[b].marker_volume for b in scenes], np.float32),
                                             p.marker_count), wp.float32)
        self.marker_position = wp.zeros(m_count, dtype=wp.vec3, device=device)
        self.marker_force = wp.zeros(m_count, dtype=wp.vec3, device=device)
        self.sums = wp.zeros(s_count * ibm.SPHERE_SUMS, dtype=wp.float64, device=device)
        self.marker_increment = wp.zeros(m_count, dtype=wp.vec3, device=device)
        self.marker_density = wp.zeros(m_count, dtype=wp.float32, device=device)
        mk = self.markers = ibm.MarkerSet()  # what the correction launches read
        mk.position, mk.sphere, mk.direction = self.marker_position, self.marker_sphere, self.marker_direction
        mk.density, mk.volume, mk.force = self.marker_density, self.marker_volume, self.marker_force
        mk.radius, mk.scene, mk.offset = self.marker_radius, self.sphere_scene, self.marker_offset
        mk.nx, mk.ny, mk.nz = fluid.shape[:3]
        self.velocity_change = wp.zeros(s_count, dtype=wp.vec3d, device=device)
        self.angular_velocity_change = wp.zeros(s_count, dtype=wp.vec3d, device=device)
        self.internal_linear_previous = wp.zeros(s_count, dtype=wp.vec3d, device=device)
        self.internal_angular_previous = wp.zeros(s_count, dtype=wp.vec3d, device=device)
        # last step's, copied by the first iteration for the loads of the step (kernels.rigid.step_loads reads them)
        self.internal_linear_start = wp.zeros(s_count, dtype=wp.vec3d, device=device)
        self.internal_angular_start = wp.zeros(s_count, dtype=wp.vec3d, device=device)
        self.use_internal = 1 if spec.internal_fluid == "integrate" else 0
        if self.use_internal:
            mass, inertia = p.mass, p.inertia
        else:  # rigid-body approximation: effective inertia (METHOD.md §2.6 (a)); every other load uses it too
            mass, inertia = p.mass - p.fluid_mass, p.inertia * (1.0 - 1.0 / spec.density_ratio)
        self.translational_mass = array(np.full(s_count, mass), wp.float64)
        self.rotational_inertia = array(np.full(s_count, inertia), wp.float64)
        gravity = np.array(spec.gravity, np.float64) * (p.mass - p.fluid_mass)  # weight less buoyancy
        self.external_force = array(np.tile(gravity, (s_count, 1)), wp.vec3d)
        self.translation_mode = array(np.full(s_count, MODES[spec.translation], np.int32), wp.int32)
        self.rotation_mode = array(np.full(s_count, MODES[spec.rotation], np.int32), wp.int32)

        widest = max(q.marker_radius for q in per_scene)
        self.half_width = grid.box_half_width(widest)
        self.width = grid.box_width(widest)
        w = self.width
        # multi-direct iterations alternate between the force field and this one (kernels.ibm.marker_iteration)
        self.aux_field = wp.zeros(fluid.force_field.shape if spec.iterations > 1 else (0, 0, 0), dtype=wp.vec3,
                                  device=device)
        mk.aux = self.aux_field  # the correction zeroes it over the stencils
        # pre-IB (u0, rho) at each marker's stencil nodes, gathered by the first iteration of a step
        self.stencil_moments = wp.zeros((m_count, ibm.stencil_width(spec.delta) ** 3), dtype=wp.vec4, device=device)
        self._sums = ibm.sphere_sums_kernel(fluid.walls, fluid.storage)
        self._clear = ibm.clear_stencils_kernel(spec.delta)
        self._correction = ibm.marker_correction_kernel(spec.delta, fluid.walls)
        # the marker kernels run one block of lanes per marker: dim (M, lanes), block_dim = lanes; the sums blocks
        # of lanes over each sphere's box and markers
        self._stencil_launch = ibm.stencil_launch(spec.delta, m_count, device)
        self._sums_launch = ibm.sums_launch(s_count, w, p.marker_count, device)
        st = self.step_sums = ibm.StepSums()
        st.sums = self.sums
        st.internal_linear_previous, st.internal_angular_previous = (self.internal_linear_previous,
                                                                     self.internal_angular_previous)
        st.internal_linear_start, st.internal_angular_start = self.internal_linear_start, self.internal_angular_start
        # by first iteration: two kernels, so neither carries the other's registers (kernels.ibm)
        self._iterations = {first: ibm.marker_iteration_kernel(spec.delta, fluid.walls, first, fluid.storage)
                            for first in (True, False)}
        ld = self.loads = rigid.SphereLoads()  # what both sphere updates read and write (kernels.rigid)
        ld.sums, ld.use_internal, ld.dt = self.sums, int(self.use_internal), 1.0
        ld.internal_linear_previous, ld.internal_angular_previous = (self.internal_linear_previous,
                                                                     self.internal_angular_previous)
        ld.external_force, ld.translational_mass = self.external_force, self.translational_mass
        ld.rotational_inertia = self.rotational_inertia
        ld.velocity_change, ld.angular_velocity_change = self.velocity_change, self.angular_velocity_change
        ld.hydro_force, ld.hydro_torque = self.hydro_force, self.hydro_torque
        self.fibres = fibres
        self.fibre_options = {"substeps": 1, "baumgarte": 0.2, "projection": True, **(fibre_options or {})}
        self.particles = None
        if fibres is not None:
            options = dict(self.fibre_options)
            faces = np.array([q.wall_velocities for q in fluid.parameters], float).reshape(-1, 6, 3)
            self.particles = ParticleUpdate(fibres, np.full(s_count, p.radius), device,
                                            solver=options.pop("solver", "host"), contacts=contacts,
                                            box=fluid.shape[:3] if contacts else None, walls=fluid.walls,
                                            scene_index=scenes, wall_velocity=faces,
                                            **options)
            self.load_force = wp.zeros(s_count, dtype=wp.vec3d, device=device)
            self.load_torque = wp.zeros(s_count, dtype=wp.vec3d, device=device)
            self.effective_mass = wp.zeros(s_count, dtype=wp.float64, device=device)
            self.effective_inertia = wp.zeros(s_count, dtype=wp.mat33d, device=device)
            self.effective_moment = wp.zeros(s_count, dtype=wp.vec3d, device=device)
            c = self.coupling = rigid.SphereCoupling()
            c.loads = self.loads
            c.internal_linear_start, c.internal_angular_start = self.internal_linear_start, self.internal_angular_start
            c.load_force, c.load_torque = self.load_force, self.load_torque
            c.effective_mass, c.effective_inertia = self.effective_mass, self.effective_inertia
            c.effective_moment = self.effective_moment
        elif contacts is not None:
            raise ValueError("contacts act through the particle sub-steps: give the spheres a fibre structure")
        else:
            u = self.free = rigid.FreeSpheres()
            u.loads = self.loads
            u.internal_linear_start, u.internal_angular_start = self.internal_linear_start, self.internal_angular_start
            u.translation_mode, u.rotation_mode = self.translation_mode, self.rotation_mode
            u.position, u.orientation, u.velocity, u.angular_velocity = (self.position, self.orientation,
                                                                         self.velocity, self.angular_velocity)
            self._update_and_correct = rigid.update_and_correct_kernel(spec.delta, fluid.walls)
        if self.use_internal:  # start the internal-momentum history from the initial state (no IB force yet)
            self._sum_loads()  # the sums start at zero
            linear, angular = self.internal_momentum()
            self.internal_linear_previous.assign(linear)
            self.internal_angular_previous.assign(angular)
        fluid.settle_hooks.append(self.release)

    # -- one step ------------------------------------------------------------------------------------------------
    def _force_iteration(self, k: int) -> None:
        """Multi-direct iteration k (0 .. iterations - 1) of this step: the last one writes the force field the fluid
        step reads, the ones before alternate with the auxiliary field (kernels.ibm.marker_iteration_kernel)."""
        force, aux = self.fluid.force_field, self.aux_field
        last = self.spec.iterations - 1
        write = force if (last - k) % 2 == 0 else aux
        first = int(k == 0)
        # the first of an even number of iterations writes the auxiliary field: it can clear the force field too
        self._iterate(first, aux if write is force else force, write, clear_old=first and write is aux)

    def _iterate(self, first: int, read, write, clear_old: bool = False, place: bool = True) -> None:
        """One marker_iteration launch: interpolate with the force in `read`, spread into `write`; first = 1 places
        the markers (unless place is False), gathers their stencil moments, restarts F_l and the sums, copies the
        internal momenta's start values and reads no force; clear_old zeroes the force field over the markers' last
        stencils."""
        f = self.fluid
        wp.launch(
            self._iterations[bool(first)],
            **self._stencil_launch,
            inputs=[
                int(place),
                int(clear_old),
                f.populations,
                f._body_force,
                f._wall_lower,
                f._wall_upper,
                self.marker_position,
                self.marker_sphere,
                self.marker_direction,
                self.marker_radius,
                self.marker_volume,
                self.marker_offset,
                self.position,
                self.velocity,
                self.angular_velocity,
                self.stencil_moments,
                read,
                write,
                f.force_field,
                self.step_sums,
                self.sphere_scene,
                *f.shape,
                self.marker_force,
                self.marker_increment,
                self.marker_density,
            ],
        )

    def _sum_loads(self) -> None:
        """This step's per-sphere sums (kernels.ibm.sphere_sums) into self.sums, which the first iteration zeroed."""
        f = self.fluid
        wp.launch(self._sums, **self._sums_launch,
                  inputs=[f.populations, f._body_force, f._wall_lower, f._wall_upper, f.force_field, self.position,
                          self.sphere_radius, self.sphere_scene, self.half_width, self.width, *f.shape,
                          self.use_internal, self.marker_position, self.marker_force, self.marker_volume,
                          self.marker_density, self.marker_offset, self.sums])

    def internal_momentum(self) -> tuple[np.ndarray, np.ndarray]:
        """(S, 3) fluid momentum and angular momentum inside each sphere from the last sums (host copies)."""
        sums = self.sums.numpy().reshape(self.count, ibm.SPHERE_SUMS)
        lin, ang = ibm.INTERNAL_LINEAR, ibm.INTERNAL_ANGULAR
        return sums[:, lin:lin + 3].copy(), sums[:, ang:ang + 3].copy()

    # -- the stages of a step (warpfibre.core.plan): `step` is the lattice step they record ----------------------
    def force_and_sums(self, step: int = 0) -> None:
        """This step's multi-direct iterations into the force field and the per-sphere sums (kernels.ibm)."""
        if self.spec.iterations % 2:  # the first iteration writes the force field: clear it beforehand
            self.release()
        for k in range(self.spec.iterations):
            self._force_iteration(k)
        self._sum_loads()

    def update_free(self, step: int = 0) -> None:
        """Free spheres: the rigid-body update, the move and the implicit marker correction, one launch
        (kernels.rigid.update_and_correct_kernel)."""
        f = self.fluid
        wp.launch(self._update_and_correct, **self._stencil_launch, inputs=[self.free, self.markers, f.force_field])

    def advance_particles(self, step: int) -> None:
        """Particle sub-steps with the fibre joints (every sphere belongs to a fibre, free spheres to fibres of one)
        and the contacts, on the device or the host (warpfibre.core.particles; the pair list is rebuilt when `step`
        is a multiple of its interval). The loads and the velocity record (kernels.rigid) run inside the one-block
        particle kernel, or as launches of their own around the host solve."""
        state = (self.position, self.velocity, self.angular_velocity, self.orientation)
        coefficients = (self.load_force, self.load_torque, self.effective_mass, self.effective_inertia,
                        self.effective_moment)
        if self.particles.device_fibres is not None:
            self.particles.advance(*coefficients, *state, step=step, coupling=self.coupling)
            return
        launch = dict(dim=self.count, device=self.device, inputs=[self.coupling, self.velocity, self.angular_velocity])
        wp.launch(rigid.sphere_loads_and_masses, **launch)
        self.particles.advance(*coefficients, *state, step=step)
        wp.launch(rigid.record_velocity_changes, **launch)

    def correct(self, step: int = 0) -> None:
        """Marker increments that make the fluid follow the implicit part of the particle update (momentum balance),
        from velocity_change / angular_velocity_change (kernels.ibm.marker_correction_kernel)."""
        f = self.fluid
        wp.launch(self._correction, **self._stencil_launch,
                  inputs=[self.markers, self.velocity_change, self.angular_velocity_change, f.force_field])

    @property
    def device_fibres(self):
        """The device fibre solver, or None (host solver or no fibres)."""
        return None if self.particles is None else self.particles.device_fibres

    def fibre_step(self):
        """Joint forces and torques of the last step (host solver: kept; device solver: read back)."""
        return self.particles.step_result()

    def release(self) -> None:
        """Clear the IB force of the last step now, over the markers' stencils (the next step's first iteration
        would): before the fluid's fields are read between steps, so that they hold no spent IB force."""
        if self.count:
            wp.launch(self._clear, **self._stencil_launch,
                      inputs=[self.marker_position, self.marker_sphere, self.sphere_scene, *self.fluid.shape,
                              self.fluid.force_field])

    # -- looking at it -------------------------------------------------------------------------------------------
    def state(self) -> dict[str, np.ndarray]:
        """Host copies of the sphere state and last hydrodynamic loads."""
        return {
            "position": self.position.numpy(),
            "velocity": self.velocity.numpy(),
            "angular_velocity": self.angular_velocity.numpy(),
            "orientation": self.orientation.numpy(),
            "hydro_force": self.hydro_force.numpy(),
            "hydro_torque": self.hydro_torque.numpy(),
        }

    def stresslets(self, offsets: np.ndarray | None = None) -> np.ndarray:
        """(S, 3, 3) the spheres' stresslets from the markers' forces of the last step (warpfibre.core.rheology);
        with offsets (S, 3) from their bodies' centres (rheology.chain_offsets), their shares of the bodies'."""
        from .rheology import sphere_stresslets

        return sphere_stresslets(self.marker_force.numpy(), self.marker_volume.numpy(), self.marker_direction.numpy(),
                                 self.marker_radius.numpy(), self.properties.marker_count, offsets)

    def momentum(self) -> np.ndarray:
        """Total particle momentum (3,) as the chosen internal-fluid treatment books it.

        (b) integrate: M_p U_p minus the fluid momentum inside the spheres (which the fluid total counts).
        (a) rigid: (M_p - rho_f V) U_p.
        """
        u = self.velocity.numpy().sum(axis=0)
        if self.use_internal:
            return self.properties.mass * u - self.internal_linear_previous.numpy().sum(axis=0)
        return (self.properties.mass - self.properties.fluid_mass) * u
