"""Walls on several axes: a square duct against its series, the lid-driven cavity against Ghia, Ghia & Shin, mass
in a closed box, and the checks that know every wall."""

import numpy as np
import pytest

from warpfibre.apps.cli import main
from warpfibre.apps.validate_walls import faxen_midplane_factor, lid_driven_cavity, square_duct, translating_sphere_drag
from warpfibre.core.simulation import Simulation
from warpfibre.setup.analytic import duct_poiseuille, poiseuille
from warpfibre.setup.derive import derive
from warpfibre.setup.scene import scene_from_dict


def test_the_duct_series_tends_to_the_channel_and_is_symmetric():
    """A duct much wider than high is the channel between its close walls; a square duct is symmetric and peaks at
    0.2947 g b^2 / nu on its axis (White, Table 3-2: 0.2947 for b = c)."""
    wide = duct_poiseuille(16, 801, 1e-5, 0.1)[:, 400]
    assert np.abs(wide - poiseuille(16, 1e-5, 0.1)).max() < 1e-7 * wide.max()
    square = duct_poiseuille(21, 21, 1e-5, 0.1)
    # transposing swaps the roles of the series' two coordinates: equal to the truncation (terms fall as i^-3)
    assert np.abs(square - square.T).max() < 1e-7 * square.max()
    assert np.abs(square - square[::-1]).max() < 1e-12 * square.max()
    centre = duct_poiseuille(201, 201, 1e-5, 0.1)[100, 100]
    assert centre * 0.1 / (1e-5 * 100.5 ** 2) == pytest.approx(0.2947, abs=2e-4)


def test_square_duct_flow_matches_the_series(device):
    """16^2 nodes: the largest deviation over the cross-section is 9e-4 of the peak (the corners' second-order
    error; 4e-4 at 24^2)."""
    r = square_duct(16, device)
    assert r.error < 2e-3 and r.value == pytest.approx(r.reference, rel=2e-3)


def test_lid_driven_cavity_at_re_100_matches_ghia(device):
    """48^2 nodes, Re = 100: both centre lines within 1.5 % of the lid speed of Ghia's 15 interior points (0.5 %
    measured)."""
    rows = lid_driven_cavity(100, 48, device, tolerance=0.015)
    assert [r.passed for r in rows] == [True, True], [r.note for r in rows]
    assert "NOT steady" not in rows[0].note


def test_a_closed_box_with_a_moving_lid_keeps_its_mass(device):
    """Bounce-back on every face exchanges no mass: a closed box (walls xyz) stirred by a lid and two moving side
    faces holds its mass to float32 round-off over 500 steps."""
    data = {"domain": {"shape": [10, 12, 14], "walls": "xyz"}, "fluid": {"tau": 0.6},
            "walls": {"z_upper": [0.05, 0.02, 0.0], "x_lower": [0.0, 0.03, -0.02], "y_upper": [0.01, 0.0, 0.04]}}
    sim = Simulation(scene_from_dict(data), device)
    before = sim.fluid.totals()["mass"][0]
    sim.advance(500)
    totals = sim.fluid.totals()
    assert abs(totals["mass"][0] - before) < 1e-6 * before
    assert totals["kinetic_energy"][0] > 0.0  # the faces did stir it


def test_a_closed_box_with_gravity_warns_that_the_pressure_balances_it():
    d = derive(scene_from_dict({"domain": {"shape": [8, 8, 8], "walls": "xyz"},
                                "fluid": {"body_force": [0.0, 0.0, -1e-6]}}))
    assert any("closed box" in w and "pressure gradient balances it" in w for w in d.warnings)


def test_validate_walls_quick_writes_its_table(tmp_path, capsys):
    assert main(["validate", "walls", "--quick", "--device", "cpu", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "square duct 16^2" in out and "cavity Re 100 48^2" in out


def test_a_sphere_between_two_walls_drags_as_faxen_says(device):
    """a = 3 translating midway between walls 12 apart (a / l = 0.5), in a box 48 wide: K = F / (6 pi mu a U) is
    1.760, 1.8 % below Faxen's 1.792 (the periodic box's mean flow, 5.9 % of U, lowers it; validate walls
    extrapolates it away: +2.4 %). Without the walls' effect K would be near 1."""
    assert faxen_midplane_factor(0.0) == 1.0 and faxen_midplane_factor(1 / 3) == pytest.approx(1.4647, abs=1e-4)
    k, mean, _ = translating_sphere_drag(3.0, 12, 48, device, 1.0, 2592)
    assert k == pytest.approx(faxen_midplane_factor(0.5), rel=0.04)
    assert 0.03 < mean < 0.09


def test_the_walls_give_the_fluid_its_own_viscosity_and_a_sphere_batchelors_stresslet(device):
    """Suspension rheology's two readings: the relative viscosity of the fluid alone, from the walls' shear stress,
    is 1 (4.5e-6 off after the start-up); a torque-free sphere (a = 3) on the mid-plane of shear has the stresslet
    S_xz = (10/3) pi mu a^3 rate of Batchelor (1970) within 3 % (0.992 measured), its trace zero."""
    from warpfibre.apps.validate_suspension import couette_viscosity, sphere_stresslet

    assert abs(couette_viscosity(24, device).error) < 1e-4
    r = sphere_stresslet(3.0, 24, 32, device, steps=2100)
    assert r.passed and abs(r.error) < 0.03, r.note


def test_the_wall_populations_are_the_buffers_planes_next_to_each_wall(device):
    """Fluid.wall_populations (what suspension.csv reads the walls' momentum exchange from, two planes copied instead
    of the populations): for walls on x, y or z and either scene of a batch of two unlike scenes, the layers 0 and
    n-1 of that scene's current populations."""
    for walls, axis in (("x", 0), ("y", 1), ("z", 2)):
        scenes = [scene_from_dict({"domain": {"shape": [6, 5, 7], "walls": walls}, "fluid": {
            "tau": 0.8, "body_force": [1e-5 * (b + 1), 2e-5, 3e-5 * (2 - b)]}}) for b in range(2)]
        sim = Simulation(scenes, device)
        sim.advance(5)
        full = sim.fluid.populations.numpy()
        for b in range(2):
            mine = full[:, b * 6:(b + 1) * 6]
            n = mine.shape[axis + 1]
            expected = np.take(mine, [0, n - 1], axis=axis + 1)
            assert np.array_equal(sim.fluid.wall_populations(b, axis), expected), (walls, b)
        assert not np.array_equal(sim.fields(0)[1], sim.fields(1)[1])
