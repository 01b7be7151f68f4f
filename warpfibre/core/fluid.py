"""The lattice-Boltzmann fluid: populations on the device and the launches that advance and read them.

Shapes (B scenes side by side along x, DESIGN.md principle 5):
    populations     (19, B*nx, ny, nz) deviations from the weights, two buffers, stored as float32 or in 16 bits
                    (parameters.storage, kernels.storage: storage_dtype), read back as float32 by decode()
    force_field     (B*nx, ny, nz) vec3 float32 force density, only when the scene has one
    density         (B*nx, ny, nz) float32, velocity (B*nx, ny, nz) vec3: filled by moments()
    forcing_state   (B, kernels.forcing.FORCING_STATE) float64, linear forcing of turbulence scenes only
Per-scene run-time numbers are (B,) arrays, so changing them never recompiles a kernel.
"""

from __future__ import annotations

import math
import os

import numpy as np

from ..runtime import init_warp
from ..setup.derive import FluidParameters

wp = init_warp()

from ..kernels import forcing as kf  # noqa: E402
from ..kernels import lbm  # noqa: E402
from ..kernels import storage as ks  # noqa: E402
from ..kernels.blocks import block_lanes  # noqa: E402
from ..kernels.grid import NO_WALLS  # noqa: E402
from ..kernels.lattice import Q  # noqa: E402
from ..kernels.near import BRICK_NODES, NearSet  # noqa: E402


class Fluid:
    """Populations and the fused stream-collide for one batch of scenes with one structure.

    Args:
        parameters: per-scene fluid parameters (one per scene of the batch; structure must agree).
        shape: (nx, ny, nz) nodes of one scene.
        device: Warp device alias.
        force_field: allocate and read a per-node force field (immersed boundaries, tests).
        block_dim: CUDA threads per block of the stream-collide launch (a tuning knob for the benchmark; the split
            step's far launch takes warpfibre.near.FAR_BLOCK_THREADS instead).
    """

    def __init__(self, parameters: list[FluidParameters] | FluidParameters, shape: tuple[int, int, int], device: str,
                 force_field: bool = False, block_dim: int = 256):
        self.parameters = [parameters] if isinstance(parameters, FluidParameters) else list(parameters)
        masks = {p.wall_mask for p in self.parameters}
        if len(masks) != 1:
            raise ValueError("all scenes of a batch must have walls on the same axes")
        #: the wall mask the kernels compile for (bit k: half-way walls normal to axis k; 0: fully periodic)
        self.walls = masks.pop()
        forced = {p.turbulence is not None for p in self.parameters}
        if len(forced) != 1:
            raise ValueError("all scenes of a batch must have linear forcing, or none")
        self.linear_forcing = forced.pop()
        storages = {p.storage for p in self.parameters}
        if len(storages) != 1:
            raise ValueError("all scenes of a batch must store their populations alike (fluid.storage)")
        #: how the populations are stored ('fp32', 'fp16s', 'fp16c'; kernels.storage): a compile-time choice
        self.storage = ks.check_storage(storages.pop())
        intervals = {p.turbulence.update_every for p in self.parameters if p.turbulence is not None}
        if len(intervals) > 1:
            raise ValueError("all scenes of a batch must share turbulence.update_every")
        #: steps per forcing update (kernels.forcing): the fused kernel reduces on the last step of each cycle only
        self.update_every = intervals.pop() if intervals else 1
        self.shape = tuple(int(n) for n in shape)
        self.batch = len(self.parameters)
        self.device = device
        self.has_force_field = force_field
        nx, ny, nz = self.shape
        # the block reductions of the forcing and the statistics need blocks that never straddle two scenes
        self.block_dim = math.gcd(block_dim, nx * ny * nz) if self.linear_forcing else block_dim
        self._reduce_block = math.gcd(256, nx * ny * nz)
        field_shape = (self.batch * nx, ny, nz)
        self._buffers = [wp.zeros((Q, *field_shape), dtype=ks.population_dtype(self.storage), device=device)
                         for _ in range(2)]
        self._first_buffer = self._buffers[0]
        self.force_field = wp.zeros(field_shape if force_field else (0, 0, 0), dtype=wp.vec3, device=device)
        #: callables that clear a force the last step has spent (SphereSystem.release: the IB force stays in the
        #: field until the next step clears it), run before the force field is read between steps
        self.settle_hooks: list = []
        self.density = wp.zeros(field_shape, dtype=wp.float32, device=device)
        self.velocity = wp.zeros(field_shape, dtype=wp.vec3, device=device)
        self.step_counter = wp.zeros(1, dtype=wp.int32, device=device)
        #: the stochastic rounding's seeds of 16-bit storage (kernels.lbm: slot phase is this step's, the step writes
        #: the next one into the other slot)
        self.dither_seed = wp.zeros(2, dtype=wp.int32, device=device)
        self._totals = wp.zeros((self.batch, 5), dtype=wp.float64, device=device)
        self._speed_max = wp.zeros(self.batch, dtype=wp.float32, device=device)
        self._nonfinite = wp.zeros(self.batch, dtype=wp.int32, device=device)
        self._density_min = wp.zeros(self.batch, dtype=wp.float32, device=device)
        self._density_max = wp.zeros(self.batch, dtype=wp.float32, device=device)
        self._omega_plus = wp.zeros(self.batch, dtype=wp.float32, device=device)
        self._omega_minus = wp.zeros(self.batch, dtype=wp.float32, device=device)
        self._body_force = wp.zeros(self.batch, dtype=wp.vec3, device=device)
        # row k: the velocity of the face at -1/2 (lower) or n_k - 1/2 (upper) normal to axis k
        self._wall_lower = wp.zeros(self.batch, dtype=wp.mat33, device=device)
        self._wall_upper = wp.zeros(self.batch, dtype=wp.mat33, device=device)
        rows = self.batch if self.linear_forcing else 0
        self.forcing_state = wp.zeros((rows, kf.FORCING_STATE), dtype=wp.float64, device=device)
        self._forcing_parameters = wp.zeros((rows, kf.FORCING_PARAMETERS), dtype=wp.float64, device=device)
        self._step_sums = wp.zeros(rows * kf.STEP_SUMS, dtype=wp.float64, device=device)
        self._statistics_sums = wp.zeros(self.batch * kf.STATISTICS_SUMS, dtype=wp.float64, device=device)
        self._gradient_sums = wp.zeros(self.batch, dtype=wp.float64, device=device)
        self.set_parameters(self.parameters)
        self._stream_collide = lbm.stream_collide_kernel(self.walls, force_field, self.linear_forcing,
                                                         storage=self.storage)
        self._stream_collide_plain = (lbm.stream_collide_kernel(self.walls, force_field, True, reduce_sums=False,
                                                                storage=self.storage)
                                      if self.linear_forcing and self.update_every > 1 else self._stream_collide)
        self._no_near = NearSet()  # the "all" launches read no near set
        self._split_kernels: dict[bool, tuple] = {}  # the split step's (far, near) kernels by reduce_sums, when used
        self._lanes = block_lanes(device, BRICK_NODES)  # the near launch's block (CPU: 1 wide unless kernels.blocks)
        self._moments = lbm.moments_kernel(self.walls, force_field, self.storage)
        self._init = lbm.equilibrium_init_kernel(force_field, self.storage)
        self.launch_dim = (self.batch, nx, ny, nz)

    @property
    def phase(self) -> int:
        """0 while the first buffer holds the current populations, 1 while the second does."""
        return 0 if self._buffers[0] is self._first_buffer else 1

    @property
    def current_seed(self):
        """The stochastic rounding's seed of the next step, a (1,) view of dither_seed (checkpointed: a resumed run
        rounds as the uninterrupted one does, whichever buffer phase it resumes in)."""
        return self.dither_seed[self.phase : self.phase + 1]

    @property
    def populations(self):
        """The buffer holding the current post-collision populations."""
        return self._buffers[0]

    @property
    def node_count(self) -> int:
        return self.batch * int(np.prod(self.shape))

    def set_parameters(self, parameters: list[FluidParameters]) -> None:
        """Copy the per-scene run-time numbers to the device (no recompilation)."""
        self.parameters = list(parameters)
        self._omega_plus.assign(np.array([p.omega_plus for p in parameters], dtype=np.float32))
        self._omega_minus.assign(np.array([p.omega_minus for p in parameters], dtype=np.float32))
        self._body_force.assign(np.array([p.body_force for p in parameters], dtype=np.float32))
        faces = np.array([p.wall_velocities for p in parameters], dtype=np.float32)  # (B, axis, side, 3)
        self._wall_lower.assign(np.ascontiguousarray(faces[:, :, 0, :]))
        self._wall_upper.assign(np.ascontiguousarray(faces[:, :, 1, :]))
        if self.linear_forcing:
            rows = np.zeros((self.batch, kf.FORCING_PARAMETERS))
            for row, p in zip(rows, parameters, strict=True):
                t = p.turbulence
                row[kf.COEFFICIENT] = t.forcing_coefficient
                row[kf.TARGET_ENERGY] = t.target_energy
                row[kf.CONTROL_RATE] = t.control_rate
                row[kf.SCHEME] = kf.CB if t.scheme == "cb" else kf.RM
                row[kf.HOLD] = kf.HOLD_BOTH if t.hold == "both" else kf.HOLD_ENERGY
            self._forcing_parameters.assign(rows)

    def initialise(self, velocity: np.ndarray | None = None, density: np.ndarray | None = None) -> None:
        """Set the populations to the equilibrium of the given fields.

        Args:
            velocity: (B*nx, ny, nz, 3) physical (shifted) velocity; zero if None.
            density: (B*nx, ny, nz) density; one if None.
        """
        self.settle_forces()
        field_shape = self.density.shape
        rho = np.ones(field_shape, np.float32) if density is None else np.asarray(density, np.float32)
        u = np.zeros((*field_shape, 3), np.float32) if velocity is None else np.asarray(velocity, np.float32)
        self.density.assign(rho)
        self.velocity.assign(u)
        wp.launch(self._init, dim=self.launch_dim, device=self.device,
                  inputs=[self.density, self.velocity, self.force_field, self._body_force, self.shape[0],
                          self._buffers[0]])
        self.step_counter.zero_()
        self.dither_seed.zero_()
        if self.linear_forcing:
            self._start_forcing(rho, u)

    def _start_forcing(self, rho: np.ndarray, u: np.ndarray) -> None:
        """Forcing state of the first step from the initial fields (float64 on the host): the mean, k, A_eff.

        The first step applies the equilibrium's physical velocity; the linear force's own shift is neglected
        there (one step, a relative error of order A).
        """
        nx = self.shape[0]
        state = np.zeros((self.batch, kf.FORCING_STATE))
        for b, p in enumerate(self.parameters):
            r = rho[b * nx : (b + 1) * nx].astype(np.float64)
            v = u[b * nx : (b + 1) * nx].astype(np.float64)
            mass = r.sum()
            momentum = (r[..., None] * v).reshape(-1, 3).sum(axis=0)
            energy = 0.5 * (np.sum(r[..., None] * v * v) - momentum @ momentum / mass) / mass
            t = p.turbulence
            coefficient = t.forcing_coefficient
            if t.scheme == "cb" and energy > 0.0:
                coefficient *= t.target_energy / energy
            state[b, kf.A_EFF] = coefficient
            state[b, kf.MEAN_X : kf.MEAN_Z + 1] = momentum / mass
            state[b, kf.ENERGY] = energy
            state[b, kf.SMOOTH_ENERGY] = energy
            state[b, kf.GAIN] = 1.0
            state[b, kf.POWER] = 2.0 * coefficient * energy  # what Fluid.forcing() adds up until the first update
        self.forcing_state.assign(state)

    def updates_forcing(self, step: int) -> bool:
        """Whether lattice step `step` (0-based) reduces the forcing sums and updates the forcing state: the last step
        of each cycle of update_every steps."""
        return self.linear_forcing and (step + 1) % self.update_every == 0

    def step(self, step: int, near: NearSet | None = None, capacity: int = 0, join=None, far_blocks: int = 0,
             far_block_dim: int = 256) -> None:
        """Lattice step `step` (0-based): one fused stream-collide with the current force field; swaps the buffers
        (graph-capturable). In a turbulence scene, one step in update_every also sums k and the mean and updates the
        forcing state: which one follows from `step` alone, so recording the launches of a step changes no counter.

        near (warpfibre.near.NearRegion): split the step into the far launch (every node outside near's bricks, no
        force field; far_blocks > 0 caps its CUDA blocks of far_block_dim threads, so that kernels of another
        stream find room beside it), then join() (the caller's stream join), then the near launch over near's listed
        bricks (capacity: the list's length)."""
        src, dst = self._buffers
        update = self.updates_forcing(step)
        reduce = update or not self.linear_forcing
        inputs = [src, dst, self.force_field, self._omega_plus, self._omega_minus, self._body_force,
                  self._wall_lower, self._wall_upper, self.forcing_state, self._step_sums, self.step_counter,
                  self.dither_seed, self.phase, *self.shape]
        if near is None:
            kernel = self._stream_collide if reduce else self._stream_collide_plain
            wp.launch(kernel, dim=self.launch_dim, device=self.device, block_dim=self.block_dim,
                      inputs=[*inputs, self._no_near])
        else:
            if reduce not in self._split_kernels:
                self._split_kernels[reduce] = tuple(
                    lbm.stream_collide_kernel(self.walls, self.has_force_field, self.linear_forcing,
                                              reduce_sums=reduce, region=region, storage=self.storage)
                    for region in ("far", "near"))
            far, near_kernel = self._split_kernels[reduce]
            far_dim = math.gcd(far_block_dim, int(np.prod(self.shape))) if self.linear_forcing else far_block_dim
            # far_blocks counts blocks of far_block_dim threads: smaller blocks (a scene size with few factors of 2)
            # get proportionally more, so that the far launch keeps its threads
            wp.launch(far, dim=self.launch_dim, device=self.device, block_dim=far_dim, inputs=[*inputs, near],
                      max_blocks=far_blocks * (far_block_dim // far_dim))
            if join is not None:
                join()
            wp.launch(near_kernel, dim=(capacity, BRICK_NODES), device=self.device, block_dim=self._lanes,
                      inputs=[*inputs, near])
        self._buffers.reverse()
        if update:
            wp.launch(kf.update_forcing, dim=self.batch, device=self.device,
                      inputs=[self._step_sums, self._forcing_parameters, self.forcing_state,
                              float(np.prod(self.shape)), self.update_every])

    def settle_forces(self) -> None:
        """Clear whatever force the last step spent and left in the force field (settle_hooks)."""
        for hook in self.settle_hooks:
            hook()

    def turbulence_sums(self) -> dict[str, np.ndarray]:
        """Per-scene float64 sums over the current state, one pass on the device and a small read-back.

        Returns (per scene, (B,) or (B, 3)): mass, mean_velocity, component_variance <u_i'^2> (density-weighted,
        about the mean), strain_square <S:S> from the non-equilibrium stress (kernels.lbm.statistics_kernel) and,
        in a fully periodic box, strain_square_gradient <S:S> from fourth-order central differences of the velocity
        (kernels.forcing.strain_square_sums; NaN with walls). Leaves the velocity field filled.
        """
        self.settle_forces()
        kernel = lbm.statistics_kernel(self.walls, self.has_force_field, self.linear_forcing, self.storage)
        self._statistics_sums.zero_()
        wp.launch(kernel, dim=self.launch_dim, device=self.device, block_dim=self._reduce_block,
                  inputs=[self._buffers[0], self.force_field, self._body_force, self._wall_lower, self._wall_upper,
                          self._omega_plus, self.forcing_state, *self.shape, self._statistics_sums, self.velocity])
        nodes = float(np.prod(self.shape))
        gradient = np.full(self.batch, np.nan)
        if self.walls == NO_WALLS and min(self.shape) >= 5:
            self._gradient_sums.zero_()
            wp.launch(kf.strain_square_sums, dim=self.launch_dim, device=self.device, block_dim=self._reduce_block,
                      inputs=[self.velocity, *self.shape, self._gradient_sums])
            gradient = self._gradient_sums.numpy() / nodes
        sums = self._statistics_sums.numpy().reshape(self.batch, kf.STATISTICS_SUMS)
        mass = nodes + sums[:, 0]
        mean = sums[:, 1:4] / mass[:, None]
        variance = sums[:, 4:7] / mass[:, None] - mean ** 2
        return {"mass": mass, "mean_velocity": mean, "component_variance": variance,
                "strain_square": sums[:, 7] / nodes, "strain_square_gradient": gradient}

    def replace_fields(self, density: np.ndarray, velocity: np.ndarray) -> None:
        """Give every node new macroscopic fields, keeping the non-equilibrium part of its populations
        (kernels.lbm.shift_equilibrium; fully periodic lattices). density (B*nx, ny, nz), velocity (B*nx, ny, nz, 3).
        """
        self.moments()
        self._shift_equilibrium(density, velocity)

    def _shift_equilibrium(self, density: np.ndarray, velocity: np.ndarray) -> None:
        """replace_fields once self.density / self.velocity hold the current moments."""
        if self.walls != NO_WALLS:
            raise ValueError("replace_fields needs a fully periodic lattice")
        new_density = wp.array(np.asarray(density, np.float32), dtype=wp.float32, device=self.device)
        new_velocity = wp.array(np.asarray(velocity, np.float32), dtype=wp.vec3, device=self.device)
        wp.launch(lbm.shift_equilibrium_kernel(self.storage), dim=self.launch_dim, device=self.device,
                  inputs=[self.density, self.velocity, new_density, new_velocity, *self.shape, self._buffers[0]])

    def remove_acoustic_part(self, scenes: list[int] | None = None) -> None:
        """Project the sound waves out of the given scenes (None: every scene; turbulence.remove_acoustic_part, host
        FFT, a few seconds at 128^3): the velocity's longitudinal part, and the density back to its incompressible
        value. Scenes left out keep their populations exactly."""
        from concurrent.futures import ThreadPoolExecutor

        from .turbulence import remove_acoustic_part

        density, velocity = (np.array(a) for a in self.fields())  # copies: on the CPU .numpy() shares memory
        chosen = list(range(self.batch) if scenes is None else scenes)

        def project(b: int) -> None:
            rows = self.scene_rows(b)
            velocity[rows], density[rows] = remove_acoustic_part(velocity[rows], density[rows])

        # the scenes' FFTs in threads (NumPy's FFT releases the GIL): a batch's projections take about one scene's
        with ThreadPoolExecutor(max_workers=max(1, min(len(chosen), os.cpu_count() or 1))) as pool:
            list(pool.map(project, chosen))
        self._shift_equilibrium(density, velocity)  # fields() left the current moments on the device

    def forcing(self, steps_done: int) -> np.ndarray:
        """Host copy of the per-scene forcing state (B, kernels.forcing.FORCING_STATE) after `steps_done` steps: the
        injected energy of the steps since the last update (at most update_every - 1) added at the last updated
        power."""
        state = np.array(self.forcing_state.numpy())
        if self.linear_forcing:
            pending = np.maximum(steps_done - state[:, kf.STEPS], 0.0)
            state[:, kf.INJECTED] += state[:, kf.POWER] * pending
            state[:, kf.STEPS] += pending
        return state

    def moments(self) -> None:
        """Fill density and velocity from the current populations (the state the next step collides)."""
        self.settle_forces()
        wp.launch(self._moments, dim=self.launch_dim, device=self.device,
                  inputs=[self._buffers[0], self.force_field, self._body_force, self._wall_lower, self._wall_upper,
                          *self.shape, self.density, self.velocity])

    def totals(self) -> dict[str, np.ndarray]:
        """Per-scene float64 totals (one small read-back): mass, momentum, kinetic energy, max speed, bad nodes, and
        the smallest and largest density of the finite nodes."""
        self.moments()
        self._totals.zero_()
        self._speed_max.zero_()
        self._nonfinite.zero_()
        self._density_min.fill_(np.inf)
        self._density_max.fill_(-np.inf)
        nx, _, nz = self.shape
        wp.launch(lbm.field_totals, dim=(self.batch, nx, nz), device=self.device,
                  inputs=[self.density, self.velocity, nx, self._totals, self._speed_max, self._nonfinite,
                          self._density_min, self._density_max])
        t = self._totals.numpy()
        return {"mass": t[:, 0], "momentum": t[:, 1:4], "kinetic_energy": t[:, 4],
                "max_speed": self._speed_max.numpy().astype(np.float64), "nonfinite_nodes": self._nonfinite.numpy(),
                "density_min": self._density_min.numpy().astype(np.float64),
                "density_max": self._density_max.numpy().astype(np.float64)}

    def fields(self, scene: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Host copies of density (B*nx, ny, nz) and velocity (B*nx, ny, nz, 3), or of one scene's nodes only
        ((nx, ny, nz), (nx, ny, nz, 3); sliced on the device, so a batch's scenes each copy only their own)."""
        self.moments()
        if scene is None:
            return self.density.numpy(), self.velocity.numpy()
        rows = self.scene_rows(scene)
        return self.density[rows].numpy(), self.velocity[rows].numpy()

    def wall_populations(self, scene: int, axis: int) -> np.ndarray:
        """Host copy of scene `scene`'s current post-collision populations at the node layer next to each wall
        normal to `axis` (layers 0 and n-1 along it; (Q, .., 2, ..)): what the walls' momentum exchange is read from
        (core.rheology), sliced on the device so that a diagnostics step copies two planes, not the field."""
        rows, n = self.scene_rows(scene), self.shape[axis]
        parts = []
        for layer in (0, n - 1):
            index = [slice(None), rows, slice(None), slice(None)]
            index[axis + 1] = slice(layer, layer + 1) if axis else slice(rows.start + layer, rows.start + layer + 1)
            parts.append(self.decode(self.populations[tuple(index)].numpy()))
        return np.concatenate(parts, axis=axis + 1)

    def decode(self, stored: np.ndarray) -> np.ndarray:
        """float32 deviations from a host copy of stored populations (any slice of a buffer)."""
        return ks.decode(stored, self.storage)

    def encode(self, deviations: np.ndarray) -> np.ndarray:
        """The stored form of float32 deviations, bit for bit what the kernels store (kernels.storage)."""
        return ks.encode(deviations, self.storage)

    def scene_rows(self, scene: int) -> slice:
        """The x range of scene `scene` in the (B*nx, ny, nz) fields."""
        nx = self.shape[0]
        return slice(scene * nx, (scene + 1) * nx)

    def steps_done(self) -> int:
        """Steps counted on the device since initialise()."""
        return int(self.step_counter.numpy()[0])
