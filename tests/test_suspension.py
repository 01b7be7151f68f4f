"""A suspension's readings in a run: suspension.csv beside the other series, and the two ways its viscosity is read
agree (the walls' shear stress and the spheres' stresslets)."""

import json

import numpy as np
import pytest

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
    summary = json.loads((out / "run.json").read_text())["summary"]["suspension"]
    assert summary["from_step"] == 100 and summary["samples"] == 2
    assert summary["relative_viscosity"]["mean"] == pytest.approx(rows["relative_viscosity"][1:].mean())


def test_the_radial_distribution_is_one_for_an_ideal_gas_and_empty_inside_contact():
    """g(r) of uniform random points is 1 within its counting noise; of spheres placed without overlap (a = 3, gap 0.5,
    phi = 0.2) it is 0 below 2 a + gap and rises above 1 just past it (the first shell of neighbours)."""
    from warpfibre.core.rheology import radial_distribution
    from warpfibre.setup.derive import derive
    from warpfibre.setup.scene import scene_from_dict

    rng = np.random.default_rng(2)
    r, g = radial_distribution(rng.uniform(0, 40, (3000, 3)), (40.0, 40.0, 40.0), bin_width=1.0)
    assert np.all(np.abs(g[3:] - 1) < 0.06) and abs(g[5:].mean() - 1) < 0.01
    d = derive(scene_from_dict({"domain": {"shape": [48, 48, 48]}, "spheres": {
        "radius": 3.0, "arrangement": "random", "volume_fraction": 0.2, "gap": 0.5}, "contacts": {}}))
    r, g = radial_distribution(d.sphere_centres, (48.0, 48.0, 48.0), bin_width=0.25)
    assert np.all(g[r < 6.5 - 0.125] == 0.0)
    assert g[(r > 6.5) & (r < 7.5)].max() > 1.2


def test_the_series_summary_takes_the_second_half_and_a_batch_mean_error():
    """Rows of a known series: the mean of the second half, and the standard error of ten batch means (white noise:
    near sigma / sqrt(n)); a column that holds a NaN is left out."""
    from warpfibre.apps.runner import series_summary

    rng = np.random.default_rng(1)
    noise = rng.normal(0.0, 0.1, 2000)
    rows = [{"step": k, "eta": 1.5 + noise[k], "gap": float("nan") if k == 1500 else 1.0} for k in range(2000)]
    s = series_summary(rows)
    assert s["from_step"] == 1000 and s["samples"] == 1000 and "gap" not in s
    assert s["eta"]["mean"] == pytest.approx(1.5 + noise[1000:].mean(), abs=1e-12)
    assert 0.5 * 0.1 / np.sqrt(1000) < s["eta"]["error"] < 2.0 * 0.1 / np.sqrt(1000)
