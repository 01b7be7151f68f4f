"""Fluid physics against exact solutions (METHOD.md §7.3), on the CPU device."""

import numpy as np
import pytest

from warpfibre.core.simulation import Simulation
from warpfibre.setup import analytic
from warpfibre.setup.scene import scene_from_dict


def taylor_green_viscosity(device, n, tau, collision, amplitude=1e-3):
    """Viscosity measured from the energy decay of a 2-D Taylor-Green vortex in an n x n box."""
    sim = Simulation(scene_from_dict({"domain": {"shape": [n, n, 1]}, "fluid": {"tau": tau, "collision": collision},
                                      "initial": {"kind": "taylor_green", "amplitude": amplitude}}), device)
    nu = (tau - 0.5) / 3.0
    rate_per_nu = analytic.taylor_green_energy_decay_rate(n, 1.0)
    steps = int(round(1.0 / (nu * rate_per_nu)))  # energy falls by e over the measurement
    sim.advance(max(4, steps // 10))  # let the initial non-equilibrium transient pass
    e0, s0 = sim.diagnostics().kinetic_energy, sim.step_index
    sim.advance(steps)
    e1 = sim.diagnostics().kinetic_energy
    return -np.log(e1 / e0) / (sim.step_index - s0) / rate_per_nu, nu


@pytest.mark.parametrize("collision", ["trt", "bgk"])
@pytest.mark.parametrize("tau", [0.6, 1.0])
def test_taylor_green_viscosity(device, collision, tau):
    """nu = (tau - 1/2)/3 within 1 % (64^2 box)."""
    measured, nu = taylor_green_viscosity(device, 64, tau, collision)
    assert abs(measured / nu - 1) < 0.01


@pytest.mark.parametrize("collision, tau", [("trt", 0.6), ("trt", 1.0), ("bgk", 1.0)])
def test_taylor_green_second_order(device, collision, tau):
    """The viscosity error falls as 1/n^2: observed order 2 +- 0.3 from n = 24, 48, 96."""
    errors = [abs(taylor_green_viscosity(device, n, tau, collision)[0] / ((tau - 0.5) / 3) - 1) for n in (24, 48, 96)]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(np.abs(orders - 2.0) < 0.3), (errors, orders)


def test_shear_wave_decay(device):
    """u_x = A sin(k y) decays as exp(-nu k^2 t) within 1 %."""
    n, tau = 48, 0.8
    sim = Simulation(scene_from_dict({"domain": {"shape": [1, n, 1]}, "fluid": {"tau": tau},
                                      "initial": {"kind": "shear_wave", "amplitude": 1e-3}}), device)
    nu, k = (tau - 0.5) / 3, 2 * np.pi / n
    sim.advance(50)
    a0 = sim.fields()[1][..., 0].max()
    sim.advance(2000)
    a1 = sim.fields()[1][..., 0].max()
    assert abs(-np.log(a1 / a0) / 2000 / (nu * k * k) - 1) < 0.01


@pytest.mark.parametrize("tau", [0.7, 1.3])
def test_plane_couette_linear(device, tau):
    """Moving walls: the steady profile is linear to 1e-3 of the wall speed difference."""
    n, speed = 16, 0.01
    scene = scene_from_dict({"domain": {"shape": [2, 2, n], "walls": "z"}, "fluid": {"tau": tau},
                             "walls": {"upper_velocity": [speed, 0, 0]}})
    sim = Simulation(scene, device)
    nu = (tau - 0.5) / 3
    sim.advance(int(12 * n * n / (np.pi ** 2 * nu)))  # slowest mode down by e^-12
    u = sim.fields()[1][..., 0].mean(axis=(0, 1))
    exact = analytic.couette_startup(n, 0.0, speed, nu, np.inf)
    assert np.abs(u - exact).max() / speed < 1e-3


def test_shear_startup_matches_series(device):
    """Start-up of simple shear (scene [shear]) follows the exact sine series at an intermediate time."""
    n = 24
    scene = scene_from_dict({"domain": {"shape": [2, 2, n], "walls": "z"}, "fluid": {"tau": 0.8},
                             "shear": {"rate": 4e-4}})
    sim = Simulation(scene, device)
    sim.advance(600)
    u = sim.fields()[1][..., 0].mean(axis=(0, 1))
    f = sim.derived.fluid
    lower, upper = f.wall_velocities[2]
    exact = analytic.couette_startup(n, lower[0], upper[0], f.viscosity, 600)
    assert np.abs(u - exact).max() / upper[0] < 5e-3


def test_poiseuille_trt_magic(device):
    """Body-force channel flow is parabolic within 1 % (TRT, magic 3/16: wall exactly half-way)."""
    n, tau, g = 16, 0.9, 1e-6
    scene = scene_from_dict({"domain": {"shape": [2, 2, n], "walls": "z"},
                             "fluid": {"tau": tau, "body_force": [g, 0, 0]}})
    sim = Simulation(scene, device)
    nu = (tau - 0.5) / 3
    sim.advance(int(14 * n * n / (np.pi ** 2 * nu)))
    u = sim.fields()[1][..., 0].mean(axis=(0, 1))
    exact = analytic.poiseuille(n, g, nu)
    assert np.abs(u - exact).max() / exact.max() < 0.01
    # with magic 3/16 the half-way wall is exact; only the float32 round-off and the residual transient remain
    assert np.abs(u - exact).max() / exact.max() < 1e-3


def test_poiseuille_bgk_wall_slip_is_tau_dependent(device):
    """BGK at tau = 2 puts the wall off half-way: the error is visible (this is why TRT is the default)."""
    n, tau, g = 16, 2.0, 1e-6
    scene = scene_from_dict({"domain": {"shape": [2, 2, n], "walls": "z"},
                             "fluid": {"tau": tau, "collision": "bgk", "body_force": [g, 0, 0]}})
    sim = Simulation(scene, device)
    nu = (tau - 0.5) / 3
    sim.advance(int(14 * n * n / (np.pi ** 2 * nu)))
    u = sim.fields()[1][..., 0].mean(axis=(0, 1))
    exact = analytic.poiseuille(n, g, nu)
    assert np.abs(u - exact).max() / exact.max() > 0.01


def test_mass_conserved_and_momentum_grows_with_force(device):
    """Periodic box, body force: mass to 1e-6 over 1000 steps; momentum grows by F V per step exactly."""
    shape, force = (12, 10, 8), np.array([2e-6, -1e-6, 5e-7])
    scene = scene_from_dict({"domain": {"shape": list(shape)}, "fluid": {"tau": 0.7, "body_force": list(force)},
                             "initial": {"kind": "taylor_green", "amplitude": 0.02}})
    sim = Simulation(scene, device)
    d0 = sim.diagnostics()
    sim.advance(1000)
    d1 = sim.diagnostics()
    assert abs(d1.mass / d0.mass - 1) < 1e-6
    volume = np.prod(shape)
    gained = np.array(d1.momentum) - np.array(d0.momentum)
    assert np.allclose(gained, 1000 * force * volume, rtol=1e-4)


def test_mass_conserved_with_moving_walls(device):
    """Half-way bounce-back with tangential moving walls conserves mass to 1e-6 over 1000 steps."""
    scene = scene_from_dict({"domain": {"shape": [8, 8, 16], "walls": "z"}, "fluid": {"tau": 0.8},
                             "shear": {"rate": 1e-3}})
    sim = Simulation(scene, device)
    d0 = sim.diagnostics()
    sim.advance(1000)
    assert abs(sim.diagnostics().mass / d0.mass - 1) < 1e-6
