"""The lattice-Boltzmann fluid: populations on the device and the launches that advance and read them.

Shapes (B scenes side by side along x, DESIGN.md principle 5):
    populations     (19, B*nx, ny, nz) float32, deviations from the weights, two buffers
    force_field     (B*nx, ny, nz) vec3 float32 force density, only when the scene has one
    density         (B*nx, ny, nz) float32, velocity (B*nx, ny, nz) vec3: filled by moments()
Per-scene run-time numbers are (B,) arrays, so changing them never recompiles a kernel.
"""

from __future__ import annotations

import numpy as np

from .derive import FluidParameters
from .runtime import init_warp

wp = init_warp()

from .kernels import lbm  # noqa: E402
from .kernels.lattice import Q  # noqa: E402


class Fluid:
    """Populations and the fused stream-collide for one batch of scenes with one structure.

    Args:
        parameters: per-scene fluid parameters (one per scene of the batch; structure must agree).
        shape: (nx, ny, nz) nodes of one scene.
        device: Warp device alias.
        force_field: allocate and read a per-node force field (immersed boundaries, tests).
        block_dim: CUDA threads per block of the stream-collide launch (a tuning knob for the benchmark).
    """

    def __init__(self, parameters: list[FluidParameters] | FluidParameters, shape: tuple[int, int, int], device: str,
                 force_field: bool = False, block_dim: int = 256):
        self.parameters = [parameters] if isinstance(parameters, FluidParameters) else list(parameters)
        axes = {p.wall_axis for p in self.parameters}
        if len(axes) != 1:
            raise ValueError("all scenes of a batch must share their wall axis")
        self.wall_axis = axes.pop()
        self.shape = tuple(int(n) for n in shape)
        self.batch = len(self.parameters)
        self.device = device
        self.has_force_field = force_field
        self.block_dim = block_dim
        nx, ny, nz = self.shape
        field_shape = (self.batch * nx, ny, nz)
        self._buffers = [wp.zeros((Q, *field_shape), dtype=wp.float32, device=device) for _ in range(2)]
        self._first_buffer = self._buffers[0]
        self.force_field = wp.zeros(field_shape if force_field else (0, 0, 0), dtype=wp.vec3, device=device)
        self.density = wp.zeros(field_shape, dtype=wp.float32, device=device)
        self.velocity = wp.zeros(field_shape, dtype=wp.vec3, device=device)
        self.step_counter = wp.zeros(1, dtype=wp.int32, device=device)
        self._totals = wp.zeros((self.batch, 5), dtype=wp.float64, device=device)
        self._speed_max = wp.zeros(self.batch, dtype=wp.float32, device=device)
        self._nonfinite = wp.zeros(self.batch, dtype=wp.int32, device=device)
        self._omega_plus = wp.zeros(self.batch, dtype=wp.float32, device=device)
        self._omega_minus = wp.zeros(self.batch, dtype=wp.float32, device=device)
        self._body_force = wp.zeros(self.batch, dtype=wp.vec3, device=device)
        self._wall_lower = wp.zeros(self.batch, dtype=wp.vec3, device=device)
        self._wall_upper = wp.zeros(self.batch, dtype=wp.vec3, device=device)
        self.set_parameters(self.parameters)
        self._stream_collide = lbm.stream_collide_kernel(self.wall_axis, force_field)
        self._moments = lbm.moments_kernel(self.wall_axis, force_field)
        self._init = lbm.equilibrium_init_kernel(force_field)
        self.launch_dim = (self.batch, nx, ny, nz)

    @property
    def phase(self) -> int:
        """0 while the first buffer holds the current populations, 1 while the second does."""
        return 0 if self._buffers[0] is self._first_buffer else 1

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
        self._wall_lower.assign(np.array([p.wall_lower_velocity for p in parameters], dtype=np.float32))
        self._wall_upper.assign(np.array([p.wall_upper_velocity for p in parameters], dtype=np.float32))

    def initialise(self, velocity: np.ndarray | None = None, density: np.ndarray | None = None) -> None:
        """Set the populations to the equilibrium of the given fields.

        Args:
            velocity: (B*nx, ny, nz, 3) physical (shifted) velocity; zero if None.
            density: (B*nx, ny, nz) density; one if None.
        """
        field_shape = self.density.shape
        rho = np.ones(field_shape, np.float32) if density is None else np.asarray(density, np.float32)
        u = np.zeros((*field_shape, 3), np.float32) if velocity is None else np.asarray(velocity, np.float32)
        self.density.assign(rho)
        self.velocity.assign(u)
        wp.launch(self._init, dim=self.launch_dim, device=self.device,
                  inputs=[self.density, self.velocity, self.force_field, self._body_force, self.shape[0],
                          self._buffers[0]])
        self.step_counter.zero_()

    def step(self) -> None:
        """One fused stream-collide with the current force field; swaps the buffers (graph-capturable)."""
        src, dst = self._buffers
        wp.launch(self._stream_collide, dim=self.launch_dim, device=self.device, block_dim=self.block_dim,
                  inputs=[src, dst, self.force_field, self._omega_plus, self._omega_minus, self._body_force,
                          self._wall_lower, self._wall_upper, self.step_counter, *self.shape])
        self._buffers.reverse()

    def moments(self) -> None:
        """Fill density and velocity from the current populations (the state the next step collides)."""
        wp.launch(self._moments, dim=self.launch_dim, device=self.device,
                  inputs=[self._buffers[0], self.force_field, self._body_force, self._wall_lower, self._wall_upper,
                          *self.shape, self.density, self.velocity])

    def totals(self) -> dict[str, np.ndarray]:
        """Per-scene float64 totals (one small read-back): mass, momentum, kinetic energy, max speed, bad nodes."""
        self.moments()
        self._totals.zero_()
        self._speed_max.zero_()
        self._nonfinite.zero_()
        nx, _, nz = self.shape
        wp.launch(lbm.field_totals, dim=(self.batch, nx, nz), device=self.device,
                  inputs=[self.density, self.velocity, nx, self._totals, self._speed_max, self._nonfinite])
        t = self._totals.numpy()
        return {"mass": t[:, 0], "momentum": t[:, 1:4], "kinetic_energy": t[:, 4],
                "max_speed": self._speed_max.numpy().astype(np.float64), "nonfinite_nodes": self._nonfinite.numpy()}

    def fields(self) -> tuple[np.ndarray, np.ndarray]:
        """Host copies of density (B*nx, ny, nz) and velocity (B*nx, ny, nz, 3)."""
        self.moments()
        return self.density.numpy(), self.velocity.numpy()

    def steps_done(self) -> int:
        """Steps counted on the device since initialise()."""
        return int(self.step_counter.numpy()[0])
