"""The device twin of the fibre sub-steps: arrays and the launch.

advance_step launches kernels.particle_block, one thread block for every sphere: all sub-steps of a lattice step,
the contacts included, in one launch inside the captured step (warpfibre.fibres.advance_chains is the NumPy
reference it is tested against, tests/test_fibre_device.py).
"""

from __future__ import annotations

import numpy as np

from ..kernels import contact as kc
from ..kernels import fibres as kf
from ..kernels import particle_block as kpb
from ..kernels import rigid
from ..kernels.blocks import block_lanes
from .fibres import JOINT_TYPES, FibreSet, StepResult
from .fluid import wp

#: Threads of the particle block on a GPU (at most; fewer for small sets): the float64 solver needs ~200 registers.
BLOCK_THREADS = 256


class DeviceFibres:
    """Fibre structure and solver scratch on a device.

    Args:
        fibres: the fibre structure (host).
        sphere_count: all spheres of the simulation (fibre spheres first).
        device: Warp device.
    """

    def __init__(self, fibres: FibreSet, sphere_count: int, device: str):
        self.fibres, self.device = fibres, device
        self.sphere_count = int(sphere_count)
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
        joint_fibre = np.zeros(n_j, np.int32)
        for f, n in enumerate(fibres.length):
            joint_fibre[offsets[f] : offsets[f] + max(int(n) - 1, 0)] = f
        t.sphere_fibre, t.joint_fibre = arr(fibres.sphere_fibre(sphere_count), wp.int32), arr(joint_fibre, wp.int32)
        t.joints = self.joint_count
        # (one thread on the CPU, unless Warp's experimental CPU blocks are on: kernels.blocks)
        self.block_threads = block_lanes(device, min(BLOCK_THREADS, 32 * -(-max(sphere_count, 1) // 32)))
        # structs the kernel takes but, in the variant launched, never reads
        self._unused = (kc.ContactSet(), rigid.SphereCoupling())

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
        projection: bool = True,
        contacts=None,
        coupling=None,
        quiet_substeps: int | None = None,
    ) -> None:
        """One launch of one block: the whole lattice step's particle sub-steps (kernels.particle_block), on device
        arrays of all spheres, updated in place.

        Args:
            load_force, load_torque: (S,) vec3d loads held over the step; mass (S,) float64, inertia (S,) mat33d,
                moment (S,) vec3d: the generalised mass (kernels.rigid; zero moment for plain rigid bodies).
            position, velocity, angular_velocity (S,) vec3d, orientation (S,) quatd: the state.
            dt: the lattice step; substeps: its sub-steps; baumgarte: the drift factor; projection: project the
                positions back onto the joints after every sub-step.
            contacts: warpfibre.contacts.ContactForces whose pair list is current (None: no contacts); its
                contact_force ends holding the last sub-step's contact forces, its schedule the sub-steps each
                scene's step ran (a batch's scenes plan their own counts, as each does alone).
            coupling: kernels.rigid.SphereCoupling (None: the loads and masses are given): the loads and masses are
                first computed from the IB sums into its arrays, which the load and mass arguments must be, and the
                velocity changes are recorded at the end.
            quiet_substeps: (contacts only; None: substeps) fewer sub-steps for a step without an engaged pair (the
                adaptive sub-steps, kernels.contact).
        """
        quiet = int(quiet_substeps or substeps)
        # a batch's scenes plan their own sub-step counts (only the adaptive sub-steps make them differ)
        per_scene = contacts is not None and contacts.scenes > 1 and quiet < int(substeps)
        contact_set = self._unused[0] if contacts is None else contacts.kernel_set()
        wp.launch(
            kpb.particle_block_kernel(contacts is not None, coupling is not None, self.ball, self.weld, per_scene),
            dim=self.block_threads,
            block_dim=self.block_threads,
            device=self.device,
            inputs=[self.topology, contact_set, coupling or self._unused[1], load_force, load_torque, mass, inertia,
                    moment, int(substeps), quiet, float(dt), float(baumgarte), int(bool(projection)), position,
                    velocity, angular_velocity, orientation, self.w, self.scratch, self.joint_force],
        )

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
