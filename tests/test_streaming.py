"""In-place streaming (fluid.streaming = "in-place", the AA pattern): one population buffer whose layout alternates
between steps, against two-buffer streaming, which does the same arithmetic per node: equal to the bit in float32,
with walls, forces, spheres, fibres, turbulence, the split step and checkpoints."""

import h5py
import numpy as np
import pytest

from conftest import cpu_only, sphere_and_fibre_scene
from warpfibre.apps.cli import main
from warpfibre.core.execution import Execution
from warpfibre.core.rheology import wall_momentum_exchange
from warpfibre.core.simulation import Simulation
from warpfibre.io.checkpoint import CheckpointError, load_checkpoint
from warpfibre.kernels.lattice import OPPOSITE, VELOCITIES
from warpfibre.setup import batch
from warpfibre.setup.scene import load_scene, scene_from_dict

BOX = {"domain": {"shape": [6, 7, 8], "walls": "xyz"}, "fluid": {"tau": 0.7, "body_force": [2e-5, -1e-5, 3e-5]},
       "walls": {"x_lower": [0.0, 0.01, -0.004], "z_upper": [0.03, -0.01, 0.0], "y_upper": [-0.02, 0.0, 0.01]},
       "initial": {"kind": "taylor_green", "amplitude": 0.02}}


def both(data: dict, device: str, execution=None, **fluid) -> list[Simulation]:
    """The scene with two-buffer and with in-place streaming."""
    out = []
    for streaming in ("two-buffer", "in-place"):
        scene = scene_from_dict({**data, "fluid": {**data.get("fluid", {}), **fluid, "streaming": streaming}})
        out.append(Simulation(scene, execution or device))
    return out


@cpu_only
def test_in_place_steps_equal_two_buffer_steps_to_the_bit(device):
    """A closed box with a moving face on every wall axis (edge and corner links) and a body force: density and
    velocity equal to the bit after every step, read in both layouts; the one buffer holds what two-buffer's current
    buffer holds, slots swapped, after every even step."""
    two, one = both(BOX, device)
    assert len(one.fluid._buffers) == 1
    layouts = []
    for _ in range(6):
        layouts.append(one.fluid.layout)
        for a, b in zip(two.fields(), one.fields(), strict=True):
            assert np.array_equal(a, b)
        if one.fluid.layout == "swapped":
            assert np.array_equal(two.fluid.populations.numpy(), one.fluid.populations.numpy()[list(OPPOSITE)])
        two.advance(1)
        one.advance(1)
    assert layouts == ["swapped", "local"] * 3


@cpu_only
@pytest.mark.parametrize("split", [False, True])
def test_spheres_and_fibres_stream_in_place_to_the_bit(device, split):
    """A free moving, spinning sphere and a bending doublet (the immersed boundary's gather and sums in both
    layouts), serial and with the split step: the fluid and every sphere's state equal to the bit after 13 steps."""
    scene = scene_from_dict_toml(sphere_and_fibre_scene(13))
    execution = Execution(device, joint_solve="device", schedule="split" if split else "serial", capture=False)
    sims = []
    for streaming in ("two-buffer", "in-place"):
        sims.append(Simulation(scene_with(scene, streaming), execution))
    for sim in sims:
        sim.advance(13)
    two, one = sims
    for a, b in zip(two.fields(), one.fields(), strict=True):
        assert np.array_equal(a, b)
    for name in ("position", "velocity", "angular_velocity", "orientation"):
        assert np.array_equal(getattr(two.spheres, name).numpy(), getattr(one.spheres, name).numpy()), name


def scene_from_dict_toml(text: str):
    import tomllib

    return scene_from_dict(tomllib.loads(text))


def scene_with(scene, streaming: str):
    data = scene.to_dict()
    data["fluid"]["streaming"] = streaming
    return scene_from_dict(data)


@cpu_only
def test_turbulence_statistics_and_the_acoustic_projection_in_place(device):
    """Linear forcing with its block sums, the statistics pass and the acoustic projection (the equilibrium shift of
    both layouts): the same numbers to the bit at an odd and an even step."""
    data = {"domain": {"shape": [16, 16, 16]},
            "turbulence": {"radius_over_eta": 5.0, "reynolds_rms": 12.0, "rms_velocity": 0.02, "length": 3.0},
            "initial": {"kind": "random", "wavenumber": 2}}
    two, one = both(data, device)
    for steps in (7, 4):
        two.advance(steps)
        one.advance(steps)
        a, b = two.fluid.turbulence_sums(), one.fluid.turbulence_sums()
        for key in ("mass", "mean_velocity", "component_variance", "strain_square"):
            assert np.array_equal(a[key], b[key]), key
        two.fluid.remove_acoustic_part()
        one.fluid.remove_acoustic_part()
        for x, y in zip(two.fields(), one.fields(), strict=True):
            assert np.array_equal(x, y)


@cpu_only
def test_the_walls_momentum_exchange_reads_both_layouts(device):
    """A duct with moving walls: the populations leaving toward the walls (what the momentum exchange reads) are
    the two-buffer ones in the "swapped" layout and, rebuilt from their bounced slots, in the "local" one (edge
    links with the mean of two faces): the walls' forces agree to float32 round-off."""
    data = {"domain": {"shape": [5, 6, 9], "walls": "xz"}, "fluid": {"tau": 0.8},
            "walls": {"z_lower": [0.02, 0.0, 0.0], "z_upper": [-0.01, 0.005, 0.0], "x_upper": [0.0, 0.01, 0.0]},
            "initial": {"kind": "taylor_green", "amplitude": 0.01}}
    two, one = both(data, device)
    faces = np.array(two.derived.fluid.wall_velocities)
    for _ in range(2):
        two.advance(3)
        one.advance(3)
        assert one.fluid.layout in ("swapped", "local")
        a, b = two.fluid.wall_populations(0, 2), one.fluid.wall_populations(0, 2)
        for layer, towards in ((0, -1), (1, 1)):
            leaving = [i for i, c in enumerate(VELOCITIES) if c[2] == towards]
            assert np.allclose(a[leaving][:, :, :, layer], b[leaving][:, :, :, layer], rtol=0, atol=1e-8)
        fa = wall_momentum_exchange(a, 2, faces[2, 0], faces[2, 1])
        fb = wall_momentum_exchange(b, 2, faces[2, 0], faces[2, 1])
        scale = np.abs(np.array(fa)).max()
        assert np.allclose(fa, fb, rtol=0, atol=1e-6 * scale)


def test_sixteen_bit_storage_streams_in_place(device):
    """fp16s in place: without walls the same to the bit as two buffers (the same random words per node and
    direction); with walls within a 16-bit step, as the moving-wall term is rounded with the population in place
    and added after the rounding with two buffers."""
    periodic = {**BOX, "domain": {"shape": [6, 7, 8]}}
    periodic.pop("walls")
    two, one = both(periodic, device, storage="fp16s")
    two.advance(5)
    one.advance(5)
    assert np.array_equal(two.fields()[1], one.fields()[1])
    two, one = both(BOX, device, storage="fp16s")
    two.advance(5)
    one.advance(5)
    u2, u1 = two.fields()[1], one.fields()[1]
    assert 0 < np.abs(u2 - u1).max() < 2.0 ** -9 * np.abs(u2).max()


def test_in_place_takes_one_buffer_of_memory():
    scenes = [scene_from_dict({"domain": {"shape": [8, 8, 8]}, "fluid": {"streaming": s, "storage": st}})
              for s in ("two-buffer", "in-place") for st in ("fp32", "fp16s")]
    two32, two16, one32, one16 = (batch.lattice_bytes_per_node(s) for s in scenes)
    assert two32 - one32 == 19 * 4 and two16 - one16 == 19 * 2
    keys = {batch.structure_key(s, __import__("warpfibre.setup.derive", fromlist=["derive"]).derive(s))
            for s in scenes}
    assert len(keys) == 4


@cpu_only
def test_an_in_place_run_resumes_to_the_bit_from_an_odd_step(tmp_path, device):
    """40 steps straight against 15 + 25 from the checkpoint: at step 15 the buffer is "local", and the checkpoint
    keeps that layout for the resumed run."""
    path = tmp_path / "scene.toml"
    path.write_text(sphere_and_fibre_scene(40).replace("[fluid]\ntau = 0.8",
                                                       "[fluid]\ntau = 0.8\nstreaming = \"in-place\""))
    straight, split = tmp_path / "straight", tmp_path / "split"
    assert main(["run", str(path), "--device", device, "--out", str(straight), "--quiet"]) == 0
    assert main(["run", str(path), "--device", device, "--out", str(split), "--quiet", "--steps", "15"]) == 0
    with h5py.File(split / "checkpoint.h5") as h5:
        assert int(h5["fluid/phase"][0]) == 1
    assert main(["run", "--resume", str(split), "--device", device, "--steps", "40", "--quiet"]) == 0
    with h5py.File(straight / "checkpoint.h5") as a, h5py.File(split / "checkpoint.h5") as b:
        for name in ("fluid/populations", "spheres/position", "spheres/angular_velocity"):
            assert np.array_equal(a[name][...], b[name][...]), name
    assert load_scene(path).fluid.streaming == "in-place"


@cpu_only
def test_a_batch_streams_in_place_as_its_scenes_alone(device):
    """Two scenes of one structure (other relaxation times and wall speeds) side by side in one buffer: each scene's
    fields equal its solo in-place run's to the bit after an odd number of steps."""
    scenes = []
    for tau, speed in ((0.7, 0.03), (0.9, -0.02)):
        data = {**BOX, "fluid": {**BOX["fluid"], "tau": tau, "streaming": "in-place"},
                "walls": {**BOX["walls"], "z_upper": [speed, -0.01, 0.0]}}
        scenes.append(scene_from_dict(data))
    batch_run = Simulation(scenes, device)
    batch_run.advance(5)
    for b, scene in enumerate(scenes):
        solo = Simulation(scene, device)
        solo.advance(5)
        for a, c in zip(batch_run.fields(b), solo.fields(), strict=True):
            assert np.array_equal(a, c)


@cpu_only
def test_runs_start_from_checkpoints_of_either_streaming(tmp_path, device, capsys):
    """initial.kind = 'checkpoint' across the two streamings: a two-buffer checkpoint and an in-place one of an even
    step start either kind of run, alike to the bit one step on; an in-place checkpoint of an odd step (its buffer
    pre-collision) is refused by initial.file; a resume in the other streaming is refused by the checkpoint."""
    path = tmp_path / "tg.toml"
    path.write_text("[domain]\nshape = [12, 12, 12]\nwalls = \"z\"\n[fluid]\ntau = 0.8\n[walls]\n"
                    "upper_velocity = [0.02, 0, 0]\n[initial]\nkind = \"taylor_green\"\namplitude = 0.01\n"
                    "[run]\nsteps = 10\n")
    for streaming, steps in (("two-buffer", 10), ("in-place", 10), ("in-place", 11)):
        assert main(["run", str(path), "--device", device, "--quiet", "--out", str(tmp_path / f"{streaming}-{steps}"),
                     "--set", f"fluid.streaming={streaming}", "--steps", str(steps)]) == 0
    for source in ("two-buffer-10", "in-place-10"):
        started = {}
        for streaming in ("two-buffer", "in-place"):
            out = tmp_path / f"from-{source}-{streaming}"
            assert main(["run", str(path), "--device", device, "--quiet", "--out", str(out), "--steps", "1",
                         "--set", f"fluid.streaming={streaming}", "--set", "initial.kind=checkpoint",
                         "--set", f"initial.file={tmp_path / source}"]) == 0
            sim = Simulation(load_scene(path, [f"fluid.streaming={streaming}"]), device)
            load_checkpoint(sim.view(0), out)
            started[streaming] = sim.fields()
        for a, b in zip(started["two-buffer"], started["in-place"], strict=True):
            assert np.array_equal(a, b)
    capsys.readouterr()
    assert main(["run", str(path), "--device", device, "--quiet", "--out", str(tmp_path / "refused"),
                 "--set", "initial.kind=checkpoint", "--set", f"initial.file={tmp_path / 'in-place-11'}"]) != 0
    assert "initial.file" in capsys.readouterr().err
    two = Simulation(load_scene(path), device)
    with pytest.raises(CheckpointError, match="written with fluid.streaming = 'in-place'"):
        load_checkpoint(two.view(0), tmp_path / "in-place-10")
