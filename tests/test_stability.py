"""Issue #9: health checks inside a run, pre-run checks against known limits, and stability-map cases at small size."""

import numpy as np
import pytest

from warpfibre.core.fibres import JOINT_TYPES, quat_from_rotation_vector, quat_multiply
from warpfibre.core.simulation import Simulation, UnstableRunError
from warpfibre.setup.derive import derive
from warpfibre.setup.scene import SceneError, scene_from_dict


def sphere_data(positions, **extra):
    data = {"domain": {"shape": [24, 20, 20]}, "fluid": {"tau": 0.8},
            "spheres": {"radius": 3.0, "positions": positions}}
    data.update(extra)
    return data


# --- health checks ------------------------------------------------------------------------------------------------

def test_density_excursion_stops_the_run_and_names_the_node(device):
    sim = Simulation(scene_from_dict({"domain": {"shape": [8, 8, 8]}}, "t"), device)
    sim.check_health(sim.diagnostics())  # uniform: healthy
    density = np.ones((8, 8, 8), np.float32)
    density[2:5, 3:6, 4:7] = 1.6  # a block: the moments are read after a pull stream, its centre keeps 1.6
    sim.fluid.initialise(np.zeros((8, 8, 8, 3), np.float32), density)
    d = sim.diagnostics()
    assert d.density_max == pytest.approx(1.6, rel=1e-5) and d.density_min == pytest.approx(1.0, rel=1e-5)
    with pytest.raises(UnstableRunError, match=r"density ranges .* at node \[3, 4, 5\].*raise tau"):
        sim.check_health(d)


def test_runaway_sphere_speed_is_caught(device):
    sim = Simulation(scene_from_dict(sphere_data([[11.5, 9.5, 9.5]]), "t"), device)
    sim.check_health(sim.diagnostics())
    sim.spheres.velocity.assign(np.array([[0.5, 0.0, 0.0]]))
    with pytest.raises(UnstableRunError, match="sphere 0 moves its surface at 0.5"):
        sim.check_health(sim.diagnostics())


def test_weld_drift_of_a_stiff_joint_is_caught(device):
    data = {"domain": {"shape": [28, 20, 20]}, "spheres": {"radius": 3.0},
            "fibres": {"count": 1, "spheres": 2, "joints": "stiff", "positions": [[13.5, 9.5, 9.5]]}}
    sim = Simulation(scene_from_dict(data, "t"), device)
    sim.check_health(sim.diagnostics())
    q = sim.spheres.state()["orientation"]
    # a turn about the fibre axis keeps the joint closed but breaks the weld
    q[1] = quat_multiply(quat_from_rotation_vector(np.array([np.radians(3.0), 0.0, 0.0])), q[1])
    sim.spheres.orientation.assign(q)
    with pytest.raises(UnstableRunError, match="stiff joint 0 of fibre 0 has turned by 3 degrees"):
        sim.check_health(sim.diagnostics())


@pytest.mark.parametrize("contacts, advice", [(None, r"add a \[contacts\] section"),
                                              ({}, "raise contacts.max_approach_speed")])
def test_sphere_overlap_is_caught(device, contacts, advice):
    data = sphere_data([[8.0, 9.5, 9.5], [15.0, 9.5, 9.5]])
    if contacts is not None:
        data["contacts"] = contacts
    sim = Simulation(scene_from_dict(data, "t"), device)
    sim.check_health(sim.diagnostics())
    x = sim.spheres.state()["position"]
    x[1, 0] = x[0, 0] + 5.5  # 0.5 into sphere 0
    sim.spheres.position.assign(x)
    with pytest.raises(UnstableRunError, match=f"sphere 0 and sphere 1 overlap by 0.5 .*{advice}"):
        sim.check_health(sim.diagnostics())


def test_smallest_gap_uses_the_minimum_image_but_not_across_walls():
    from warpfibre.setup.layout import smallest_gaps

    x = np.array([[0.5, 5.0, 5.0], [19.0, 5.0, 5.0], [10.0, 5.0, 5.0]])
    pair, gap = smallest_gaps(x, 0.5, np.array([20.0, 10.0, 10.0]))
    assert pair == (0, 1) and gap == pytest.approx(0.5)
    pair, gap = smallest_gaps(x, 0.5, np.array([20.0, 10.0, 10.0]), walls=0b001)
    assert pair == (1, 2) and gap == pytest.approx(8.0)


def test_unstable_run_message_names_the_scene(tmp_path, capsys):
    from warpfibre.apps.cli import main

    code = main(["run", "--out", str(tmp_path), "--quiet", *_scene_file(tmp_path)])
    assert code == 3
    summary = __import__("json").loads((tmp_path / "run.json").read_text())["summary"]
    assert summary["message"].startswith("runaway (") and "largest lattice speed" in summary["message"]


def _scene_file(tmp_path):
    path = tmp_path / "runaway.toml"
    path.write_text('[scene]\nname = "runaway"\n[domain]\nshape = [8, 8, 8]\n[fluid]\ntau = 0.8\n'
                    'body_force = [1e-3, 0, 0]\n[run]\nsteps = 400\ndiagnostics_every = 20\n[output]\nrender = false\n')
    return [str(path)]


# --- pre-run checks -----------------------------------------------------------------------------------------------

def doublet_data(**fibres):
    return {"domain": {"shape": [28, 28, 28]}, "spheres": {"radius": 3.0},
            "fibres": {"count": 1, "spheres": 2, "joints": "bending", "positions": [[13.5, 13.5, 13.5]], **fibres}}


def test_bending_past_the_coupling_limit_is_refused_when_bent_and_welded_when_straight(device):
    with pytest.raises(SceneError, match=r"fibres.bending_stiffness = 1000.0 is refused: .*bending mode .* coupling"):
        derive(scene_from_dict(doublet_data(bending_stiffness=1000.0, bend_angle=20.0), "t"))
    derived = derive(scene_from_dict(doublet_data(bending_stiffness=1000.0), "t"))
    assert derived.fibres[0].joints == "stiff" and derived.fibres[0].bending_stiffness == 0.0
    assert derived.fibres[0].bending_rate > 0.9 and any("welded" in w for w in derived.warnings)
    sim = Simulation(scene_from_dict(doublet_data(bending_stiffness=1000.0), "t"), device)
    assert list(sim.fibres.joint_type) == [JOINT_TYPES.index("stiff")]
    below = derive(scene_from_dict(doublet_data(bending_stiffness=200.0, bend_angle=20.0), "t"))
    assert below.fibres[0].joints == "bending" and any("close to the coupling limit" in w for w in below.warnings)
    assert not any("coupling" in w for w in derive(scene_from_dict(doublet_data(bending_stiffness=50.0), "t")).warnings)


def test_random_field_too_close_to_half_is_refused():
    data = {"fluid": {"tau": 0.502}, "initial": {"kind": "random", "rms": 0.02}}
    with pytest.raises(SceneError, match="fluid.tau = 0.0006.* is refused: gives tau = 0.50200, closer to 1/2"):
        derive(scene_from_dict(data, "t"))
    derive(scene_from_dict({"fluid": {"tau": 0.51}, "initial": {"kind": "random", "rms": 0.02}}, "t"))


def test_known_limits_are_warned():
    close = derive(scene_from_dict(sphere_data([[8.0, 9.5, 9.5], [15.0, 9.5, 9.5]]), "t"))  # gap 1: in the support
    assert any("stencils overlap" in w for w in close.warnings)
    far = derive(scene_from_dict(sphere_data([[5.0, 9.5, 9.5], [15.0, 9.5, 9.5]]), "t"))
    assert not any("stencils overlap" in w for w in far.warnings)
    long = derive(scene_from_dict({"domain": {"shape": [32, 32, 32]}, "spheres": {"radius": 3.0},
                                   "fibres": {"count": 1, "spheres": 3, "positions": [[15.5, 15.5, 15.5]]}}, "t"))
    assert any("periodic images" in w for w in long.warnings)  # span 20.4 > 16
    data = sphere_data([[11.5, 9.5, 9.5]])
    data["spheres"].update(density_ratio=1.1, internal_fluid="rigid")
    rigid = derive(scene_from_dict(data, "t"))
    assert any("unstable below about 1.2" in w for w in rigid.warnings)


# --- stability-map cases at small size ----------------------------------------------------------------------------

def test_stability_cases_report_stable_and_caught_outcomes(device):
    from warpfibre.apps.validate_stability import decaying_turbulence, runaway_flow, shear_wave

    stable = shear_wave(0.05, device, n=16, steps=200)
    assert stable.outcome == "finished" and stable.passed and abs(stable.error) < 0.01
    refused = shear_wave(0.2, device, n=16)
    assert refused.outcome == "refused" and refused.passed and "Mach" in refused.message
    stopped = runaway_flow(device)
    assert stopped.outcome == "stopped" and stopped.passed and stopped.steps < 400
    caught = decaying_turbulence(0.5005, "trt", device, box=8)
    assert caught.outcome == "refused" and caught.passed
    # a stable expectation that is stopped, or a caught one that finishes, fails its case
    stopped.expected = "stable"
    stable.expected, stable.keywords = "caught", ("Mach",)
    assert not stopped.passed and not stable.passed
