"""A suspension's readings in a run: suspension.csv beside the other series, and the two ways its viscosity is read
agree (the walls' shear stress and the spheres' stresslets)."""

import numpy as np

from conftest import ROOT
from warpfibre.apps.cli import main
from warpfibre.apps.validate_suspension import viscosity_two_ways


def test_a_sphere_in_shear_raises_the_wall_stress_by_its_stresslet(device):
    """Steady shear with one torque-free sphere (a = 3, 24 x 24 x 32): eta_r - 1 read from the walls (0.015238)
    equals the stresslet's share S_xz / (V mu rate) (0.015217) within 1 % (0.14 % measured): the momentum balance
    the suspension's viscosity rests on."""
    r = viscosity_two_ways(3.0, 24, 32, device, steps=2400)
    assert r.passed, r.note
    assert 0.01 < r.value < 0.02


def test_a_fibre_run_writes_its_suspension_series(tmp_path, device):
    """The quickstart (a fibre in shear with contacts) for 200 steps: suspension.csv holds a row per diagnostics step
    with the relative viscosity (1 at the start from the Couette profile, above 1 once the fibre loads the fluid),
    the particle stress, the orientation tensor (trace 1, the start's axis (0.6, 0, 0.8) at step 0), the bend, the
    joint forces and the lubricated pairs."""
    out = tmp_path / "run"
    assert main(["run", str(ROOT / "scenarios/quickstart.toml"), "--device", device, "--out", str(out), "--quiet",
                 "--steps", "200", "--set", "output.render=false", "--set", "run.diagnostics_every=100"]) == 0
    rows = np.genfromtxt(out / "suspension.csv", delimiter=",", names=True)
    assert list(rows["step"]) == [0, 100, 200]
    trace = rows["orientation_xx"] + rows["orientation_yy"] + rows["orientation_zz"]
    assert np.allclose(trace, 1.0, atol=1e-12)
    assert rows["orientation_xx"][0] == np.float64(0.36) and abs(rows["orientation_xz"][0] - 0.48) < 1e-9
    assert abs(rows["relative_viscosity"][0] - 1.0) < 1e-3 and rows["relative_viscosity"][-1] > 1.0
    assert np.all(rows["joint_force_max"] >= rows["joint_force_mean"]) and np.all(rows["lubricated_pairs"] >= 0)
