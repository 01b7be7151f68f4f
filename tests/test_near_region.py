"""The split step (warpfibre.core.near, kernels.near): the IB work beside the far part of the fluid step gives the same
run as the single stream-collide launch, and the near bricks are the bricks of the sphere boxes."""

import numpy as np
import pytest

from conftest import ROOT, cpu_only, roundoff
from warpfibre.core.execution import Execution
from warpfibre.core.simulation import Simulation
from warpfibre.kernels.blocks import cpu_runs_gpu_blocks
from warpfibre.kernels.near import BRICK_X, BRICK_Y, BRICK_Z
from warpfibre.setup.batch import harmonise_substeps
from warpfibre.setup.scene import load_scene, scene_from_dict


def on(device: str, split: bool, capture: bool | None = None) -> Execution:
    """The execution with the split schedule (warpfibre.core.near) or the serial one, the joint solve on the device (the
    Warp kernel, on the CPU too)."""
    return Execution(device, joint_solve="device", schedule="split" if split else "serial", capture=capture)


def free_spheres():
    """Two heavy free spheres whose boxes wrap around the periodic ends (x for one, y for the other), moving fast
    enough to cross several bricks in the run (a list one step stale would miss nodes with IB force)."""
    return [scene_from_dict({"domain": {"shape": [32, 24, 24]}, "fluid": {"tau": 0.8},
                             "initial": {"kind": "taylor_green", "amplitude": 0.01},
                             "spheres": {"radius": 3.0, "positions": [[1.2, 11.8, 9.6], [18.1, 22.7, 12.2]],
                                         "density_ratio": 10.0, "velocity": [0.06, -0.04, 0.02],
                                         "angular_velocity": [0.0, 0.001, 0.0005]}}, "test")], 80


def fibre_in_shear():
    """The quickstart's fibre, bent, with bending joints and contacts, between moving walls."""
    overrides = ["fibres.joints=bending", "contacts.skin=0.5", "fibres.bend_angle=30", "fibres.stiffness_star=1.0"]
    return [load_scene(ROOT / "scenarios" / "quickstart.toml", overrides)], 20


def fibres_in_turbulence():
    """A batch of two forced-turbulence scenes with a bending doublet each (the forcing sums reduce in both parts)."""
    scenes = []
    for b, stiffness in enumerate((50.0, 400.0)):
        scenes.append(scene_from_dict({
            "domain": {"shape": [24, 24, 24]}, "initial": {"kind": "random", "wavenumber": 2},
            "turbulence": {"rms_velocity": 0.02, "radius_over_eta": 2.0, "reynolds_rms": 6.0, "length": 2.0},
            "spheres": {"radius": 3.0},
            "fibres": {"count": 1, "spheres": 2, "joints": "bending", "bending_stiffness": stiffness,
                       "positions": [[11.5, 11.5, 22.0]], "directions": [[1.0, 0.3, 0.0]]},
            "run": {"seed": b + 1}}, "test"))
    return harmonise_substeps(scenes), 24


CASES = {"free spheres": free_spheres, "fibre in shear": fibre_in_shear, "fibres in turbulence": fibres_in_turbulence}


def final_state(sim: Simulation) -> dict:
    sim.fluid.settle_forces()
    state = {"populations": sim.fluid.populations.numpy(), **sim.spheres.state()}
    state = {key: value.copy() for key, value in state.items()}  # (CPU arrays share the device memory)
    if sim.fluid.linear_forcing:
        state["forcing"] = sim.fluid.forcing_state.numpy().copy()
    return state


@pytest.mark.parametrize("case", list(CASES))
def test_split_step_equals_the_single_launch(device, case):
    """The same scene advanced with and without the split step ends in the same state. Bit for bit on the CPU, where
    the only difference could be a node in the wrong part (a far node that has an IB force, a near node left out);
    with linear forcing the two parts add the forcing sums in another order (float64 round-off). On a GPU the
    float32 atomic adds of the IB land in another order anyway."""
    scenes, steps = CASES[case]()
    runs = {}
    for overlap in (False, True):
        sim = Simulation(scenes, on(device, overlap))
        assert (sim.near is not None) == overlap
        start = sim.spheres.state()["position"].copy()
        sim.advance(steps)
        runs[overlap] = final_state(sim)
        if overlap:
            assert 0 < sim.near.near_nodes_share() < 0.8  # a real split: both parts hold nodes
            assert sim.fluid.steps_done() == steps  # the near launch counts the step
    exact = device == "cpu" and not sim.fluid.linear_forcing
    for key, value in runs[False].items():
        if exact:
            assert np.array_equal(runs[True][key], value), key
        else:
            scale = max(float(np.abs(value).max()), 1e-30)
            # (on a GPU the forced flow is chaotic: float32 round-off grows over the steps to ~1e-6 of the loads;
            # with Warp's CPU blocks the two parts reduce the forcing sums in blocks of other shapes too: 2.1e-6 of
            # the largest torque measured with the calibrated retraction; a node in the wrong part costs ~1e-3)
            cpu = 1e-5 if cpu_runs_gpu_blocks() else 1e-12
            assert np.abs(runs[True][key] - value).max() <= roundoff(device, cpu, 2e-5) * scale, key
    assert np.abs(runs[True]["position"] - start).max() > 0.02  # the spheres moved (their boxes with them)


def test_a_far_launch_of_two_blocks_sums_the_forcing_over_many_grid_stride_passes(device):
    """With the far launch capped at two CUDA blocks, each thread walks the far nodes in many grid-stride passes and
    its block adds its share of the linear-forcing sums in tile reductions pass after pass: the forced batch ends as
    the single launch does (GPU only: the CPU runs the far part without blocks)."""
    if not device.startswith("cuda"):
        pytest.skip("the far launch's block cap exists only on a GPU")
    scenes, steps = fibres_in_turbulence()
    runs = {}
    for overlap in (False, True):
        sim = Simulation(scenes, on(device, overlap))
        if overlap:
            sim.near.far_blocks = 2
        sim.advance(steps)
        runs[overlap] = final_state(sim)
    for key, value in runs[False].items():
        scale = max(float(np.abs(value).max()), 1e-30)
        assert np.abs(runs[True][key] - value).max() <= 2e-5 * scale, key


def test_near_bricks_are_the_bricks_of_the_sphere_boxes(device):
    """The listed bricks are exactly those that meet a sphere box grown by a node (periodic wrap included), each
    listed once, and exactly they carry the list's generation."""
    scenes, _ = free_spheres()
    sim = Simulation(scenes, on(device, True))
    near, sp = sim.near, sim.spheres
    for _ in range(2):  # a second generation over the first one's flags
        near.mark(near.sets[0])
    s = near.sets[0]
    listed = s.bricks.numpy()[:s.count.numpy()[0]]
    assert len(set(listed.tolist())) == len(listed)
    shape = np.array(sim.fluid.shape)
    brick = np.array([BRICK_X, BRICK_Y, BRICK_Z])
    nb = -(-shape // brick)
    expected = set()
    assert (near.half_width, near.width) == (sp.half_width + 1, sp.width + 2)  # the boxes and a node of slack
    for centre in sp.position.numpy():
        origin = np.floor(centre).astype(int) - near.half_width
        axes = [np.unique(((origin[a] + np.arange(near.width)) % shape[a]) // brick[a]) for a in range(3)]
        for bx in axes[0]:
            for by in axes[1]:
                for bz in axes[2]:
                    expected.add(int((bx * nb[1] + by) * nb[2] + bz))
    assert set(listed.tolist()) == expected
    flags = s.flags.numpy()
    assert set(np.flatnonzero(flags == s.generation.numpy()[0]).tolist()) == expected
    assert s.generation.numpy()[0] == 2 and len(expected) <= near.capacity


def test_most_bricks_met_bounds_every_run():
    """near.most_bricks_met bounds the bricks a wrapped run of box nodes meets, for every start (it sizes the list),
    and is reached for some start (a bound one too small would overflow the list)."""
    from warpfibre.core.near import most_bricks_met

    for brick in (BRICK_X, BRICK_Z):
        for width in range(9, 24):
            for nodes in range(width, 44):
                met = [len({((start + i) % nodes) // brick for i in range(width)}) for start in range(nodes)]
                assert max(met) <= most_bricks_met(width, brick, nodes), (brick, width, nodes)
    # the wrapped run the third brick is for: nodes 7 .. 16, 0 of 17 meet bricks 1, 2, 3, 4 (one node) and 0
    assert len({((7 + i) % 17) // 4 for i in range(11)}) == most_bricks_met(11, 4, 17) == 5


@cpu_only
def test_split_step_replayed_from_a_graph_equals_the_eager_run():
    """Captured (Warp's CPU graphs here, CUDA graphs on a GPU): a graph bakes the brick lists its steps read, chosen
    by the buffer phase; replays mixed with eager steps (odd chunks) give the eager single-launch run bit for bit, so
    no step reads a list its predecessor did not make. (On the CPU, so that the comparison is exact.)"""
    scenes, _ = free_spheres()
    eager = Simulation(scenes, on("cpu", False))
    captured = Simulation(scenes, on("cpu", True, capture=True))
    for sim in (eager, captured):
        for chunk in (3, 30, 5, 42):  # eager lead-in steps, replays, eager remainders
            sim.advance(chunk)
    assert captured._graphs
    a, b = final_state(eager), final_state(captured)
    for key, value in a.items():
        assert np.array_equal(b[key], value), key


@cpu_only
def test_the_automatic_schedule_is_serial_on_the_cpu_and_split_forces_the_split():
    """The automatic schedule is serial on the CPU (the split only adds launches there), for free spheres and for a
    fibre scene alike; schedule = split forces the split. (The GPU side, split unless the bricks cover more
    than near.AUTO_MAX_SHARE of the nodes or the joint solve is on the host, is Simulation.__init__'s rule and is not
    testable here.)"""
    scenes, _ = free_spheres()
    assert Simulation(scenes, "cpu").near is None
    assert Simulation(scenes, on("cpu", True)).near is not None
    fibre, _ = fibre_in_shear()
    assert Simulation(fibre, "cpu").near is None and Simulation(fibre, on("cpu", True)).near is not None


@cpu_only
def test_every_node_with_ib_force_lies_in_a_listed_brick():
    """Directly: after every split step, every node where that step's IB force is non-zero lies in a brick of the
    list the step read (the other phase's list now), for the fast spheres and for the bent fibre in shear."""
    for scenes, steps in (free_spheres(), fibre_in_shear()):
        sim = Simulation(scenes, on("cpu", True))
        for _ in range(steps):
            sim.advance(1)
            read = sim.near.listed(sim.near.sets[1 - sim.fluid.phase])  # the buffers swapped after the last step
            s = sim.near.sets[0]
            nx, ny, nz = sim.fluid.shape
            force = np.abs(sim.fluid.force_field.numpy()).sum(axis=-1)
            xg, y, z = np.nonzero(force)
            assert len(xg) > 100
            b, x = np.divmod(xg, nx)
            brick = ((b * s.nbx + x // BRICK_X) * s.nby + y // BRICK_Y) * s.nbz + z // BRICK_Z
            assert read[brick].all()


@cpu_only
def test_a_stale_list_is_made_before_a_graph_replay():
    """Sphere positions written between steps (as a checkpoint load writes them) make the list stale; the next
    advance makes it before it replays a captured graph, whose first step would read it: the captured split run
    equals the eager serial run bit for bit after the spheres jump by more than two bricks."""
    scenes, _ = free_spheres()
    runs = {}
    for overlap in (False, True):
        sim = Simulation(scenes, on("cpu", overlap, capture=overlap))
        sim.advance(4)  # eager warm-up, then a capture and a replay
        x = sim.spheres.state()["position"].copy()
        x[:, 0] += 9.0
        sim.spheres.position.assign(x)
        sim.invalidate_particle_state()
        sim.advance(2)  # step 4: a whole cycle, straight to a replay
        runs[overlap] = final_state(sim)
    assert not sim.near.stale and sim._graphs
    for key, value in runs[False].items():
        assert np.array_equal(runs[True][key], value), key
