"""The validate command's plumbing: the doublet fit, the table, the exit status on a miss."""

import json

import numpy as np
import pytest

from warpfibre.apps import validate, validate_spheres
from warpfibre.apps.cli import main
from warpfibre.setup import analytic


def test_doublet_fit_recovers_c():
    theta = np.linspace(np.radians(95), np.radians(265), 40)
    rate = 3e-4
    omega = 0.5 * rate * (1 + 0.724 * np.cos(2 * theta))
    assert validate_spheres.fit_doublet_coefficient(theta, omega, rate) == pytest.approx(0.724, abs=1e-12)


def test_a_deficit_of_the_mean_rate_goes_into_c_unless_the_mean_is_fitted():
    """An orbit at 0.99 of Jeffery's mean rate: the fit with the mean held at rate/2 takes C down by about the deficit
    over the cos 2 theta weight; the fit of both returns C and the mean exactly, and its orbit takes the orbit's time
    (the period check of the doublet rows)."""
    theta = np.linspace(np.radians(95), np.radians(265), 60)
    rate, c, mean = 3e-4, 0.724, 0.99
    omega = mean * 0.5 * rate * (1 + c * np.cos(2 * theta))
    held = validate_spheres.fit_doublet_coefficient(theta, omega, rate)
    assert abs(held / c - 1) > 0.005
    fitted_c, fitted_mean = validate_spheres.fit_doublet_with_mean(theta, omega, rate)
    assert fitted_c == pytest.approx(c, abs=1e-12) and fitted_mean == pytest.approx(mean, abs=1e-12)
    flip = validate_spheres.jeffery_time(0.0, np.pi, rate, c)
    assert flip == pytest.approx(2 * np.pi / (rate * np.sqrt(1 - c ** 2)), rel=1e-6)
    slower = validate_spheres.jeffery_time(0.0, np.pi, rate, c, mean)
    assert slower == pytest.approx(flip / mean, rel=1e-9)


@pytest.mark.parametrize("a, box", [(5.0, 40), (6.0, 24), (6.0, 32), (14.0, 32), (15.9, 32)])
def test_the_drag_radius_inverts_the_sangani_acrivos_law_in_dilute_and_dense_boxes(a, box):
    """Bisection on the bracket (0, L/2]: the radius comes back to 1e-12 from L = 8a down to touching spheres (L = 4a
    made the fixed-point iteration overflow; 5.33a sent it to 1.176 where 1.037 is right)."""
    nu, u = 0.1, 1e-3
    force = 6 * np.pi * nu * a * u * analytic.sangani_acrivos_drag_factor(4 / 3 * np.pi * a ** 3 / box ** 3)
    assert analytic.drag_hydrodynamic_radius(force, u, nu, box) == pytest.approx(a, rel=1e-12)
    assert analytic.drag_hydrodynamic_radius(-force, -u, nu, box) == pytest.approx(a, rel=1e-12)


def test_the_sangani_acrivos_series_starts_as_hasimoto_and_refuses_impossible_fractions():
    """The series agrees with Hasimoto's three terms to its next term, 3.98 phi^(8/3) (4e-6 at phi = 0.001), and
    departs from it as they diverge (Hasimoto is 0.7 % high at phi = 0.065, singular near 0.29)."""
    for phi in (1e-4, 1e-3):
        sa, h = analytic.sangani_acrivos_drag_factor(phi), analytic.hasimoto_drag_factor(phi)
        assert sa == pytest.approx(h, rel=5 * phi ** (8 / 3))
    assert analytic.hasimoto_drag_factor(0.065) / analytic.sangani_acrivos_drag_factor(0.065) == pytest.approx(
        1.0068, abs=5e-4)
    assert 14.0 < analytic.sangani_acrivos_drag_factor(0.34) < 14.2
    with pytest.raises(ValueError, match="outside"):
        analytic.sangani_acrivos_drag_factor(0.6)
    with pytest.raises(ValueError, match="touching spheres"):
        analytic.drag_hydrodynamic_radius(10.0, 1e-3, 0.1, 32)


def _case(value, tolerance):
    def run(device):
        return validate.CaseResult("fake", 3.0, value, 1.0, value - 1.0, tolerance, 10, 100, 0.01, device)

    return run


@pytest.mark.parametrize("value, code", [(1.005, 0), (1.05, 1)])
def test_validate_exits_non_zero_on_a_miss(monkeypatch, tmp_path, capsys, value, code):
    monkeypatch.setitem(validate.SUITES, "sphere", lambda device, quick: [(_case(value, 0.01), {})])
    assert main(["validate", "sphere", "--quick", "--device", "cpu", "--out", str(tmp_path)]) == code
    table = json.loads((tmp_path / "validate-sphere-quick.json").read_text())
    assert table["cases"][0]["value"] == value and table["cases"][0]["passed"] == (code == 0)
    assert ("NO" in capsys.readouterr().out) == (code == 1)


def test_a_refused_case_is_a_failed_row_and_the_rest_still_run(monkeypatch, tmp_path, capsys):
    """A case whose scene is refused (here: a volume fraction random placement cannot reach) becomes a row that
    failed, naming the error; the next case runs; the exit status says a case missed."""
    from warpfibre.apps.validate_suspension import dense_spheres

    monkeypatch.setitem(validate.SUITES, "sphere", lambda device, quick: [
        (dense_spheres, {"radius": 3.0, "box": 16, "volume_fraction": 0.45}), (_case(1.0, 0.01), {})])
    assert main(["validate", "sphere", "--quick", "--device", "cpu", "--out", str(tmp_path)]) == 1
    cases = json.loads((tmp_path / "validate-sphere-quick.json").read_text())["cases"]
    assert [c["passed"] for c in cases] == [False, True]
    assert "did not run" in cases[0]["note"] and "spheres.volume_fraction = 0.45" in cases[0]["note"]


@pytest.mark.parametrize("wobble", [0.0, 2.0])
def test_the_jeffery_row_follows_the_exact_orbit_and_sees_a_departure(monkeypatch, wobble):
    """Jeffery's orbit, tan theta = r_e tan psi with psi growing at m (rate/2)(1 - C) r_e, sampled over a period:
    the row's orbit from the fitted C and mean, integrated from the first sample, stays within 0.01 degrees of it; an
    added wobble of 2 degrees shows as a 2-degree deviation."""
    from warpfibre.apps import validate_suspension

    rate, c, mean = 2e-3, 0.8, 0.99
    r = np.sqrt((1 + c) / (1 - c))
    psi0 = np.arctan2(np.tan(np.radians(95.0)) / r, 1.0) + np.pi
    steps = np.linspace(0.0, 2 * np.pi / (mean * 0.5 * rate * (1 - c) * r), 120)
    psi = psi0 + mean * 0.5 * rate * (1 - c) * r * steps
    theta = np.unwrap(np.arctan2(r * np.sin(psi), np.cos(psi)))
    omega = mean * 0.5 * rate * (1 + c * np.cos(2 * theta))
    theta = theta + np.radians(wobble) * np.sin(2 * np.pi * steps / steps[-1] * 3)
    run = validate_spheres.RigidFibreRun(theta, omega, steps + 100.0, rate, 0.0, (10, 10, 10))
    monkeypatch.setattr(validate_spheres, "rigid_fibre_in_shear", lambda *args, **kw: run)
    row = validate_suspension.jeffery_orbit(3.0, "cpu")
    if wobble:
        assert 1.5 < row.value < 2.5
    else:
        assert row.value < 0.01 and f"r_e = {r:.3f}" in row.note


def test_krieger_dougherty_starts_at_einstein_and_diverges_at_random_close_packing():
    from warpfibre.apps.validate_suspension import krieger_dougherty

    assert krieger_dougherty(0.0) == 1.0
    assert (krieger_dougherty(1e-6) - 1.0) / 1e-6 == pytest.approx(2.5, rel=1e-5)
    assert krieger_dougherty(0.3) == pytest.approx((1 - 0.3 / 0.63) ** -1.575, rel=1e-12)
    assert krieger_dougherty(0.3) == pytest.approx(2.769, abs=1e-3) and krieger_dougherty(0.629) > 1e4
