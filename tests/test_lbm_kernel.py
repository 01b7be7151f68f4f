"""The fused stream-collide kernel against the float64 NumPy reference (tests/reference.py)."""

import numpy as np
import pytest

from reference import W, collide, stream
from warpfibre.core.simulation import Simulation
from warpfibre.setup.scene import scene_from_dict


@pytest.mark.parametrize("collision", ["trt", "bgk"])
@pytest.mark.parametrize("walls", ["none", "y", "xz", "xyz"])
def test_kernel_matches_reference(device, collision, walls):
    """Three steps of a random smooth state with a body force and moving walls, against NumPy: one pair of walls
    (the shorthand keys), a duct and a closed box with a moving face on every wall axis (edge and corner links
    bounce with the mean of the faces they cross)."""
    data = {"domain": {"shape": [5, 6, 7], "walls": walls}, "fluid": {"tau": 0.7, "collision": collision,
                                                                      "body_force": [2e-5, -1e-5, 3e-5]},
            "initial": {"kind": "taylor_green", "amplitude": 0.02}}
    if walls == "y":
        data["walls"] = {"lower_velocity": [0.01, 0.0, -0.005], "upper_velocity": [-0.02, 0.0, 0.0]}
    elif walls != "none":
        data["walls"] = {"x_lower": [0.0, 0.01, -0.004], "z_upper": [0.03, -0.01, 0.0], "z_lower": [0.0, 0.005, 0.0]}
        if walls == "xyz":
            data["walls"]["y_upper"] = [-0.02, 0.0, 0.01]
    sim = Simulation(scene_from_dict(data), device)
    p = sim.derived.fluid
    rng = np.random.default_rng(1)
    g0 = sim.fluid.populations.numpy() + rng.normal(0, 1e-4, sim.fluid.populations.shape).astype(np.float32)
    sim.fluid.populations.assign(g0)
    f = g0.astype(np.float64) + W[:, None, None, None]
    force = np.broadcast_to(np.array(p.body_force), f.shape[1:] + (3,))
    assert p.wall_axes == tuple("xyz".index(a) for a in walls if a in "xyz")
    for _ in range(3):
        sim.advance(1)
        f, _, _ = collide(stream(f, p.wall_axes, p.wall_velocities), force, p.omega_plus, p.omega_minus)
    g = sim.fluid.populations.numpy().astype(np.float64) + W[:, None, None, None]
    # float32 deviations against float64: round-off of the deviations (~1e-3) only
    assert np.abs(g - f).max() < 2e-8
    assert sim.fluid.steps_done() == 3


def test_moments_have_velocity_shift(device):
    """rho u = sum f c + F/2: a fluid at rest under a body force reports u = F/2 at the first step."""
    force = 1e-4
    sim = Simulation(scene_from_dict({"domain": {"shape": [4, 4, 4]}, "fluid": {"body_force": [force, 0, 0]}}), device)
    # initialise() stores sum f c = rho u - F/2 for the requested u = 0
    _, u = sim.fields()
    assert np.allclose(u[..., 0], 0.0, atol=1e-9)
    sim.advance(1)
    _, u = sim.fields()
    assert np.allclose(u[..., 0], force, rtol=1e-4)
