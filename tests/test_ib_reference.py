"""The production immersed-boundary kernels (sphere boxes, multi-direct forcing, spreading, internal momentum)
against a float64 NumPy evaluation of the same formulas (METHOD.md §2.2, §2.6)."""

import numpy as np
from test_markers_and_deltas import numpy_weights, roma_np

from reference import C, stream
from warpfibre.kernels import ibm
from warpfibre.kernels.lattice import WEIGHTS
from warpfibre.runtime import init_warp
from warpfibre.scene import scene_from_dict
from warpfibre.simulation import Simulation

wp = init_warp()


def test_first_forcing_iteration_and_spreading_match_numpy(device):
    shape = (16, 14, 12)
    force = np.array([1e-5, 0.0, -2e-5])
    scene = scene_from_dict({"domain": {"shape": list(shape)}, "fluid": {"tau": 0.8, "body_force": list(force)},
                             "initial": {"kind": "taylor_green", "amplitude": 0.01},
                             "spheres": {"radius": 3.0, "positions": [[7.3, 6.8, 5.6]],
                                         "velocity": [0.004, -0.002, 0.001], "angular_velocity": [0.0, 0.001, 0.0005],
                                         "iterations": 1}})
    sim = Simulation(scene, device)
    sim.advance(3)  # a developed, non-trivial state
    sp = sim.spheres
    f_post = sim.fluid.populations.numpy().astype(np.float64) + np.array(WEIGHTS)[:, None, None, None]
    pre = stream(f_post)  # pre-collision populations, periodic
    rho = pre.sum(0)
    u0 = (np.einsum("qa,qxyz->xyza", C, pre) + 0.5 * force) / rho[..., None]
    centre = sp.position.numpy()[0]
    velocity, omega = sp.velocity.numpy()[0], sp.angular_velocity.numpy()[0]

    # run exactly the first forcing iteration and its spreading, as couple() does
    sp._locate()
    sim.fluid.force_field.zero_()
    wp.launch(sp._forcing, dim=sp.marker_total, device=device,
              inputs=[1, sp.marker_position, sp.marker_sphere, sp.marker_direction, sp.marker_radius, sp.position,
                      sp.velocity, sp.angular_velocity, sp.box_origin, sp.box_density, sp.box_velocity,
                      sim.fluid.force_field, sp.sphere_scene, *shape, sp.marker_force, sp.marker_increment,
                      sp.marker_density])
    sp._spread_increments()

    markers = sp.marker_position.numpy().astype(np.float64)
    expected_markers = centre + sp.properties.marker_radius * sp.marker_direction.numpy().astype(np.float64)
    assert np.abs(markers - expected_markers).max() < 1e-5
    w = numpy_weights(markers, shape, roma_np)
    u_l = np.einsum("mxyz,xyzc->mc", w, u0)
    rho_l = np.einsum("mxyz,xyz->m", w, rho)
    desired = velocity + np.cross(omega, markers - centre)
    f_l = 2 * rho_l[:, None] * (desired - u_l)
    assert np.abs(sp.marker_force.numpy() - f_l).max() < 1e-6 * np.abs(f_l).max() + 1e-9
    assert np.abs(sp.marker_density.numpy() - rho_l).max() < 1e-6
    spread = np.einsum("mxyz,mc->xyzc", w, f_l * sp.marker_volume.numpy()[:, None])
    assert np.abs(sim.fluid.force_field.numpy() - spread).max() < 1e-6 * np.abs(spread).max()


def test_internal_momentum_matches_numpy(device):
    """sum_x alpha(x) rho u over the cells inside a sphere, alpha from 4^3 sub-samples (METHOD.md §2.6 (b))."""
    shape = (14, 14, 14)
    scene = scene_from_dict({"domain": {"shape": list(shape)}, "fluid": {"tau": 0.8},
                             "initial": {"kind": "uniform", "velocity": [0.01, 0.0, 0.0]},
                             "spheres": {"radius": 3.0, "positions": [[6.4, 6.7, 7.1]], "translation": "fixed"}})
    sim = Simulation(scene, device)
    sp = sim.spheres
    sim.fluid.force_field.zero_()
    sp._locate()
    sp.internal_linear.zero_()
    sp.internal_angular.zero_()
    sp._internal()
    rho, u = sim.fields()
    centre = sp.position.numpy()[0]
    sub = (np.arange(4) * 0.25 - 0.375)
    offsets = np.stack(np.meshgrid(sub, sub, sub, indexing="ij"), -1).reshape(-1, 3)
    x = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1).astype(float)
    alpha = (np.linalg.norm(x[..., None, :] + offsets - centre, axis=-1) < 3.0).mean(-1)
    expected = (alpha[..., None] * rho[..., None] * u).reshape(-1, 3).sum(0)
    expected_l = (alpha[..., None] * np.cross(x - centre, rho[..., None] * u)).reshape(-1, 3).sum(0)
    assert np.allclose(sp.internal_linear.numpy()[0], expected, rtol=1e-5, atol=1e-10)
    assert np.allclose(sp.internal_angular.numpy()[0], expected_l, rtol=1e-4, atol=1e-9)
    assert expected[0] > 0.9 * 0.01 * 4 / 3 * np.pi * 27  # the sphere volume of fluid moving at 0.01
    assert ibm.box_width(sp.properties.marker_radius) == sp.width
