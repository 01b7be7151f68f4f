"""The GPU's thread-block layouts, run on the CPU (kernels.blocks): Warp's experimental CPU blocks run a block's
threads as cooperative fibers, so the cooperative launches (marker stencils 32 wide, sphere sums 128, the near
launch a block per brick, the one-block particle kernel 32-256 threads) take
their GPU widths here, and the lane-striding loops, tile reductions and barriers meet more than their one-lane case.

Each test runs a test of another module, whose reference it already compares with (the NumPy path, a sphere alone,
the single fluid launch), in this layout; one compares the layout with the one-lane run directly, and one runs the
particle kernel with more spheres than threads. What they catch that no one-lane test does: a barrier taken out of
the particle kernel (the 300-sphere test), the particle kernel's barrier compiled as a no-op on the CPU (NaN in the
fluid test). What they cannot catch: the fibers
of a block take turns only at barriers and tile operations, in lane order, and the blocks run one after another, so
a race within a phase (a lane reading what another writes before the next barrier) or between blocks goes unseen.
"""

import numpy as np
import pytest
import test_batch
import test_contacts
import test_fibre_device
import test_fibres_in_fluid
import test_near_region
import test_spheres

from warpfibre.core.fluid import wp
from warpfibre.core.simulation import Simulation
from warpfibre.kernels import blocks, ibm


@pytest.fixture
def gpu_lanes(device):
    """CPU launches with the GPU's block widths for the test's duration."""
    if device != "cpu":
        pytest.skip("on a GPU the other modules' tests run these layouts themselves")
    if not hasattr(wp.config, "enable_cpu_blocks"):
        pytest.skip("this Warp has no CPU blocks (wp.config.enable_cpu_blocks, Warp >= 1.18)")
    before = wp.config.enable_cpu_blocks
    wp.config.enable_cpu_blocks = True
    yield
    wp.config.enable_cpu_blocks = before


def test_the_launches_take_their_gpu_widths(gpu_lanes):
    """With CPU blocks on, the launch helpers give the CPU the GPU's widths (off, one lane: the usual CPU run)."""
    assert blocks.cpu_runs_gpu_blocks()
    assert ibm.stencil_lanes("roma", "cpu") == 32 and ibm.stencil_lanes("peskin", "cpu") == 64
    assert ibm.sums_launch(3, 8, 100, "cpu")["block_dim"] == ibm.SUM_LANES
    wp.config.enable_cpu_blocks = False
    assert ibm.sums_launch(3, 8, 100, "cpu")["block_dim"] == 1 == ibm.stencil_lanes("roma", "cpu")


def sphere_scene_state(lanes: bool) -> dict:
    """Six free spheres (a = 3, random, seeded), moving and spinning in 32^3, after 12 steps: their state."""
    from warpfibre.setup.scene import scene_from_dict

    wp.config.enable_cpu_blocks = lanes
    scene = scene_from_dict({"domain": {"shape": [32] * 3}, "fluid": {"tau": 0.8},
                             "spheres": {"radius": 3.0, "arrangement": "random", "count": 6,
                                         "velocity": [0.005, -0.003, 0.002], "angular_velocity": [0.0, 0.0, 1e-3]},
                             "run": {"seed": 5}})
    sim = Simulation(scene, "cpu")
    if lanes:
        assert sim.spheres._stencil_launch["block_dim"] == 32
    sim.advance(12)
    return {key: value.copy() for key, value in sim.spheres.state().items()} | {
        "hydro_force": sim.spheres.hydro_force.numpy().copy()}


def test_immersed_boundary_lanes_give_the_one_lane_run(gpu_lanes):
    """Free spheres in fluid, with the marker stencils and the sphere sums in GPU-wide blocks and with one lane: the
    same run to round-off (the lanes add the float64 sums in another order: 1e-15 of the torque seen)."""
    wide, narrow = sphere_scene_state(True), sphere_scene_state(False)
    for key, value in narrow.items():
        scale = max(float(np.abs(value).max()), 1e-30)
        assert np.abs(wide[key] - value).max() <= 1e-9 * scale, key
    assert np.abs(narrow["hydro_force"]).max() > 1e-6  # the spheres feel the fluid


def test_contact_paths_in_gpu_lanes_follow_the_host(gpu_lanes):
    """test_contacts' device-against-NumPy check of fibres and free spheres with contacts, in GPU lanes."""
    test_contacts.test_device_and_host_paths_agree("cpu", True)


def test_adaptive_contacts_in_gpu_lanes_follow_the_host(gpu_lanes):
    """test_contacts' adaptive sub-steps (engaged, quiet, engaged steps) against the NumPy reference, in GPU lanes."""
    test_contacts.test_adaptive_substeps_per_step_agree_with_the_host_reference("cpu")


def test_contacts_in_fluid_in_gpu_lanes_follow_the_host(gpu_lanes):
    """The coupled particle block with contacts in fluid against the host, in GPU lanes."""
    test_fibres_in_fluid.test_contacts_in_fluid_agree_between_the_device_block_and_the_host("cpu")


def test_fibre_kernel_in_gpu_lanes_matches_numpy(gpu_lanes):
    """Mixed joint kinds and free spheres, the device kernel in GPU lanes against NumPy."""
    test_fibre_device.test_mixed_joint_kinds_and_free_spheres_match_numpy("cpu")


def test_batch_scenes_in_gpu_lanes_take_their_own_substeps(gpu_lanes):
    """A batch's scenes with their own contact sub-steps (the block's per-scene variant), in GPU lanes."""
    test_batch.test_scenes_of_a_batch_take_their_own_contact_substeps("cpu", "device")


@pytest.mark.parametrize("case", list(test_near_region.CASES))
def test_split_step_in_gpu_lanes_equals_the_single_launch(gpu_lanes, case):
    """The near launch a block per brick (and the far launch in blocks), against the single launch."""
    test_near_region.test_split_step_equals_the_single_launch("cpu", case)


def test_a_block_of_300_spheres_in_gpu_lanes_follows_the_host(gpu_lanes):
    """50 bending fibres of 6 spheres in a lattice of parallel rows 0.3-0.7 apart (every sphere lubricated by its
    neighbours), random loads: the one-block particle kernel in 256 threads, so that threads hold two spheres and
    the joints and fibres stride over the block, follows the NumPy reference to round-off for 4 lattice steps."""
    from test_contacts import MASS, A, advance, params

    from warpfibre.core.fibres import build_fibres
    from warpfibre.core.particles import granular_update
    from warpfibre.setup.layout import straight_chain

    rng = np.random.default_rng(11)
    chains = []
    for row in range(50):
        y, z = 10.0 + (row % 5) * (2 * A + 0.5), 10.0 + (row // 5) * (2 * A + 0.5)
        start = np.array([10.0, y, z]) + rng.uniform(-0.1, 0.1, 3)
        chains.append(straight_chain(start, [1.0, 0.0, 0.0], 6, 1.2 * A, bend_angle=0.05, bend_axis=[0, 1, 0]))
    fibres = build_fibres(chains, ["bending"] * 50, [150.0] * 50, [1.2 * A] * 50)
    x = np.concatenate([c for c, _ in chains])
    v = rng.normal(0.0, 0.002, x.shape)
    p = params(v_max=0.02)
    radius, mass = np.full(len(x), A), np.full(len(x), MASS)
    loads = rng.normal(0.0, 0.02, (4, len(x), 3))
    runs = {}
    for solver in ("device", "host"):
        update, arrays = granular_update(x, radius, mass, (100.0, 80.0, 150.0), p, "cpu", p.substeps, solver=solver,
                                         velocity=v, fibres=fibres)
        for load in loads:
            arrays["load_force"].assign(load)
            advance(update, arrays)
        runs[solver] = {k: arrays[k].numpy() for k in ("position", "velocity", "orientation")}
        if solver == "device":
            assert update.device_fibres.block_threads == 256
            lubricated = update.contacts.partners_lubricated.numpy()
    assert np.mean(lubricated > 0) > 0.9  # (the one-block kernel's scratch: its lubrication partners)
    assert np.abs(runs["device"]["position"] - runs["host"]["position"]).max() < 1e-10
    assert np.abs(runs["device"]["velocity"] - runs["host"]["velocity"]).max() < 1e-12
    assert np.abs(runs["device"]["orientation"] - runs["host"]["orientation"]).max() < 1e-12


def test_peskin_stencils_in_gpu_lanes_couple(gpu_lanes):
    """test_spheres' Peskin-kernel check (64 lanes a marker), in GPU lanes."""
    test_spheres.test_peskin_kernel_couples_too("cpu")


@pytest.mark.parametrize("kind", ["fibres", "turbulence"])
def test_batch_in_gpu_lanes_matches_the_scenes_alone(gpu_lanes, kind):
    """test_batch's batch-against-solo check (the forcing sums reduce in blocks of a brick), in GPU lanes."""
    test_batch.test_scene_in_batch_matches_scene_alone("cpu", kind)
