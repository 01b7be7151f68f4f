"""The production immersed-boundary kernels (multi-direct forcing with its stencil moments and spreading, the
implicit correction, internal momentum) against a float64 NumPy evaluation of the same formulas (METHOD.md §2.2,
§2.6)."""

import numpy as np
import pytest
from test_markers_and_deltas import numpy_weights, peskin_np, roma_np

from reference import C, stream
from warpfibre.core.simulation import Simulation
from warpfibre.kernels import grid
from warpfibre.kernels.lattice import WEIGHTS
from warpfibre.runtime import init_warp
from warpfibre.setup.scene import scene_from_dict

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

    # run exactly the first forcing iteration, interpolation and spreading, as force_and_sums() does
    sp.release()  # clears the last step's force over its markers' stencils, as force_and_sums() does for one iteration
    assert not np.any(sim.fluid.force_field.numpy())
    sp._force_iteration(0)  # iterations = 1: the marker_iteration launch of force_and_sums(), into the force field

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


@pytest.mark.parametrize("delta, phi", [("roma", roma_np), ("peskin", peskin_np)])
def test_stencil_lanes_match_numpy_for_both_deltas(device, delta, phi):
    """The per-marker stencil kernels (marker_iteration, marker_correction) against dense NumPy
    weights for both delta kernels, with markers moved onto half-integer and integer coordinates (the edges of
    Roma's 3-node stencil) and a non-zero force field in the interpolation."""
    shape = (16, 14, 12)
    scene = scene_from_dict({"domain": {"shape": list(shape)}, "fluid": {"tau": 0.8},
                             "initial": {"kind": "taylor_green", "amplitude": 0.01},
                             "spheres": {"radius": 3.0, "positions": [[7.3, 6.8, 5.6]], "delta": delta,
                                         "velocity": [0.004, -0.002, 0.001], "angular_velocity": [0.0, 0.001, 0.0005],
                                         "iterations": 1}})
    sim = Simulation(scene, device)
    sim.advance(2)
    sp = sim.spheres
    f_post = sim.fluid.populations.numpy().astype(np.float64) + np.array(WEIGHTS)[:, None, None, None]
    pre = stream(f_post)
    rho = pre.sum(0)
    u0 = np.einsum("qa,qxyz->xyza", C, pre) / rho[..., None]
    rng = np.random.default_rng(5)
    field = rng.normal(scale=1e-4, size=(*shape, 3)).astype(np.float32)
    read = wp.array(field, dtype=wp.vec3, device=device)
    write = wp.zeros_like(read)
    centre = sp.position.numpy()[0]
    markers = centre + sp.properties.marker_radius * sp.marker_direction.numpy().astype(np.float64)
    markers[:40] = np.round(markers[:40] * 2) / 2  # half-integer and integer coordinates
    sp.marker_position.assign(markers.astype(np.float32))
    markers = markers.astype(np.float32).astype(np.float64)
    w = numpy_weights(markers, shape, phi)
    rho_l = np.einsum("mxyz,xyz->m", w, rho)
    desired = sp.velocity.numpy()[0] + np.cross(sp.angular_velocity.numpy()[0], markers - centre)
    volume = sp.marker_volume.numpy()[:, None].astype(np.float64)

    # a first iteration at the given markers: gathers the stencil moments, no IB force yet
    sp._iterate(1, read, write, place=False)
    first = 2 * rho_l[:, None] * (desired - np.einsum("mxyz,xyzc->mc", w, u0))
    assert np.abs(sp.marker_density.numpy() - rho_l).max() < 1e-6
    assert np.abs(sp.marker_increment.numpy() - first).max() < 1e-5 * np.abs(first).max()
    assert np.abs(sp.marker_force.numpy() - first).max() < 1e-5 * np.abs(first).max()
    increment = sp.marker_increment.numpy().astype(np.float64)
    spread = np.einsum("mxyz,mc->xyzc", w, increment * volume)
    assert np.abs(write.numpy() - spread).max() < 1e-6 * np.abs(spread).max()

    # a later iteration: the stored moments with the force in `read`; it spreads its increment and the last one
    # (its target field held the force of two iterations ago)
    again = wp.zeros_like(read)
    sp._iterate(0, read, again)
    u_l = np.einsum("mxyz,xyzc->mc", w, u0 + field / (2 * rho[..., None]))
    f_l = 2 * rho_l[:, None] * (desired - u_l)
    assert np.abs(sp.marker_increment.numpy() - f_l).max() < 1e-5 * np.abs(f_l).max()
    assert np.abs(sp.marker_force.numpy() - increment - f_l).max() < 1e-5 * np.abs(f_l).max()
    spread = np.einsum("mxyz,mc->xyzc", w, (increment + sp.marker_increment.numpy()) * volume)
    assert np.abs(again.numpy() - spread).max() < 1e-6 * np.abs(spread).max()

    # the implicit correction (kernels.ibm.marker_correction_kernel): lever arm R_L n_l, spread at the markers
    dv, dw = np.array([1e-3, -2e-3, 5e-4]), np.array([2e-4, 1e-4, -3e-4])
    sp.velocity_change.assign(dv[None])
    sp.angular_velocity_change.assign(dw[None])
    before = sp.marker_force.numpy().astype(np.float64)
    sim.fluid.force_field.zero_()
    sp.correct()
    arm = sp.properties.marker_radius * sp.marker_direction.numpy().astype(np.float64)
    correction = 2 * sp.marker_density.numpy()[:, None] * (dv + np.cross(dw, arm))
    assert np.abs(sp.marker_force.numpy() - before - correction).max() < 1e-5 * np.abs(correction).max()
    spread = np.einsum("mxyz,mc->xyzc", w, correction * volume)
    assert np.abs(sim.fluid.force_field.numpy() - spread).max() < 1e-5 * np.abs(spread).max()


def test_internal_momentum_matches_numpy(device):
    """sum_x alpha(x) rho u over the cells inside a sphere, alpha from 4^3 sub-samples (METHOD.md §2.6 (b))."""
    shape = (14, 14, 14)
    scene = scene_from_dict({"domain": {"shape": list(shape)}, "fluid": {"tau": 0.8},
                             "initial": {"kind": "uniform", "velocity": [0.01, 0.0, 0.0]},
                             "spheres": {"radius": 3.0, "positions": [[6.4, 6.7, 7.1]], "translation": "fixed"}})
    sim = Simulation(scene, device)
    sp = sim.spheres
    sim.fluid.force_field.zero_()
    sp.sums.zero_()
    sp._sum_loads()  # kernels.ibm.sphere_sums: the internal momentum is values 19-24 of each sphere's sums
    linear, angular = sp.internal_momentum()
    rho, u = sim.fields()
    centre = sp.position.numpy()[0]
    sub = (np.arange(4) * 0.25 - 0.375)
    offsets = np.stack(np.meshgrid(sub, sub, sub, indexing="ij"), -1).reshape(-1, 3)
    x = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1).astype(float)
    alpha = (np.linalg.norm(x[..., None, :] + offsets - centre, axis=-1) < 3.0).mean(-1)
    expected = (alpha[..., None] * rho[..., None] * u).reshape(-1, 3).sum(0)
    expected_l = (alpha[..., None] * np.cross(x - centre, rho[..., None] * u)).reshape(-1, 3).sum(0)
    assert np.allclose(linear[0], expected, rtol=1e-5, atol=1e-10)
    assert np.allclose(angular[0], expected_l, rtol=1e-4, atol=1e-9)
    assert expected[0] > 0.9 * 0.01 * 4 / 3 * np.pi * 27  # the sphere volume of fluid moving at 0.01
    assert grid.box_width(sp.properties.marker_radius) == sp.width


@pytest.mark.parametrize("internal", ["integrate", "rigid"])
def test_fused_update_and_correction_equal_the_two_launches(device, internal):
    """kernels.rigid.update_and_correct_kernel (every marker block computes its sphere's update, the first one writes
    it, all spread the correction) gives what the thread-per-sphere update followed by the correction launch gives,
    bit for bit on the CPU and to float32 round-off on a GPU: positions, velocities, orientations, loads, internal
    momenta, marker forces and the force field."""
    from warpfibre.kernels import rigid

    scene = scene_from_dict({"domain": {"shape": [24, 20, 20]}, "fluid": {"tau": 0.8},
                             "initial": {"kind": "taylor_green", "amplitude": 0.01},
                             "spheres": {"radius": 3.0, "positions": [[7.3, 9.8, 9.6], [16.1, 10.4, 10.2]],
                                         "density_ratio": 1.5, "internal_fluid": internal,
                                         "velocity": [0.004, -0.002, 0.001], "angular_velocity": [0.0, 0.001, 0.0005],
                                         "gravity": [0.0, 0.0, -1e-6]}})
    sim = Simulation(scene, device)
    sim.advance(3)
    sp = sim.spheres
    sp.force_and_sums()
    names = ("position", "velocity", "angular_velocity", "orientation", "hydro_force", "hydro_torque",
             "velocity_change", "angular_velocity_change", "internal_linear_previous", "internal_angular_previous",
             "marker_force")
    start = {n: wp.clone(getattr(sp, n)) for n in names}
    field = wp.clone(sim.fluid.force_field)

    def outcome():
        return {n: getattr(sp, n).numpy().copy() for n in names} | {"force_field": sim.fluid.force_field.numpy().copy()}

    sp.update_free()
    fused = outcome()
    for n in names:
        wp.copy(getattr(sp, n), start[n])
    wp.copy(sim.fluid.force_field, field)
    wp.launch(rigid.update_spheres, dim=sp.count, device=device, inputs=[sp.free])
    sp.correct()
    separate = outcome()
    moved = np.abs(fused["position"] - start["position"].numpy()).max()
    assert moved > 1e-4 and np.abs(fused["velocity_change"]).max() > 0.0  # the step did something
    for key, value in fused.items():
        if device == "cpu":
            assert np.array_equal(value, separate[key]), key
        else:  # float32 atomic adds into the force field land in a different order on every GPU launch
            assert np.allclose(value, separate[key], rtol=1e-5, atol=1e-6 * np.abs(separate[key]).max()), key
