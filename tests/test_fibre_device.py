"""The device fibre solver (kernels.particle_block) against the NumPy reference (warpfibre.core.fibres), to
round-off."""

import numpy as np
import pytest

from warpfibre.core.fibre_device import DeviceFibres
from warpfibre.core.fibres import (
    ChainState,
    advance_chains,
    build_fibres,
)
from warpfibre.runtime import init_warp
from warpfibre.setup.layout import straight_chain

wp = init_warp()


def advance_and_compare(fibres, dev, host, mass, inertia, moment, rng, device, substeps, projection=True):
    """Five steps of random loads through the NumPy reference (host, in place) and the device solver; assert the
    states and joint forces agree to round-off; return both step results (reference, device)."""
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
        dev.advance_step(wp.array(force, dtype=wp.vec3d, device=device),
                         wp.array(torque, dtype=wp.vec3d, device=device), *coefficients, arrays["position"],
                         arrays["velocity"], arrays["angular_velocity"], arrays["orientation"], substeps=substeps,
                         projection=projection)
    assert np.abs(arrays["position"].numpy() - host.position).max() < 1e-10
    assert np.abs(arrays["velocity"].numpy() - host.velocity).max() < 1e-13
    assert np.abs(arrays["angular_velocity"].numpy() - host.angular_velocity).max() < 1e-13
    assert np.abs(arrays["orientation"].numpy() - host.orientation).max() < 1e-12
    device_result = dev.step_result()
    active = fibres.active
    assert np.abs(device_result.joint_force[active] - result.joint_force[active]).max() < 1e-10
    return result, device_result


@pytest.mark.parametrize("joint_type, gamma", [("flexible", 0.0), ("bending", 200.0), ("stiff", 0.0)])
def test_device_solver_matches_numpy(device, joint_type, gamma):
    rng = np.random.default_rng(5)
    chains = [straight_chain(rng.uniform(0, 50, 3), rng.normal(size=3), n, 7.2, bend_angle=0.2) for n in (2, 5, 3)]
    fibres = build_fibres(chains, [joint_type] * 3, [gamma] * 3, [7.2] * 3)
    s = int(fibres.length.sum())
    x = np.concatenate([c for c, _ in chains])
    mass = rng.uniform(2000, 3000, s)
    inertia = np.array([np.eye(3) * rng.uniform(3e4, 4e4) + 1e3 * np.diag(rng.uniform(0, 1, 3)) for _ in range(s)])
    host = ChainState(position=x.copy(), velocity=rng.normal(0, 1e-3, (s, 3)),
                      angular_velocity=rng.normal(0, 1e-4, (s, 3)), orientation=np.tile([0.0, 0, 0, 1], (s, 1)))
    dev = DeviceFibres(fibres, s, device)
    moment = rng.normal(0, 50.0, (s, 3))  # couples translation and rotation in the generalised mass
    advance_and_compare(fibres, dev, host, mass, inertia, moment, rng, device, substeps=3)


def test_mixed_joint_kinds_and_free_spheres_match_numpy(device):
    """One set with welded, bending and flexible fibres and a free sphere: the kernel with both the 3x3 ball and
    the 6x6 weld solver compiled (runtime branch per fibre), and the joint-less path, against the reference."""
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
    dev = DeviceFibres(fibres, s, device)
    assert dev.ball and dev.weld
    result, device_result = advance_and_compare(fibres, dev, host, mass, inertia, moment, rng, device, substeps=2)
    active = fibres.active
    assert np.abs(device_result.joint_torque[active] - result.joint_torque[active]).max() < 1e-9
