"""The device twin of the fibre sub-steps: arrays and the launches.

Two kernels run the same algorithm (warpfibre.fibres.advance_chains is the NumPy reference both are tested
against, tests/test_fibre_device.py):

* advance_step: kernels.particle_block, one thread block for every sphere, all sub-steps of a lattice step and
  the contacts inside one launch. The default up to BLOCK_SPHERES spheres (what the fibre scenes hold).
* advance: kernels.fibres, one thread per fibre over the whole device. Without contacts one launch runs all
  sub-steps; with contacts (warpfibre.particles) the host launches one sub-step at a time, the contact forces
  between them. For larger sets, where one block would serialise too much.

Both are launches only, so they run inside the captured step on the GPU.
"""

from __future__ import annotations

import numpy as np

from .fibres import JOINT_TYPES, PROJECT_AFTER_STEP, FibreSet, StepResult
from .fluid import wp
from .kernels import fibres as kf
from .kernels import particle_block as kpb
from .kernels import rigid
from .kernels.blocks import block_lanes

#: Spheres up to which one thread block runs the whole particle step (kernels.particle_block).
BLOCK_SPHERES = 2048
#: Threads of that block on a GPU (at most; fewer for small sets): the float64 solver needs ~200 registers.
BLOCK_THREADS = 256
#: Whether that block stages its sub-steps in its on-chip pool by default where the set fits, by device kind. On
#: the CPU it changes no number (the tests run it there); on a GPU it is off until measured (docs/PERFORMANCE.md).
STAGED_BY_DEFAULT = {"cpu": True, "cuda": False}


class DeviceFibres:
    """Fibre structure and solver scratch on a device.

    Args:
        fibres: the fibre structure (host).
        sphere_count: all spheres of the simulation (fibre spheres first).
        device: Warp device.
        single_block: run the particle step as one block (advance_step); None: when sphere_count <= BLOCK_SPHERES.
        staged: run that block's sub-steps on copies in its on-chip pool (kernels.particle_block, staged); None:
            when the set fits the pool (a few dozen spheres: kernels.particle_block.staged_bytes <= POOL_BYTES) and
            STAGED_BY_DEFAULT says so for the device.
    """

    def __init__(self, fibres: FibreSet, sphere_count: int, device: str, single_block: bool | None = None,
                 staged: bool | None = None):
        self.fibres, self.device = fibres, device
        self.sphere_count, self.staged = int(sphere_count), staged
        self._stages: dict[bool, bool] = {}  # stages(contacts), decided once per contacts flag
        self.single_block = sphere_count <= BLOCK_SPHERES if single_block is None else bool(single_block)
        joints = np.maximum(fibres.length - 1, 0)
        self.joint_count = int(joints.sum())
        offsets = np.concatenate([[0], np.cumsum(joints)[:-1]]).astype(np.int32)

        def arr(values, dtype):
            return wp.array(np.asarray(values), dtype=dtype, device=device)

        self.start = arr(fibres.start.astype(np.int32), wp.int32)
        self.length = arr(fibres.length.astype(np.int32), wp.int32)
        self.joint_offset = arr(offsets, wp.int32)
        self.joint_type = arr(fibres.joint_type.astype(np.int32), wp.int32)
        self.bending_stiffness = arr(fibres.bending_stiffness, wp.float64)
        self.rod_length = arr(fibres.rod_length, wp.float64)
        self.b_plus0 = arr(fibres.b_plus0, wp.vec3d)
        self.b_minus0 = arr(fibres.b_minus0, wp.vec3d)
        self.rel0 = arr(fibres.relative_orientation0, wp.quatd)
        n_j = max(self.joint_count, 1)
        # compile only the joint solvers this set needs (kernels.fibres.advance_fibres_kernel)
        stiff = fibres.joint_type == JOINT_TYPES.index("stiff")
        self.ball, self.weld = bool((~stiff).any()), bool(stiff.any())
        n_ball, n_weld = (n_j if self.ball else 1), (n_j if self.weld else 1)

        def zeros(count, dtype):
            return wp.zeros(count, dtype=dtype, device=device)

        self.w = kf.InverseMass()
        self.w.lin, self.w.mix, self.w.rot = (zeros(sphere_count, wp.mat33d) for _ in range(3))
        self.scratch = kf.JointScratch()
        self.scratch.rod_plus, self.scratch.rod_minus = zeros(n_j, wp.vec3d), zeros(n_j, wp.vec3d)
        self.scratch.ball_pivot, self.scratch.ball_upper = zeros(n_ball, wp.mat33d), zeros(n_ball, wp.mat33d)
        self.scratch.ball_rhs = zeros(n_ball, wp.vec3d)
        self.scratch.weld_pivot, self.scratch.weld_upper = zeros(n_weld, kf.mat66d), zeros(n_weld, kf.mat66d)
        self.scratch.weld_rhs = zeros(n_weld, kf.vec6d)
        self.joint_force = zeros(n_j, kf.vec6d)
        self.topology = kpb.FibreTopology()
        t = self.topology
        t.start, t.length, t.joint_offset, t.joint_type = self.start, self.length, self.joint_offset, self.joint_type
        t.bending_stiffness, t.rod_length = self.bending_stiffness, self.rod_length
        t.b_plus0, t.b_minus0, t.rel0 = self.b_plus0, self.b_minus0, self.rel0
        sphere_fibre = np.full(sphere_count, -1, np.int32)
        joint_fibre = np.zeros(n_j, np.int32)
        for f, (first, n) in enumerate(zip(fibres.start, fibres.length, strict=True)):
            sphere_fibre[first : first + n] = f
            joint_fibre[offsets[f] : offsets[f] + max(int(n) - 1, 0)] = f
        t.sphere_fibre, t.joint_fibre = arr(sphere_fibre, wp.int32), arr(joint_fibre, wp.int32)
        t.joints = self.joint_count
        # (one thread on the CPU, unless Warp's experimental CPU blocks are on: kernels.blocks)
        self.block_threads = block_lanes(device, min(BLOCK_THREADS, 32 * -(-max(sphere_count, 1) // 32)))
        # structs (and the schedule) the kernels take but, in the variant launched, never read
        self._unused = (kpb.ContactSet(), rigid.SphereCoupling())
        self._schedule_unused = zeros(1, wp.int32)

    def advance(
        self,
        load_force,
        load_torque,
        mass,
        inertia,
        moment,
        position,
        velocity,
        angular_velocity,
        orientation,
        dt: float = 1.0,
        substeps: int = 1,
        baumgarte: float = 0.2,
        projection: int = 1,
        contact_force=None,
        average_over: int | None = None,
        reset: bool = True,
        schedule=None,
        sub_index: int = 0,
        sphere_scene=None,
    ) -> None:
        """One launch: every fibre's sub-steps (device arrays of all spheres, updated in place); moment: (S,) vec3d
        first moment s of the generalised mass (zeros for plain rigid bodies).

        contact_force: (S,) vec3d added to load_force (None: the kernel without contacts). average_over: the
        sub-steps the joint forces are averaged over (default: substeps); reset: zero the joint forces first.
        With contacts the launch is one sub-step: sub-step sub_index of the lattice step dt cut into schedule[b]
        sub-steps (a (B,) int32 device array, warpfibre.contacts.ContactForces.plan; b = sphere_scene[s], the scene
        of a fibre's first sphere s, a (S,) int32 device array); substeps and average_over are then not used.
        """
        with_contacts = contact_force is not None
        if with_contacts and (schedule is None or sphere_scene is None):
            raise ValueError("the contacts variant takes its sub-step count from a schedule array, per scene")
        if int(projection) == PROJECT_AFTER_STEP and not with_contacts and (average_over or substeps) != substeps:
            raise ValueError("projection after the step's last sub-step: without contacts the launch must hold the "
                             "whole step (average_over = substeps); one launch per sub-step knows its place in the "
                             "step only through the contacts variant's schedule")
        wp.launch(
            kf.advance_fibres_kernel(with_contacts, self.ball, self.weld),
            dim=self.fibres.count,
            device=self.device,
            inputs=[
                self.start,
                self.length,
                self.joint_offset,
                self.joint_type,
                self.bending_stiffness,
                self.rod_length,
                self.b_plus0,
                self.b_minus0,
                self.rel0,
                load_force,
                load_torque,
                contact_force if with_contacts else load_force,  # not read without contacts
                mass,
                inertia,
                moment,
                int(substeps),
                float(dt),
                float(baumgarte),
                int(projection),
                int(average_over or substeps),
                int(reset),
                schedule if with_contacts else self._schedule_unused,
                sphere_scene if with_contacts else self._schedule_unused,
                int(sub_index),
                position,
                velocity,
                angular_velocity,
                orientation,
                self.w,
                self.scratch,
                self.joint_force,
            ],
        )

    def advance_step(
        self,
        load_force,
        load_torque,
        mass,
        inertia,
        moment,
        position,
        velocity,
        angular_velocity,
        orientation,
        dt: float = 1.0,
        substeps: int = 1,
        baumgarte: float = 0.2,
        projection: int = 1,
        contacts=None,
        coupling=None,
        quiet_substeps: int | None = None,
        hold_quiet: bool = False,
    ) -> None:
        """One launch of one block: the whole lattice step's particle sub-steps (kernels.particle_block), arguments
        as advance. contacts: warpfibre.contacts.ContactForces whose pair list is current (None: no contacts); its
        contact_force ends holding the last sub-step's contact forces, its schedule the sub-steps each scene's step
        ran (a batch's scenes plan their own counts, as each does alone).
        quiet_substeps (contacts only; None: substeps): fewer sub-steps for a step without an engaged pair (the
        adaptive sub-steps, kernels.contact). coupling: kernels.rigid.SphereCoupling (None:
        the loads and masses are given): the loads and masses are first computed from the IB sums into its arrays,
        which the load and mass arguments must be, and the velocity changes are recorded at the end.

        hold_quiet (contacts only; ParticleUpdate.hold_quiet, which also asks quiet_substeps < substeps): before the
        block, one wide launch plans the step and computes the contact force for the whole of it, which a quiet step
        holds over its sub-steps (kernels.particle_block); with coupling that launch also makes the loads and
        masses (the contact force needs them)."""
        held = contacts is not None and hold_quiet
        quiet = int(quiet_substeps or substeps)
        # a batch's scenes plan their own sub-step counts (only the adaptive sub-steps make them differ)
        per_scene = contacts is not None and contacts.scenes > 1 and quiet < int(substeps)
        contact_set = self._unused[0] if contacts is None else contacts.kernel_set()
        if held:
            contacts.plan_for_block(position, velocity, load_force, mass, dt, coupling, angular_velocity)
        wp.launch(
            kpb.particle_block_kernel(contacts is not None, coupling is not None, self.ball, self.weld,
                                      self.stages(contacts is not None), held, per_scene),
            dim=self.block_threads,
            block_dim=self.block_threads,
            device=self.device,
            inputs=[self.topology, contact_set, coupling or self._unused[1], load_force, load_torque, mass, inertia,
                    moment, int(substeps), quiet, float(dt), float(baumgarte),
                    int(projection), position, velocity,
                    angular_velocity, orientation, self.w, self.scratch, self.joint_force],
        )

    def pool_bytes(self, contacts: bool) -> int:
        """Bytes the staged kernel's pool needs for this set (kernels.particle_block.staged_bytes)."""
        return kpb.staged_bytes(self.sphere_count, self.joint_count, contacts, self.ball, self.weld)

    def fits_pool(self, contacts: bool) -> bool:
        """Whether this set fits the staged kernel's pool (kernels.particle_block.POOL_BYTES)."""
        return self.pool_bytes(contacts) <= kpb.POOL_BYTES

    def stages(self, contacts: bool) -> bool:
        """Whether advance_step runs its sub-steps in the block's on-chip pool (the `staged` choice; decided on the
        first call for each contacts flag, not every step)."""
        if contacts not in self._stages:
            fits = self.fits_pool(contacts)
            if self.staged and not fits:
                raise ValueError(f"staged = True: {self.sphere_count} spheres and {self.joint_count} joints need "
                                 f"{self.pool_bytes(contacts)} bytes of the particle block's pool, which holds "
                                 f"{kpb.POOL_BYTES}")
            if self.staged is None:
                kind = "cuda" if wp.get_device(self.device).is_cuda else "cpu"
                self._stages[contacts] = fits and STAGED_BY_DEFAULT[kind]
            else:
                self._stages[contacts] = bool(self.staged)
        return self._stages[contacts]

    def step_result(self) -> StepResult:
        """The last step's joint forces and torques as (F, K, 3) arrays like the host solver's (one read-back)."""
        f = self.fibres
        values = self.joint_force.numpy()
        force = np.zeros((f.count, f.max_joints, 3))
        torque = np.zeros((f.count, f.max_joints, 3))
        offset = 0
        for i, n in enumerate(f.length):
            k = int(n) - 1
            force[i, :k], torque[i, :k] = values[offset : offset + k, :3], values[offset : offset + k, 3:]
            offset += k
        return StepResult(joint_force=force, joint_torque=torque, bending_energy=np.zeros(f.count))
