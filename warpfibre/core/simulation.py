"""Simulation: a scene (or a batch) on a device, advanced by its step plan, and what it looks like.

The step is written once, as the stages of a warpfibre.core.plan.StepPlan built in Simulation._stages (METHOD.md
§3.3; DESIGN.md principle 3), in the order
    1. immersed boundary: multi-direct forcing and the per-sphere sums       (when the scene has spheres)
    2. particle sub-steps and the implicit marker correction, or the free spheres' update
    3. fused collide-stream with the total Guo force
in the serial schedule or the split one (the IB work beside the far fluid nodes), as the Execution says. On a CUDA
device steps replay from a captured graph of the plan's period: no host sync, allocation or branching inside. On the
CPU the same launches run eagerly.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..setup.derive import Derived, derive
from ..setup.scene import Scene
from .execution import Execution, as_execution
from .fluid import Fluid, wp
from .plan import Stage, StepPlan, plan_period, stage
from .state import Model, State, StateField


def _no_fibres(batch: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """fibre_range, fibre_scene, fibre_group of a batch without fibres (warpfibre.core.state.Model)."""
    return np.zeros(batch + 1, int), np.zeros(0, np.int32), np.zeros(0, int)


class UnstableRunError(RuntimeError):
    """A health check failed: the message says what, where and what to change."""


#: Largest lattice speed of fluid or sphere surface before a run counts as diverging (Ma = 0.52).
DIVERGING_SPEED = 0.3
#: Largest relative density excursion |rho - <rho>| / <rho> of a healthy run: at the Mach ceiling (|u| = 0.17)
#: Bernoulli gives 3 u^2 / 2 = 0.04; 0.2 means pressure waves or a collapse the lattice cannot carry.
DENSITY_EXCURSION_LIMIT = 0.2
#: Overlap of two spheres (relative to a) that is round-off, not an overlap: touching spheres' gap is 0 to it.
OVERLAP_ROUNDOFF = 1e-9
#: Largest weld orientation error |theta_err| of a stiff joint (radians) before the weld counts as broken.
WELD_DRIFT_LIMIT = 1e-2


@dataclass
class Diagnostics:
    """One row of the time series (per scene; index 0 for a single scene)."""

    step: int
    mass: float
    momentum: tuple[float, float, float]
    kinetic_energy: float
    max_speed: float
    nonfinite_nodes: int
    density_min: float = math.nan
    density_max: float = math.nan

    def as_row(self) -> dict:
        """The time series' row. Once a node is non-finite the totals over the finite ones are no totals: nan."""
        bad = math.nan if self.nonfinite_nodes else 1.0
        return {
            "step": self.step,
            "mass": self.mass * bad,
            "momentum_x": self.momentum[0] * bad,
            "momentum_y": self.momentum[1] * bad,
            "momentum_z": self.momentum[2] * bad,
            "kinetic_energy": self.kinetic_energy * bad,
            "max_speed": self.max_speed * bad,
            "mach": math.sqrt(3.0) * self.max_speed * bad,
            "nonfinite_nodes": self.nonfinite_nodes,
        }


def initial_velocity(scene: Scene, derived: Derived) -> np.ndarray:
    """The scene's initial velocity field, (nx, ny, nz, 3) float32, at node positions 0..n-1."""
    nx, ny, nz = scene.domain.shape
    init = scene.initial
    u = np.zeros((nx, ny, nz, 3), np.float32)
    x, y = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    if init.kind == "uniform":
        u[...] = init.velocity
    elif init.kind == "taylor_green":
        kx, ky = 2 * np.pi * init.wavenumber / nx, 2 * np.pi * init.wavenumber / ny
        u[..., 0] = (-init.amplitude * np.cos(kx * x) * np.sin(ky * y))[..., None]
        u[..., 1] = (init.amplitude * np.sin(kx * x) * np.cos(ky * y))[..., None]
    elif init.kind == "couette":
        f = derived.fluid
        (axis,) = f.wall_axes  # the scene rules ask for one wall axis
        n = scene.domain.shape[axis]
        s = (np.arange(n) + 0.5) / n  # half-way walls at -1/2 and n - 1/2
        lower, upper = (np.array(v) for v in f.wall_velocities[axis])
        profile = lower[None, :] + (upper - lower)[None, :] * s[:, None]  # (n, 3)
        shape = [1, 1, 1, 3]
        shape[axis] = n
        u[...] = profile.reshape(shape)
    elif init.kind == "shear_wave":
        ky = 2 * np.pi * init.wavenumber / ny
        u[..., 0] = (init.amplitude * np.sin(ky * y))[..., None]
    elif init.kind == "random":
        from ..setup.derive import initial_rms
        from .turbulence import random_solenoidal_field

        u[...] = random_solenoidal_field((nx, ny, nz), initial_rms(scene), init.wavenumber, seed=scene.run.seed)
    return u


def initial_density(scene: Scene) -> np.ndarray:
    """Initial density, (nx, ny, nz): the Taylor-Green pressure field, else 1 (METHOD.md §7.3)."""
    nx, ny, nz = scene.domain.shape
    init = scene.initial
    rho = np.ones((nx, ny, nz), np.float32)
    if init.kind == "taylor_green":
        x, y = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        kx, ky = 2 * np.pi * init.wavenumber / nx, 2 * np.pi * init.wavenumber / ny
        p = -(init.amplitude**2 / 4.0) * (np.cos(2 * kx * x) + np.cos(2 * ky * y))
        rho[...] = (1.0 + 3.0 * p)[..., None]
    return rho


def scene_has_particles(scene: Scene) -> bool:
    """Whether the scene has spheres or fibres (then the fluid carries a force field)."""
    return scene.spheres is not None or bool(scene.fibres)


def scene_chains(scene: Scene, derived: Derived) -> tuple[list, list[int]]:
    """The fibre chains of a scene (centres (N, 3), joints (N-1, 3)), free spheres appended as fibres of one, and
    per chain the index of its [[fibres]] table (-1 for a free sphere)."""
    from ..setup.layout import fibre_chains

    chains = fibre_chains(scene) if scene.fibres else []
    groups = [i for i, spec in enumerate(scene.fibres) for _ in range(spec.count)]
    free = np.reshape(derived.sphere_centres, (-1, 3))[sum(len(c) for c, _ in chains) :]
    chains += [(c[None, :], np.empty((0, 3))) for c in free]
    groups += [-1] * len(free)
    return chains, groups


class Simulation:
    """One scene, or a batch of scenes of one structure (warpfibre.batch), on a device: build the state, advance it,
    look at it.

    Args:
        scene: a validated scene, or a list of them to run side by side as one batch.
        execution: how to run it (warpfibre.execution.Execution), or a Warp device alias ('cpu', 'cuda:0') with
            every other choice automatic.
        derived: the scenes' derived parameters (one, or a list matching the scenes; computed if None).
        resumed: per scene, whether the caller continues it from its own checkpoint at once
            (warpfibre.io.checkpoint.load_checkpoint); the others of initial.kind = 'checkpoint' wait for their start
            fluid (awaiting_start; warpfibre.apps.runner.start_simulation builds and fills them).

    Attributes:
        scenes, deriveds: the scenes of the batch and their derived parameters; scene, derived: the first ones.
        batch: the number of scenes B. view(b) gives scene b as the runner and the output functions see it.
        model: what the batch is, fixed for the run (warpfibre.core.state.Model: which spheres and fibres belong to
            which scene); state: every device array that changes and that a run needs to continue
            (warpfibre.core.state.State: what a checkpoint holds).
    """

    def __init__(self, scene: Scene | Sequence[Scene], execution: Execution | str = "cpu",
                 derived: Derived | Sequence[Derived] | None = None, resumed: Sequence[bool] | None = None):
        from ..setup.batch import check_batchable

        self.scenes = [scene] if isinstance(scene, Scene) else list(scene)
        if derived is None:
            self.deriveds = [derive(s) for s in self.scenes]
        else:
            self.deriveds = [derived] if isinstance(derived, Derived) else list(derived)
        if len(self.deriveds) != len(self.scenes):
            raise ValueError(f"{len(self.scenes)} scenes but {len(self.deriveds)} derived parameter sets")
        if len(self.scenes) > 1:
            check_batchable(self.scenes, self.deriveds)
        self.scene, self.derived = self.scenes[0], self.deriveds[0]
        self.batch = len(self.scenes)
        self.execution = as_execution(execution)
        self.device = device = self.execution.device
        particles = scene_has_particles(self.scene)
        self.fluid = Fluid([d.fluid for d in self.deriveds], self.scene.domain.shape, device, force_field=particles)
        self.fluid.initialise(
            np.concatenate([initial_velocity(s, d) for s, d in zip(self.scenes, self.deriveds, strict=True)]),
            np.concatenate([initial_density(s) for s in self.scenes]))
        resumed = list(resumed) if resumed is not None else [False] * self.batch
        #: scenes whose fluid starts from another run's checkpoint (initial.kind = 'checkpoint'): the core reads no
        #: files, so warpfibre.io.checkpoint.load_start_fluid must fill them before the first step
        self.awaiting_start = [b for b, s in enumerate(self.scenes)
                               if s.initial.kind == "checkpoint" and not resumed[b]]
        self.spheres = None
        self.fibres = None
        counts = [len(d.sphere_centres) for d in self.deriveds]
        sphere_scene = np.repeat(np.arange(self.batch), counts).astype(np.int32)
        fibre_range, fibre_scene, fibre_group = (self._build_particles(sphere_scene) if particles
                                                 else _no_fibres(self.batch))
        self.model = Model(scenes=tuple(self.scenes), deriveds=tuple(self.deriveds), shape=self.fluid.shape,
                           sphere_range=np.concatenate([[0], np.cumsum(counts)]).astype(int),
                           sphere_scene=sphere_scene, fibre_range=fibre_range, fibre_scene=fibre_scene,
                           fibre_group=fibre_group)
        self.state = State(self.model, self._state_fields())
        self.step_index = 0  # the steps done (the only step counter: recording a step changes none)
        rebuild = self.derived.contacts.rebuild_every if self.derived.contacts is not None else 1
        self.projection_seconds = 0.0  # host time in acoustic projections (advance), for the run's time budget
        # the host-side fibre solve copies to and from the host every step: no graph capture then
        host_sync = self.fibres is not None and self.spheres.device_fibres is None
        capture = self.execution.capture
        self.capture = (wp.get_device(device).is_cuda and not host_sync) if capture is None else capture
        #: warpfibre.core.near.NearRegion of the split schedule, else None (serial)
        self.near = self._near_region(host_sync)
        #: the step, written once (warpfibre.core.plan)
        self.plan = StepPlan(self._stages(), self.fluid, self.near, plan_period(self.fluid.update_every, rebuild))
        self._graphs: dict[int, object] = {}  # by buffer phase: a captured graph of plan.period steps
        self._warm = False
        self._views: dict[int, SceneView] = {}
        self._particle_state = None  # (step, sphere state, fibre step result): particle_state()'s copy

    def _build_particles(self, sphere_scene: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Build the spheres and fibres of the batch; returns the Model's fibre_range, fibre_scene, fibre_group."""
        from ..setup.scene import Fibres, Spheres
        from .fibres import build_fibres
        from .spheres import SphereSystem

        scene = self.scene
        options = None
        contacts = self.derived.contacts
        fibre_range, fibre_scene, fibre_group = _no_fibres(self.batch)
        if scene.fibres or contacts is not None:  # contacts act through the fibre path: spheres become fibres of one
            chains, groups, scenes, joints, stiffness, rods = [], [], [], [], [], []
            for b, (s, d) in enumerate(zip(self.scenes, self.deriveds, strict=True)):
                c, g = scene_chains(s, d)
                chains += c
                groups += g
                scenes += [b] * len(c)
                params = d.fibres
                free_rod = params[0].rod_length if params else 1.0  # unused: a fibre of one sphere has no joint
                joints += [(params[k].joints or s.fibres[k].joints) if k >= 0 else "flexible" for k in g]
                stiffness += [params[k].bending_stiffness if k >= 0 else 0.0 for k in g]
                rods += [params[k].rod_length if k >= 0 else free_rod for k in g]
                fibre_range[b + 1] = len(chains)
            fibre_group, fibre_scene = np.array(groups, int), np.array(scenes, np.int32)
            self.fibres = build_fibres(chains, joints, stiffness, rods)
            first = scene.fibres[0] if scene.fibres else Fibres()
            options = {
                "substeps": self.derived.substeps,  # the largest count the fibres and the contacts need
                "quiet_substeps": self.derived.quiet_substeps,  # steps without an engaged contact pair
                "baumgarte": first.baumgarte,
                "projection": first.projection,
                "solver": self.execution.resolved_joint_solve(wp.get_device(self.device).is_cuda),
            }
        self.spheres = SphereSystem(
            scene.spheres or Spheres(),
            np.concatenate([np.reshape(d.sphere_centres, (-1, 3)) for d in self.deriveds]),
            self.fluid,
            scene_index=sphere_scene,
            fibres=self.fibres,
            fibre_options=options,
            contacts=contacts,
        )
        return fibre_range, fibre_scene, fibre_group

    def _state_fields(self) -> list[StateField]:
        """The State: the current population buffer, the device step counter, the turbulence controller's state
        and the spheres' state arrays (SphereSystem.STATE_ARRAYS). The fibre structure is rebuilt from the scene."""
        fluid = self.fluid
        fields = [StateField("fluid/populations", lambda: fluid.populations, "nodes"),
                  StateField("fluid/step_counter", lambda: fluid.step_counter, "batch")]
        if fluid.storage != "fp32":  # the stochastic rounding's seed
            fields.append(StateField("fluid/dither_seed", lambda: fluid.current_seed, "batch"))
        if fluid.linear_forcing:
            fields.append(StateField("fluid/forcing_state", lambda: fluid.forcing_state, "scene"))
        if self.spheres is not None:
            spheres = self.spheres
            fields += [StateField(f"spheres/{name}", lambda name=name: getattr(spheres, name), "spheres")
                       for name in spheres.STATE_ARRAYS]
        return fields

    def start_loaded(self, index: int) -> None:
        """Scene `index` has its start fluid (warpfibre.io.checkpoint.load_start_fluid)."""
        if index in self.awaiting_start:
            self.awaiting_start.remove(index)

    def view(self, index: int = 0) -> SceneView:
        """Scene `index` of the batch, as a solo run of it would be seen (built once per scene)."""
        if not 0 <= index < self.batch:
            raise IndexError(f"scene {index} of a batch of {self.batch}")
        if index not in self._views:
            self._views[index] = SceneView(self, index)
        return self._views[index]

    def particle_state(self) -> tuple[dict[str, np.ndarray], object]:
        """SphereSystem.state() and the last step's joint forces (StepResult or None) of the whole batch, read from
        the device once per step: the views of all scenes slice the same copy (diagnostics, tables, health)."""
        if self._particle_state is None or self._particle_state[0] != self.step_index:
            fibre_step = self.spheres.fibre_step() if self.fibres is not None else None
            self._particle_state = (self.step_index, self.spheres.state(), fibre_step)
        return self._particle_state[1], self._particle_state[2]

    def invalidate_particle_state(self) -> None:
        """Forget the copy particle_state() holds and rebuild the contact pair list at the next step (the sphere
        arrays were written outside a step)."""
        self._particle_state = None
        if self.spheres is not None and self.spheres.particles is not None:
            self.spheres.particles.mark_stale()
        if self.near is not None:
            self.near.stale = True

    # -- the step ------------------------------------------------------------------------------------------------
    def _stages(self) -> list[Stage]:
        """The stages before the fluid, in the order of METHOD.md §3.3 (only those the scene has; the table of
        warpfibre.core.plan)."""
        sp = self.spheres
        if sp is None or not sp.count:
            return []
        stages = [stage("immersed boundary: multi-direct forcing and the per-sphere sums", sp.force_and_sums,
                        ("populations", "spheres"), ("force field", "sphere sums"))]
        if sp.particles is None:
            return stages + [stage("free spheres: rigid-body update and marker correction", sp.update_free,
                                   ("sphere sums", "spheres"), ("spheres", "force field"))]
        return stages + [stage("particle sub-steps: contacts, bending, joint solve, integration",
                               sp.advance_particles, ("sphere sums", "spheres", "pairs"),
                               ("spheres", "joint forces", "pairs")),
                         stage("implicit marker correction", sp.correct, ("spheres",), ("force field",))]

    def _near_region(self, host_sync: bool):
        """The split schedule's NearRegion, or None for the serial one (Execution.schedule; 'auto' splits on a GPU,
        where it was measured to win, when the bricks hold at most near.AUTO_MAX_SHARE of the nodes and no host joint
        solve copies to the host and back inside the IB work)."""
        schedule = self.execution.schedule
        if self.spheres is None or not self.spheres.count or schedule == "serial":
            return None
        from .near import AUTO_MAX_SHARE, NearRegion

        if schedule == "auto" and (not wp.get_device(self.device).is_cuda or host_sync):
            return None
        region = NearRegion(self.fluid, self.spheres)
        return region if schedule == "split" or region.capacity_share <= AUTO_MAX_SHARE else None

    def advance(self, steps: int) -> None:
        """Advance by a number of steps, projecting sound waves out of each turbulence scene every
        turbulence.projection_every large-eddy times of its own (Fluid.remove_acoustic_part, on the host between
        steps)."""
        intervals = self.projection_intervals
        while steps > 0:
            chunk = min([steps] + [n - self.step_index % n for n in intervals if n])
            self._advance_steps(chunk)
            steps -= chunk
            due = [b for b, n in enumerate(intervals) if n and self.step_index % n == 0]
            if due:
                start = time.perf_counter()
                self.fluid.remove_acoustic_part(due)
                self.projection_seconds += time.perf_counter() - start

    @property
    def projection_intervals(self) -> list[int]:
        """Per scene, the steps between acoustic projections (0: none)."""
        return [d.fluid.turbulence.projection_interval if d.fluid.turbulence is not None else 0 for d in self.deriveds]

    @property
    def projection_interval(self) -> int:
        """Steps between acoustic projections of the first scene (0: none)."""
        return self.projection_intervals[0]

    def _advance_steps(self, steps: int) -> None:
        """Advance by a number of steps: record the plan's steps eagerly, or replay a captured graph of one period.

        A captured graph holds the buffer pointers of its capture and the launches of plan.period steps (even, so the
        two population buffers come back; a multiple of the forcing's update and the pair list's rebuild intervals,
        so every step-dependent launch sits where it would run eagerly), recorded from a step index that is a
        multiple of the period. Steps up to the next such index run eagerly, then whole periods replay, then the
        rest runs eagerly; one graph per buffer phase, captured the first time it is needed. Chunks (diagnostics,
        statistics, snapshot cadences) that are multiples of the period therefore replay whole.
        """
        if steps <= 0:
            return
        if self.awaiting_start:
            names = ", ".join(repr(self.scenes[b].scene.name) for b in self.awaiting_start)
            raise RuntimeError(f"scene {names} starts from another run's checkpoint (initial.kind = 'checkpoint'), "
                               "not loaded yet: build it with warpfibre.apps.runner.start_simulation, or call "
                               "warpfibre.io.checkpoint.load_start_fluid(sim.view(b)) first")
        self._particle_state = None
        self._refresh()
        period = self.plan.period
        eager = steps if not self.capture else min(steps, (-self.step_index) % period)
        if self.capture and not self._warm:  # every kernel compiled and loaded before a capture
            eager = min(steps, eager + period)
            self._warm = True
        self._record(eager)
        cycles, rest = divmod(steps - eager, period)
        if cycles:
            key = self.fluid.phase
            if key not in self._graphs:
                with wp.ScopedCapture(device=self.device) as capture:
                    for k in range(period):
                        self.plan.record(self.step_index + k)
                self._graphs[key] = capture.graph
            for _ in range(cycles):
                wp.capture_launch(self._graphs[key])
            self.step_index += cycles * period
        self._record(rest)

    def _record(self, steps: int) -> None:
        """Record (and so run) the next `steps` steps of the plan eagerly."""
        for _ in range(steps):
            self.plan.record(self.step_index)
            self.step_index += 1

    def _refresh(self) -> None:
        """Remake what a write between steps made stale (the contact pair list, the near bricks) before any step is
        recorded or replayed: a graph's steps read what the step before them made."""
        if self.spheres is not None and self.spheres.particles is not None:
            self.spheres.particles.refresh(self.spheres.position, self.step_index)
        if self.near is not None:
            self.near.refresh()

    @property
    def graph_steps(self) -> int:
        """Steps per captured graph (StepPlan.period)."""
        return self.plan.period

    def step(self) -> None:
        """One lattice step (advance(1)): the plan's stages, recorded eagerly."""
        self.advance(1)

    def forcing(self) -> np.ndarray:
        """The per-scene linear-forcing state (B, kernels.forcing.FORCING_STATE) as of now (Fluid.forcing)."""
        return self.fluid.forcing(self.step_index)

    # -- looking at it -------------------------------------------------------------------------------------------
    def diagnostics(self, index: int = 0) -> Diagnostics:
        """Totals of scene `index` now (one small device-to-host copy)."""
        return self.all_diagnostics()[index]

    def all_diagnostics(self) -> list[Diagnostics]:
        """The totals of every scene of the batch, from one pass."""
        t = self.fluid.totals()
        return [Diagnostics(step=self.step_index, mass=float(t["mass"][b]),
                            momentum=tuple(map(float, t["momentum"][b])), kinetic_energy=float(t["kinetic_energy"][b]),
                            max_speed=float(t["max_speed"][b]), nonfinite_nodes=int(t["nonfinite_nodes"][b]),
                            density_min=float(t["density_min"][b]), density_max=float(t["density_max"][b]))
                for b in range(self.batch)]

    def check_health(self, d: Diagnostics, index: int = 0) -> None:
        """Stop with a clear message if scene `index` is no longer physical."""
        self.view(index).check_health(d)

    def fields(self, index: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Host copies of density (nx, ny, nz) and velocity (nx, ny, nz, 3) of scene `index` (None: the whole batch,
        (B*nx, ny, nz) and (B*nx, ny, nz, 3))."""
        return self.fluid.fields(index)


class SceneView:
    """Scene b of a Simulation, seen as a solo run of it would be: its own spheres, fibres, fields, health checks and
    statistics, with sphere and fibre indices counted from the scene's first (used by the runner, the checkpoints
    and the output functions; a Simulation of one scene has view(0) for the same calls)."""

    def __init__(self, sim: Simulation, index: int):
        self.sim, self.index = sim, index
        self.scene, self.derived = sim.scenes[index], sim.deriveds[index]
        self.fluid = sim.fluid
        self.spheres_slice, self.fibres_slice = sim.model.spheres_of(index), sim.model.fibres_of(index)
        f0, f1 = self.fibres_slice.start, self.fibres_slice.stop
        self.sphere_count = self.spheres_slice.stop - self.spheres_slice.start
        self.spheres = sim.spheres  # the batch's SphereSystem (None without spheres); sphere_state() slices it
        self.fibres = None
        if sim.fibres is not None:
            from .fibres import fibre_subset

            self.fibres = fibre_subset(sim.fibres, f0, f1)
            self.fibre_group = sim.model.fibre_group[f0:f1]

    @property
    def step_index(self) -> int:
        return self.sim.step_index

    @property
    def sphere_radius(self) -> float:
        return self.sim.spheres.properties.radius

    def sphere_state(self) -> dict[str, np.ndarray]:
        """This scene's rows of SphereSystem.state() (position, velocity, ..., hydro_force, hydro_torque)."""
        return {k: v[self.spheres_slice] for k, v in self.sim.particle_state()[0].items()}

    def fibre_step(self):
        """This scene's fibres of the last step's joint forces and torques (warpfibre.fibres.StepResult or None)."""
        from .fibres import StepResult

        result = self.sim.particle_state()[1]
        if result is None:
            return None
        k, f = self.fibres.max_joints, self.fibres_slice
        return StepResult(joint_force=result.joint_force[f, :k], joint_torque=result.joint_torque[f, :k],
                          bending_energy=result.bending_energy[f])

    def fields(self) -> tuple[np.ndarray, np.ndarray]:
        return self.sim.fields(self.index)

    def diagnostics(self) -> Diagnostics:
        return self.sim.diagnostics(self.index)

    # -- health -----------------------------------------------------------------------------------------------------
    def check_health(self, d: Diagnostics) -> None:
        """Stop with a clear message if the state is no longer physical."""
        tau = self.derived.fluid.tau
        advice = f"lower the driving velocity or force, or raise tau (now {tau:.4g})"
        if self.derived.fluid.collision == "bgk":
            advice += ", or use fluid.collision = 'trt'"
        if d.nonfinite_nodes:
            raise UnstableRunError(
                f"step {d.step}: {d.nonfinite_nodes} nodes have non-finite density or velocity: the "
                f"fluid went unstable; {advice}"
            )
        if d.max_speed > DIVERGING_SPEED:
            raise UnstableRunError(
                f"step {d.step}: the largest lattice speed is {d.max_speed:.3g} (Mach "
                f"{math.sqrt(3) * d.max_speed:.2f}), past what lattice Boltzmann can represent (the "
                f"run is diverging); {advice}"
            )
        self._check_density(d, advice)
        if self.spheres is None or self.sphere_count == 0:
            return
        state = self.sphere_state()
        bad = np.nonzero(~np.all(np.isfinite(state["velocity"]) & np.isfinite(state["angular_velocity"]), axis=1))[0]
        if len(bad):
            raise UnstableRunError(
                f"step {d.step}: sphere {bad[0]} has a non-finite velocity: the particle update "
                "diverged; raise the density ratio, use spheres.internal_fluid = 'integrate', or "
                "more fibres.substeps"
            )
        self._check_sphere_speed(d, state)
        if self.derived.contacts is not None:
            self._check_contacts(d, state)
        if self.fibres is not None and self.fibres.max_joints:
            from .fibres import joint_gaps

            gap = np.linalg.norm(joint_gaps(self.fibres, state["position"], state["orientation"]), axis=-1)
            worst = np.unravel_index(np.argmax(gap), gap.shape)
            if gap[worst] > 1e-3 * self.sphere_radius:
                raise UnstableRunError(
                    f"step {d.step}: joint {worst[1]} of fibre {worst[0]} has opened by "
                    f"{gap[worst]:.3g} lattice spacings: raise fibres.substeps or keep "
                    "fibres.projection = true"
                )
            self._check_welds(d, state)
        self._check_overlap(d, state)
        self._check_walls(d, state)

    def _check_walls(self, d: Diagnostics, state: dict) -> None:
        """No sphere may reach a wall: with [contacts] the wall's repulsion failed to stop it; without, nothing
        holds it (its immersed boundary would then force nodes on both sides of the wall)."""
        from .contacts import wall_gaps

        walls = self.derived.fluid.wall_mask
        if walls == 0:
            return
        radius = np.full(len(state["position"]), self.sphere_radius)
        sphere, normal, gap = wall_gaps(state["position"], radius, self.scene.domain.shape, walls)
        if len(gap) == 0 or gap.min() >= 0.0:
            return
        k = int(np.argmin(gap))
        axis = int(np.nonzero(normal[k])[0][0])
        face = "lower" if normal[k, axis] < 0 else "upper"
        advice = self._repulsion_advice("nothing keeps spheres off the walls: add a [contacts] section (the walls are "
                                        "contact partners)")
        raise UnstableRunError(
            f"step {d.step}: {self.sphere_name(int(sphere[k]))} crosses the {face} wall normal to {'xyz'[axis]} by "
            f"{-gap[k]:.3g} lattice spacings; {advice}"
        )

    def _check_density(self, d: Diagnostics, advice: str) -> None:
        """The density must stay near its mean: a large excursion is a pressure wave or a collapse (Mach, tau)."""
        mean = d.mass / self.scene.node_count
        if not (math.isfinite(d.density_min) and math.isfinite(d.density_max)) or mean <= 0.0:
            return
        excursion = max(mean - d.density_min, d.density_max - mean) / mean
        if excursion > DENSITY_EXCURSION_LIMIT:
            density, _ = self.fields()
            deviation = np.abs(np.nan_to_num(density, nan=mean) - mean)
            node = tuple(int(i) for i in np.unravel_index(np.argmax(deviation), deviation.shape))
            raise UnstableRunError(
                f"step {d.step}: the density ranges from {d.density_min:.4g} to {d.density_max:.4g} about its mean "
                f"{mean:.4g} (excursion {100 * excursion:.0f} % at node {list(node)}, limit "
                f"{100 * DENSITY_EXCURSION_LIMIT:.0f} %): the fluid is no longer nearly incompressible; {advice}"
            )

    def _check_sphere_speed(self, d: Diagnostics, state: dict) -> None:
        """No sphere surface may move faster than the lattice can follow (the particle update is diverging)."""
        speed = np.linalg.norm(state["velocity"], axis=1) + self.sphere_radius * np.linalg.norm(
            state["angular_velocity"], axis=1)
        worst = int(np.argmax(speed))
        if speed[worst] > DIVERGING_SPEED:
            where = self.sphere_name(worst)
            raise UnstableRunError(
                f"step {d.step}: {where} moves its surface at {speed[worst]:.3g} per step (Mach "
                f"{math.sqrt(3) * speed[worst]:.2f}), faster than the immersed boundary can impose on the lattice: "
                "the particle update is diverging; lower the bending stiffness or use fibres.joints = 'stiff', "
                "raise fibres.substeps, raise the density ratio or use spheres.internal_fluid = 'integrate'"
            )

    def sphere_name(self, s: int) -> str:
        """'sphere s' with its fibre and place in the fibre, where it belongs to one of more than one sphere."""
        if self.fibres is not None:
            f = int(np.searchsorted(self.fibres.start, s, side="right") - 1)
            if 0 <= f < self.fibres.count and self.fibres.length[f] > 1:
                return f"sphere {s} (sphere {s - int(self.fibres.start[f])} of fibre {f})"
        return f"sphere {s}"

    def _check_welds(self, d: Diagnostics, state: dict) -> None:
        """Welded (stiff) joints must keep their relative orientation: drift means the weld solve is failing."""
        from .fibres import JOINT_TYPES, orientation_errors

        stiff = (self.fibres.joint_type == JOINT_TYPES.index("stiff"))[:, None] & self.fibres.active
        if not stiff.any():
            return
        drift = np.where(stiff, np.linalg.norm(orientation_errors(self.fibres, state["orientation"]), axis=-1), 0.0)
        worst = np.unravel_index(np.argmax(drift), drift.shape)
        if drift[worst] > WELD_DRIFT_LIMIT:
            raise UnstableRunError(
                f"step {d.step}: stiff joint {worst[1]} of fibre {worst[0]} has turned by "
                f"{math.degrees(drift[worst]):.3g} degrees from its weld (limit "
                f"{math.degrees(WELD_DRIFT_LIMIT):.2g}): the weld solve is failing; raise fibres.substeps, keep "
                "fibres.baumgarte >= 0.1 and fibres.projection = true, or lower the driving velocity"
            )

    def _check_overlap(self, d: Diagnostics, state: dict) -> None:
        """No two spheres may overlap: with [contacts] the repulsion failed to stop a pair; without, add them."""
        from ..setup.layout import smallest_gaps

        box = np.array(self.scene.domain.shape, float)
        pair, gap = smallest_gaps(state["position"], self.sphere_radius, box, self.derived.fluid.wall_mask)
        # touching spheres (a fibre's welded neighbours at j/a = 1) sit at a gap of 0 to round-off, either sign
        if pair is None or gap >= -OVERLAP_ROUNDOFF * float(np.max(self.sphere_radius)):
            return
        i, j = pair
        advice = self._repulsion_advice("nothing keeps them apart: add a [contacts] section (lubrication and "
                                        "repulsion)")
        raise UnstableRunError(
            f"step {d.step}: {self.sphere_name(i)} and {self.sphere_name(j)} overlap by {-gap:.3g} lattice "
            f"spacings; {advice}"
        )

    def _repulsion_advice(self, without: str) -> str:
        """What to do when a sphere got through the repulsion (a pair, or a wall), or `without` [contacts]."""
        if self.derived.contacts is None or not self.derived.contacts.repulsion:
            return without
        c = self.derived.contacts
        return (f"the repulsion (k_r = {c.stiffness:.3g}, chosen for approach speeds up to v_max = "
                f"{c.max_approach_speed:g}) is too soft for this approach: raise contacts.max_approach_speed or "
                "contacts.stiffness")

    def _check_contacts(self, d: Diagnostics, state: dict) -> None:
        """Every K steps: grow the contact slots (cells, partners) if they overflowed (then capture the step again:
        the graph holds the old arrays), and make sure no sphere moves far enough in a step to outrun the pair list's
        skin."""
        sim = self.sim
        if sim.spheres.particles.check(sim.spheres.position):
            sim._graphs.clear()
        skin, every = self.derived.contacts.skin, self.derived.contacts.rebuild_every
        speed = float(np.max(np.linalg.norm(state["velocity"], axis=1)))
        if 2.0 * speed * every >= skin:
            raise UnstableRunError(
                f"step {d.step}: a sphere moves at {speed:.3g} per step, so a gap can shrink by "
                f"{2 * speed * every:.3g} between the pair list's rebuilds (every {every} steps), more than "
                f"contacts.skin = {skin:g}: raise contacts.skin"
            )


def as_view(sim) -> SceneView:
    """A SceneView of a one-scene Simulation (or the view itself): what checkpoints and output functions work on."""
    if isinstance(sim, SceneView):
        return sim
    if sim.batch != 1:
        raise ValueError(f"a batch of {sim.batch} scenes: pass sim.view(b) for one of them")
    return sim.view(0)


def timed(fn, *args, device: str | None = None):
    """Run fn(*args), synchronise the device, return (result, seconds)."""
    start = time.perf_counter()
    out = fn(*args)
    if device is not None:
        wp.synchronize_device(device)
    return out, time.perf_counter() - start
