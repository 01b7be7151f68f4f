"""Fibres coupled to the fluid: momentum bookkeeping, host/device solver agreement, gravity, bad geometry."""

import numpy as np
import pytest

from conftest import roundoff
from warpfibre.core.execution import Execution
from warpfibre.core.fibres import joint_gaps
from warpfibre.core.simulation import Simulation
from warpfibre.setup.derive import derive
from warpfibre.setup.scene import SceneError, scene_from_dict


def fibre_scene(joints="bending", **extra):
    data = {"domain": {"shape": [36, 24, 24]}, "fluid": {"tau": 0.8},
            "spheres": {"radius": 3.0, "velocity": [0.004, 0.001, 0.0], "angular_velocity": [0.0, 0.0, 5e-4]},
            "fibres": {"count": 1, "spheres": 3, "joints": joints, "bending_stiffness": 200.0,
                       "positions": [[17.5, 11.5, 11.5]], "directions": [[1.0, 0.2, 0.1]]}}
    for section, values in extra.items():
        data.setdefault(section, {}).update(values)
    return scene_from_dict(data)


@pytest.mark.parametrize("solver", ["host", "device"])
def test_fluid_plus_fibre_momentum_is_conserved(device, solver):
    """A moving, spinning bending fibre in a periodic box (21 sub-steps): fluid + particle momentum conserved to
    float32 round-off, joints closed."""
    sim = Simulation(fibre_scene(), Execution(device, joint_solve=solver))

    def total():
        return np.array(sim.diagnostics().momentum) + sim.spheres.momentum()

    p0 = total()
    sim.advance(150)
    state = sim.spheres.state()
    assert np.linalg.norm(total() - p0) < 2e-5 * np.linalg.norm(p0)
    assert np.abs(joint_gaps(sim.fibres, state["position"], state["orientation"])).max() < 1e-9


def test_host_and_device_fibre_solvers_agree_in_fluid(device):
    """The same coupled run with the NumPy and the Warp joint solve: positions agree to 1e-6 after 100 steps
    (float32 fluid feedback amplifies round-off; without fluid they agree to 1e-10, tests/test_fibre_device.py)."""
    states = []
    for solver in ("host", "device"):
        sim = Simulation(fibre_scene(), Execution(device, joint_solve=solver))
        sim.advance(100)
        states.append(sim.spheres.state())
    assert np.abs(states[0]["position"] - states[1]["position"]).max() < 1e-6
    assert np.abs(states[0]["velocity"] - states[1]["velocity"]).max() < 1e-8


def test_contacts_in_fluid_agree_between_the_device_block_and_the_host(device):
    """Contacts in fluid: two soft bending fibres 0.5 apart (lubricated; quiet steps of 4 sub-steps, engaged 15). The
    one-block kernel (the loads from the IB sums, the contact phases and the record inside its launch) gives the host
    reference's run to 1e-9 (1e-6 on a GPU, the float32 feedback of the host/device test above)."""
    fibres = {"bending_stiffness": 5.0, "count": 2, "positions": [[17.5, 8.5, 11.5], [17.5, 15.0, 11.5]],
              "directions": [[1.0, 0.0, 0.0]]}
    states = {}
    for solver in ("host", "device"):
        sim = Simulation(fibre_scene(fibres=fibres, contacts={}), Execution(device, joint_solve=solver))
        assert (sim.derived.quiet_substeps, sim.derived.substeps) == (4, 15)
        sim.advance(30)
        states[solver] = sim.spheres.state()
        if solver == "device":
            assert np.abs(sim.spheres.particles.contacts.contact_force.numpy()).max() > 1e-5  # lubrication acts
    assert np.abs(states["device"]["position"] - states["host"]["position"]).max() < roundoff(device, 1e-9, 1e-6)
    assert np.abs(states["device"]["velocity"] - states["host"]["velocity"]).max() < roundoff(device, 1e-10, 1e-8)


def test_fibre_gravity_gets_the_counter_force():
    d = derive(fibre_scene(spheres={"gravity": [0.0, 0.0, -1e-6], "velocity": [0, 0, 0],
                                            "angular_velocity": [0, 0, 0]}))
    weight = 3 * (3.0 - 1.0) * 4 / 3 * np.pi * 27 * 1e-6
    assert d.fluid.body_force[2] == pytest.approx(weight / (36 * 24 * 24))


@pytest.mark.parametrize("fibres, key, text", [
    ({"bend_angle": 20.0, "bend_axis": [1.0, 0.2, 0.1]}, "fibres.bend_axis", "not parallel"),
    ({"positions": [[17.5, 11.5, 11.5], [5.0, 5.0, 5.0]]}, "fibres.positions", "must list fibres.count"),
    ({"joints": "bending", "bending_stiffness": None}, "fibres.joints", "needs fibres.bending_stiffness"),
    ({"stiffness_star": 1.0}, "fibres.stiffness_star", "give only one"),
    ({"substeps": 1, "bending_stiffness": 1e6}, "fibres.substeps", "unstable"),
])
def test_bad_fibre_input_is_refused(fibres, key, text):
    data = {"domain": {"shape": [36, 24, 24]}, "spheres": {"radius": 3.0},
            "fibres": {"count": 1, "spheres": 3, "joints": "bending", "bending_stiffness": 200.0,
                       "positions": [[17.5, 11.5, 11.5]], "directions": [[1.0, 0.2, 0.1]]}}
    data["fibres"].update({k: v for k, v in fibres.items() if v is not None})
    for k, v in fibres.items():
        if v is None:
            del data["fibres"][k]
    with pytest.raises(SceneError) as error:
        derive(scene_from_dict(data, "f.toml"))
    assert str(error.value).startswith(f"f.toml: {key} = ") and text in str(error.value)


def test_fixed_spheres_with_fibres_are_refused():
    with pytest.raises(SceneError, match="must be 'free' in a scene with fibres"):
        derive(fibre_scene(spheres={"translation": "fixed"}))


def test_fibres_of_different_kinds_in_one_scene(device, tmp_path):
    """[[fibres]] tables: a stiff doublet and a bending three-sphere fibre side by side, each with its own joints,
    stiffness and psi_max; overrides reach every table; errors name the table."""
    from warpfibre.setup.scene import load_scene

    path = tmp_path / "two.toml"
    path.write_text("""
[domain]
shape = [48, 24, 24]
[fluid]
tau = 0.8
[spheres]
radius = 3.0
velocity = [0.003, 0.0, 0.0]
[[fibres]]
count = 1
spheres = 2
joints = "stiff"
positions = [[12.0, 11.5, 11.5]]
[[fibres]]
count = 1
spheres = 3
joints = "bending"
bending_stiffness = 150.0
rod_ratio = 1.5
positions = [[34.0, 11.5, 11.5]]
""")
    scene = load_scene(path)
    assert [f.joints for f in scene.fibres] == ["stiff", "bending"]
    sim = Simulation(scene, device)
    assert list(sim.fibres.length) == [2, 3] and list(sim.fibres.joint_type) == [2, 1]
    assert sim.fibres.rod_length == pytest.approx([3.6, 4.5])
    sim.advance(20)
    state = sim.spheres.state()
    assert np.abs(joint_gaps(sim.fibres, state["position"], state["orientation"])).max() < 1e-9
    assert [p.psi_max for p in sim.derived.fibres] == pytest.approx([2 * np.arccos(1 / 1.2), 2 * np.arccos(1 / 1.5)])
    assert [f.substeps for f in load_scene(path, ["fibres.substeps=7"]).fibres] == [7, 7]
    with pytest.raises(SceneError, match=r"fibres\[0\]\.count = 0 is refused"):
        load_scene(path, ["fibres.count=0"])
