"""Fibres coupled to the fluid: momentum bookkeeping, host/device solver agreement, gravity, bad geometry."""

import numpy as np
import pytest

from conftest import roundoff
from warpfibre.derive import derive
from warpfibre.fibres import joint_gaps
from warpfibre.scene import SceneError, scene_from_dict
from warpfibre.simulation import Simulation


def fibre_scene(solver, joints="bending", **extra):
    data = {"domain": {"shape": [36, 24, 24]}, "fluid": {"tau": 0.8},
            "spheres": {"radius": 3.0, "velocity": [0.004, 0.001, 0.0], "angular_velocity": [0.0, 0.0, 5e-4]},
            "fibres": {"count": 1, "spheres": 3, "joints": joints, "bending_stiffness": 200.0,
                       "positions": [[17.5, 11.5, 11.5]], "directions": [[1.0, 0.2, 0.1]], "solver": solver}}
    for section, values in extra.items():
        data.setdefault(section, {}).update(values)
    return scene_from_dict(data)


@pytest.mark.parametrize("project_after", ["substep", "step"])
@pytest.mark.parametrize("solver", ["host", "device"])
def test_fluid_plus_fibre_momentum_is_conserved(device, solver, project_after):
    """A moving, spinning bending fibre in a periodic box (21 sub-steps): fluid + particle momentum conserved to
    float32 round-off, joints closed, with the position projection after every sub-step or only after the last of
    each lattice step (fibres.project_after)."""
    sim = Simulation(fibre_scene(solver, fibres={"project_after": project_after}), device)
    assert sim.spheres.particles.projection == {"substep": 1, "step": 2}[project_after]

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
        sim = Simulation(fibre_scene(solver), device)
        sim.advance(100)
        states.append(sim.spheres.state())
    assert np.abs(states[0]["position"] - states[1]["position"]).max() < 1e-6
    assert np.abs(states[0]["velocity"] - states[1]["velocity"]).max() < 1e-8


def test_block_and_per_fibre_kernels_agree_in_fluid(device):
    """fibres.kernel: the one-block particle kernel (loads and velocity record inside its launch) and the
    thread-per-fibre kernel (their own launches) give the same coupled run to round-off."""
    states = {}
    for kernel in ("block", "per-fibre"):
        sim = Simulation(fibre_scene("device", fibres={"kernel": kernel}), device)
        assert sim.spheres.particles.in_one_block == (kernel == "block")
        sim.advance(40)
        states[kernel] = sim.spheres.state()
    # on a GPU the float32 atomic spreading differs in order between the runs (the host/device test's tolerances)
    assert np.abs(states["block"]["position"] - states["per-fibre"]["position"]).max() < roundoff(device, 1e-9, 1e-6)
    assert np.abs(states["block"]["velocity"] - states["per-fibre"]["velocity"]).max() < roundoff(device, 1e-11, 1e-8)


def test_staged_and_global_memory_block_kernels_give_the_same_coupled_run(device):
    """fibres.kernel = staged (the one-block kernel's sub-steps on copies in its on-chip pool, the loads copied in
    after the IB sums and the velocities out before the record) against block (the same kernel in global memory):
    the same coupled run, bit for bit on the CPU, with contacts (the pool holds their scratch too) and without."""
    for contacts in (False, True):
        extra = {"contacts": {"skin": 0.5}} if contacts else {}
        compare_block_kernels(device, contacts, **extra)


def compare_block_kernels(device, with_contacts, **extra):
    """fibre_scene's run with fibres.kernel = staged and = block: the same end state (see the test above)."""
    states = {}
    for kernel in ("staged", "block"):
        sim = Simulation(fibre_scene("device", fibres={"kernel": kernel}, **extra), device)
        assert sim.spheres.particles.device_fibres.stages(with_contacts) == (kernel == "staged")
        assert (sim.spheres.particles.contacts is not None) == with_contacts
        sim.advance(20)
        states[kernel] = {key: value.copy() for key, value in sim.spheres.state().items()}
    for key, value in states["block"].items():
        scale = max(float(np.abs(value).max()), 1.0)
        assert np.abs(states["staged"][key] - value).max() <= roundoff(device, 0.0, 1e-6) * scale, key


def test_held_quiet_contact_forces_in_fluid_agree_between_the_block_and_the_host(device):
    """contacts.quiet_forces = hold in fluid: two soft bending fibres 0.5 apart (lubricated; quiet steps of 4
    sub-steps, engaged 15). The one-block kernel's held variant (the wide launch that makes the loads, plans the
    step and computes the contact force, then the block that only records) gives the host reference's run to 1e-9
    (1e-6 on a GPU, the float32 feedback of the host/device test above), staged or not; the hold moves the spheres
    differently from forces every sub-step, by a little."""
    fibres = {"bending_stiffness": 5.0, "count": 2, "positions": [[17.5, 8.5, 11.5], [17.5, 15.0, 11.5]],
              "directions": [[1.0, 0.0, 0.0]]}
    states = {}
    for solver, kernel, quiet in (("host", "auto", "hold"), ("device", "block", "hold"), ("device", "staged", "hold"),
                                  ("device", "block", "substep")):
        sim = Simulation(fibre_scene(solver, fibres={**fibres, "kernel": kernel}, contacts={"quiet_forces": quiet}),
                         device)
        assert (sim.derived.quiet_substeps, sim.derived.substeps) == (4, 15)
        assert sim.spheres.particles.hold_quiet == (quiet == "hold")
        sim.advance(30)
        states[solver, kernel, quiet] = sim.spheres.state()
        if solver == "device":
            assert np.abs(sim.spheres.particles.contacts.contact_force.numpy()).max() > 1e-5  # lubrication acts
    host = states["host", "auto", "hold"]
    for key in (("device", "block", "hold"), ("device", "staged", "hold")):
        assert np.abs(states[key]["position"] - host["position"]).max() < roundoff(device, 1e-9, 1e-6), key
        assert np.abs(states[key]["velocity"] - host["velocity"]).max() < roundoff(device, 1e-10, 1e-8), key
    difference = np.abs(states["device", "block", "substep"]["position"] - host["position"]).max()
    assert 1e-7 < difference < 1e-4


def test_a_staged_kernel_too_large_for_its_pool_is_refused_before_the_run():
    """fibres.kernel = staged for more spheres than the particle block's pool holds: a SceneError naming the key
    and the bytes, at construction (the default, auto, runs such a set in global memory)."""
    data = {"domain": {"shape": [96, 96, 48]}, "spheres": {"radius": 3.0},
            "fibres": {"count": 16, "spheres": 6, "joints": "flexible", "arrangement": "random",
                       "solver": "device", "kernel": "staged"}, "run": {"seed": 2}}
    with pytest.raises(SceneError, match=r"fibres.kernel = 'staged' is refused: .*pool holds 45056 bytes"):
        Simulation(scene_from_dict(data), "cpu")
    data["fibres"]["kernel"] = "auto"
    assert not Simulation(scene_from_dict(data), "cpu").spheres.particles.device_fibres.stages(False)


def test_fibre_gravity_gets_the_counter_force():
    d = derive(fibre_scene("host", spheres={"gravity": [0.0, 0.0, -1e-6], "velocity": [0, 0, 0],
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
        derive(fibre_scene("host", spheres={"translation": "fixed"}))


def test_fibres_of_different_kinds_in_one_scene(device, tmp_path):
    """[[fibres]] tables: a stiff doublet and a bending three-sphere fibre side by side, each with its own joints,
    stiffness and psi_max; overrides reach every table; errors name the table."""
    from warpfibre.scene import load_scene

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
