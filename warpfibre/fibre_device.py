"""The device twin of the fibre sub-steps (kernels.fibres.advance_fibres_kernel): arrays and the launch.

Without contacts one launch runs all sub-steps of a lattice step; with contacts (warpfibre.particles) the
host launches one sub-step at a time, the contact forces between them. Used inside the captured step on the
GPU; warpfibre.fibres.advance_chains is the NumPy reference it is tested against (tests/test_fibre_device.py)
and the CPU path.
"""

from __future__ import annotations

import numpy as np

from .fibres import FibreSet, StepResult
from .fluid import wp
from .kernels import fibres as kf


class DeviceFibres:
    """Fibre structure and solver scratch on a device.

    Args:
        fibres: the fibre structure (host).
        sphere_count: all spheres of the simulation (fibre spheres first).
        device: Warp device.
    """

    def __init__(self, fibres: FibreSet, sphere_count: int, device: str):
        self.fibres, self.device = fibres, device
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
        self.w = wp.zeros(sphere_count, dtype=kf.mat66d, device=device)
        self.v = wp.zeros(sphere_count, dtype=kf.vec6d, device=device)
        self.scratch = [wp.zeros(n_j, dtype=kf.mat66d, device=device) for _ in range(4)]
        self.y = wp.zeros(n_j, dtype=kf.vec6d, device=device)
        self.lam = wp.zeros(n_j, dtype=kf.vec6d, device=device)
        self.joint_force = wp.zeros(n_j, dtype=kf.vec6d, device=device)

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
        projection: bool = True,
        contact_force=None,
        average_over: int | None = None,
        reset: bool = True,
    ) -> None:
        """One launch: every fibre's sub-steps (device arrays of all spheres, updated in place); moment: (S,) vec3d
        first moment s of the generalised mass (zeros for plain rigid bodies).

        contact_force: (S,) vec3d added to load_force (None: the kernel without contacts). average_over: the
        sub-steps the joint forces are averaged over (default: substeps); reset: zero the joint forces first.
        """
        ja, jb, d, up = self.scratch
        with_contacts = contact_force is not None
        wp.launch(
            kf.advance_fibres_kernel(with_contacts),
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
                position,
                velocity,
                angular_velocity,
                orientation,
                self.w,
                self.v,
                ja,
                jb,
                d,
                up,
                self.y,
                self.lam,
                self.joint_force,
            ],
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
