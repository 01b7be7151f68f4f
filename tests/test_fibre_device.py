"""The device fibre solver (kernels.fibres) against the NumPy reference (warpfibre.fibres), to round-off."""

import numpy as np
import pytest

from warpfibre.fibre_device import DeviceFibres
from warpfibre.fibres import (
    JOINT_TYPES,
    PROJECT_AFTER_STEP,
    ChainState,
    advance_chains,
    build_fibres,
    joint_gaps,
    orientation_errors,
    straight_chain,
)
from warpfibre.runtime import init_warp

wp = init_warp()


def advance_and_compare(fibres, dev, host, mass, inertia, moment, rng, device, substeps, projection=1):
    """Five steps of random loads through the NumPy reference (host, in place) and the device solver (its one-block
    or its thread-per-fibre kernel, as dev.single_block says); assert the states and joint forces agree to
    round-off; return both step results (reference, device). projection: the mode (warpfibre.fibres)."""
    s = len(mass)
    arrays = {name: wp.array(getattr(host, name).copy(), dtype=dtype, device=device) for name, dtype in
              (("position", wp.vec3d), ("velocity", wp.vec3d), ("angular_velocity", wp.vec3d),
               ("orientation", wp.quatd))}
    coefficients = [wp.array(mass, dtype=wp.float64, device=device), wp.array(inertia, dtype=wp.mat33d, device=device),
                    wp.array(moment, dtype=wp.vec3d, device=device)]
    for _ in range(5):
        force, torque = rng.normal(0, 1e-2, (s, 3)), rng.normal(0, 1e-1, (s, 3))
        result = advance_chains(fibres, host, force, torque, mass, inertia, substeps=substeps, moment=moment,
                                projection=projection)
        launch = dev.advance_step if dev.single_block else dev.advance
        launch(wp.array(force, dtype=wp.vec3d, device=device), wp.array(torque, dtype=wp.vec3d, device=device),
               *coefficients, arrays["position"], arrays["velocity"], arrays["angular_velocity"],
               arrays["orientation"], substeps=substeps, projection=projection)
    assert np.abs(arrays["position"].numpy() - host.position).max() < 1e-10
    assert np.abs(arrays["velocity"].numpy() - host.velocity).max() < 1e-13
    assert np.abs(arrays["angular_velocity"].numpy() - host.angular_velocity).max() < 1e-13
    assert np.abs(arrays["orientation"].numpy() - host.orientation).max() < 1e-12
    device_result = dev.step_result()
    active = fibres.active
    assert np.abs(device_result.joint_force[active] - result.joint_force[active]).max() < 1e-10
    return result, device_result


#: the device kernels: the one-block kernel on copies in its on-chip pool, the same in global memory, thread per fibre
KERNELS = {"staged": (True, True), "one-block": (True, False), "thread-per-fibre": (False, None)}


@pytest.mark.parametrize("kernel", list(KERNELS))
@pytest.mark.parametrize("joint_type, gamma", [("flexible", 0.0), ("bending", 200.0), ("stiff", 0.0)])
def test_device_solver_matches_numpy(device, joint_type, gamma, kernel):
    rng = np.random.default_rng(5)
    chains = [straight_chain(rng.uniform(0, 50, 3), rng.normal(size=3), n, 7.2, bend_angle=0.2) for n in (2, 5, 3)]
    fibres = build_fibres(chains, [joint_type] * 3, [gamma] * 3, [7.2] * 3)
    s = int(fibres.length.sum())
    x = np.concatenate([c for c, _ in chains])
    mass = rng.uniform(2000, 3000, s)
    inertia = np.array([np.eye(3) * rng.uniform(3e4, 4e4) + 1e3 * np.diag(rng.uniform(0, 1, 3)) for _ in range(s)])
    host = ChainState(position=x.copy(), velocity=rng.normal(0, 1e-3, (s, 3)),
                      angular_velocity=rng.normal(0, 1e-4, (s, 3)), orientation=np.tile([0.0, 0, 0, 1], (s, 1)))
    single_block, staged = KERNELS[kernel]
    dev = DeviceFibres(fibres, s, device, single_block=single_block, staged=staged)
    moment = rng.normal(0, 50.0, (s, 3))  # couples translation and rotation in the generalised mass
    advance_and_compare(fibres, dev, host, mass, inertia, moment, rng, device, substeps=3)


@pytest.mark.parametrize("kernel", list(KERNELS))
def test_mixed_joint_kinds_and_free_spheres_match_numpy(device, kernel):
    """One set with welded, bending and flexible fibres and a free sphere: the kernel with both the 3x3 ball and
    the 6x6 weld solver compiled (runtime branch per fibre), and the joint-less path, against the reference; the
    staged kernel's pool holds both solvers' scratch."""
    rng = np.random.default_rng(11)
    types = ["stiff", "bending", "flexible", "flexible", "stiff"]
    lengths = (3, 4, 1, 6, 2)
    chains = [straight_chain(rng.uniform(0, 50, 3), rng.normal(size=3), n, 7.2, bend_angle=0.2) for n in lengths]
    fibres = build_fibres(chains, types, [150.0] * 5, [7.2] * 5)
    s = int(fibres.length.sum())
    mass = rng.uniform(2000, 3000, s)
    inertia = np.array([np.eye(3) * rng.uniform(3e4, 4e4) + 1e3 * np.diag(rng.uniform(0, 1, 3)) for _ in range(s)])
    moment = rng.normal(0, 50.0, (s, 3))
    host = ChainState(position=np.concatenate([c for c, _ in chains]), velocity=rng.normal(0, 1e-3, (s, 3)),
                      angular_velocity=rng.normal(0, 1e-4, (s, 3)), orientation=np.tile([0.0, 0, 0, 1], (s, 1)))
    single_block, staged = KERNELS[kernel]
    dev = DeviceFibres(fibres, s, device, single_block=single_block, staged=staged)
    assert dev.ball and dev.weld
    result, device_result = advance_and_compare(fibres, dev, host, mass, inertia, moment, rng, device, substeps=2)
    active = fibres.active
    assert np.abs(device_result.joint_torque[active] - result.joint_torque[active]).max() < 1e-9


@pytest.mark.parametrize("kernel", list(KERNELS))
def test_projection_after_the_step_only_matches_numpy_and_closes_the_joints(device, kernel):
    """fibres.project_after = step (PROJECT_AFTER_STEP): the position projection only after a lattice step's last
    of 3 sub-steps, welded, bending and flexible fibres and a free sphere: every device kernel follows the
    reference to round-off, and the joints are closed at the step's end as with the projection every sub-step."""
    rng = np.random.default_rng(12)
    types, lengths = ["stiff", "bending", "flexible", "flexible"], (3, 4, 1, 6)
    chains = [straight_chain(rng.uniform(0, 50, 3), rng.normal(size=3), n, 7.2, bend_angle=0.2) for n in lengths]
    fibres = build_fibres(chains, types, [150.0] * 4, [7.2] * 4)
    s = int(fibres.length.sum())
    mass = rng.uniform(2000, 3000, s)
    inertia = np.array([np.eye(3) * rng.uniform(3e4, 4e4) for _ in range(s)])
    moment = rng.normal(0, 50.0, (s, 3))
    host = ChainState(position=np.concatenate([c for c, _ in chains]), velocity=rng.normal(0, 1e-3, (s, 3)),
                      angular_velocity=rng.normal(0, 1e-4, (s, 3)), orientation=np.tile([0.0, 0, 0, 1], (s, 1)))
    single_block, staged = KERNELS[kernel]
    dev = DeviceFibres(fibres, s, device, single_block=single_block, staged=staged)
    advance_and_compare(fibres, dev, host, mass, inertia, moment, rng, device, substeps=3,
                        projection=PROJECT_AFTER_STEP)
    assert np.abs(joint_gaps(fibres, host.position, host.orientation)).max() < 1e-10
    welded = fibres.joint_type == JOINT_TYPES.index("stiff")
    assert np.abs(orientation_errors(fibres, host.orientation)[welded]).max() < 1e-10
    if not single_block:  # one launch per sub-step without contacts cannot tell the step's last sub-step
        arrays = [wp.zeros(s, dtype=t, device=device) for t in (wp.vec3d, wp.vec3d, wp.float64, wp.mat33d, wp.vec3d,
                                                                wp.vec3d, wp.vec3d, wp.vec3d, wp.quatd)]
        with pytest.raises(ValueError, match="projection after the step"):
            dev.advance(*arrays, substeps=1, average_over=3, projection=PROJECT_AFTER_STEP)


def test_staged_kernel_equals_the_global_memory_kernel_bit_for_bit_and_refuses_a_set_too_large(device):
    """The staged one-block kernel runs the same arithmetic in the same order on copies in its pool: the states and
    joint forces equal those of the global-memory kernel exactly (on the CPU; a GPU may fuse differently). A set
    larger than the pool runs in global memory by default and is refused when staging is forced."""
    from warpfibre.kernels.particle_block import POOL_BYTES, staged_bytes

    rng = np.random.default_rng(3)
    types = ["stiff", "bending", "flexible"]
    chains = [straight_chain(rng.uniform(0, 50, 3), rng.normal(size=3), n, 7.2, bend_angle=0.3) for n in (4, 6, 3)]
    fibres = build_fibres(chains, types, [120.0] * 3, [7.2] * 3)
    s = int(fibres.length.sum())
    mass = wp.array(rng.uniform(2000, 3000, s), dtype=wp.float64, device=device)
    inertia = wp.array(np.array([np.eye(3) * rng.uniform(3e4, 4e4) for _ in range(s)]), dtype=wp.mat33d,
                       device=device)
    moment = wp.array(rng.normal(0, 50.0, (s, 3)), dtype=wp.vec3d, device=device)
    x0 = np.concatenate([c for c, _ in chains])
    loads = [(rng.normal(0, 1e-2, (s, 3)), rng.normal(0, 1e-1, (s, 3))) for _ in range(4)]
    ends = {}
    for staged in (True, False):
        dev = DeviceFibres(fibres, s, device, single_block=True, staged=staged)
        assert dev.stages(False) == staged
        state = [wp.array(x0, dtype=wp.vec3d, device=device), wp.zeros(s, dtype=wp.vec3d, device=device),
                 wp.zeros(s, dtype=wp.vec3d, device=device),
                 wp.array(np.tile([0.0, 0, 0, 1], (s, 1)), dtype=wp.quatd, device=device)]
        for force, torque in loads:
            dev.advance_step(wp.array(force, dtype=wp.vec3d, device=device),
                             wp.array(torque, dtype=wp.vec3d, device=device), mass, inertia, moment, *state,
                             substeps=3)
        ends[staged] = [a.numpy().copy() for a in state] + [dev.joint_force.numpy().copy()]
    assert np.abs(ends[True][0] - x0).max() > 1e-3  # the fibres moved
    for a, b in zip(ends[True], ends[False], strict=True):
        if device == "cpu":
            assert np.array_equal(a, b)
        else:
            assert np.abs(a - b).max() <= 1e-12 * max(np.abs(b).max(), 1.0)
    big = 400
    assert staged_bytes(big, big - 1, True, True, True) > POOL_BYTES
    chain = [straight_chain(np.zeros(3), np.array([1.0, 0, 0]), big, 7.2)]
    large = build_fibres(chain, ["flexible"], [0.0], [7.2])
    assert not DeviceFibres(large, big, device, single_block=True).stages(True)
    with pytest.raises(ValueError, match="pool"):
        DeviceFibres(large, big, device, single_block=True, staged=True).stages(True)
