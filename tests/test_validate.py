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


def test_hasimoto_radius_inverts_the_drag_law():
    a, box, nu, u = 5.0, 40, 0.1, 1e-3
    force = 6 * np.pi * nu * a * u * analytic.hasimoto_drag_factor(4 / 3 * np.pi * a ** 3 / box ** 3)
    assert analytic.drag_hydrodynamic_radius(force, u, nu, box) == pytest.approx(a, rel=1e-10)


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
