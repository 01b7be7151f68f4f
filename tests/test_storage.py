"""16-bit population storage (fluid.storage, kernels.storage): the codes against their NumPy reference bit for bit,
their rounding bounds, one fused step against the float64 reference, the physics it keeps, checkpoints, batching."""

import h5py
import numpy as np
import pytest
import warp as wp

from conftest import cpu_only, sphere_and_fibre_scene
from reference import W, collide, stream
from warpfibre.apps.cli import main
from warpfibre.core.simulation import Simulation
from warpfibre.io import checkpoint
from warpfibre.kernels import storage as ks
from warpfibre.setup import analytic, batch
from warpfibre.setup.derive import derive
from warpfibre.setup.scene import STORAGE_CHOICES, load_scene, scene_from_dict

SIXTEEN_BITS = ("fp16s", "fp16c")


def test_the_scene_and_the_kernels_know_the_same_storages():
    assert STORAGE_CHOICES == ks.STORAGES
    assert batch.BYTES_PER_POPULATION == ks.BYTES_PER_POPULATION


def kernel_round_trip(values: np.ndarray, storage: str, device: str) -> tuple[np.ndarray, np.ndarray]:
    """(stored codes, loaded float32) of values through the kernels' store and load."""
    load, store = ks.make_population_access(storage)

    @wp.kernel(module="unique")
    def round_trip(src: wp.array4d(dtype=wp.float32), stored: wp.array4d(dtype=ks.population_dtype(storage)),
                   back: wp.array4d(dtype=wp.float32)):
        i = wp.tid()
        store(stored, 1, i, 0, 0, src[1, i, 0, 0])
        back[1, i, 0, 0] = load(stored, 1, i, 0, 0)

    shape = (2, values.size, 1, 1)
    src = np.zeros(shape, np.float32)
    src[1, :, 0, 0] = values
    a = wp.array(src, dtype=wp.float32, device=device)
    stored = wp.zeros(shape, dtype=ks.population_dtype(storage), device=device)
    back = wp.zeros(shape, dtype=wp.float32, device=device)
    wp.launch(round_trip, dim=values.size, inputs=[a, stored, back], device=device)
    return stored.numpy()[1, :, 0, 0], back.numpy()[1, :, 0, 0]


def test_codes_match_their_numpy_reference_bit_for_bit_and_round_to_nearest(device):
    """Over 24 binades, both signs, the format boundaries and ties: the device stores exactly NumPy's codes, loads
    exactly NumPy's values, and rounds to nearest (error within half a step: 2^-11 |d| for fp16s, 2^-12 for fp16c
    in their normal ranges, 2^-28 absolute below fp16c's)."""
    rng = np.random.default_rng(7)
    magnitudes = 10.0 ** rng.uniform(-11, 0.2, 40000)
    values = (magnitudes * rng.choice([-1.0, 1.0], magnitudes.size)).astype(np.float32)
    edges = [0.0, 2.0 ** -16, np.nextafter(np.float32(2.0 ** -16), np.float32(0)), 0.49994, 0.6, 3.0,
             (1 + 2.0 ** -12) * 2.0 ** -10, (1 + 3 * 2.0 ** -12) * 2.0 ** -10, 2.0 ** -27 * 2.5]  # ties round to even
    values = np.concatenate([values, np.array(edges, np.float32), -np.array(edges, np.float32)])
    for storage in SIXTEEN_BITS:
        codes, back = kernel_round_trip(values, storage, device)
        reference = ks.encode(values, storage)
        assert np.array_equal(codes.view(np.uint16), reference.view(np.uint16)), storage
        decoded = ks.decode(reference, storage)
        finite = np.isfinite(decoded)
        assert np.array_equal(back[finite], decoded[finite]), storage
        error = np.abs(decoded.astype(np.float64) - values)
        if storage == "fp16s":
            normal = (np.abs(values) >= 2.0 ** -29) & (np.abs(values) < 1.99)
            assert np.all(error[normal] <= 2.0 ** -11 * np.abs(values[normal]))
            assert np.isinf(decoded[np.abs(values) >= 2.0]).all()  # overflow shows as inf: a non-finite node
        else:
            normal = (np.abs(values) >= 2.0 ** -16) & (np.abs(values) < 0.4999)
            assert np.all(error[normal] <= 2.0 ** -12 * np.abs(values[normal]))
            small = np.abs(values) < 2.0 ** -16
            assert np.all(error[small] <= 2.0 ** -28)
            big = np.abs(values) >= 0.5
            assert np.allclose(np.abs(decoded[big]), 0.5 - 2.0 ** -13)  # saturates, keeping the sign
            assert np.array_equal(np.sign(decoded[big]), np.sign(values[big]))
        ties = ks.decode(ks.encode(np.array(edges[6:], np.float32), storage), storage)
        if storage == "fp16c":
            assert ties[0] == np.float32(2.0 ** -10) and ties[1] == np.float32((1 + 4 * 2.0 ** -12) * 2.0 ** -10)
            assert ties[2] == np.float32(2.0 ** -26)  # 2.5 steps: to the even 2


def kernel_dithered(values: np.ndarray, words: np.ndarray, storage: str, device: str) -> np.ndarray:
    """The stored codes of values through the fused step's stochastically rounded store, with the given words."""
    store = ks.make_dithered_store(storage)

    @wp.kernel(module="unique")
    def dithered(src: wp.array4d(dtype=wp.float32), r: wp.array(dtype=wp.uint32),
                 stored: wp.array4d(dtype=ks.population_dtype(storage))):
        i = wp.tid()
        store(stored, 0, i, 0, 0, src[0, i, 0, 0], r[i])

    shape = (1, values.size, 1, 1)
    stored = wp.zeros(shape, dtype=ks.population_dtype(storage), device=device)
    wp.launch(dithered, dim=values.size, device=device,
              inputs=[wp.array(values.reshape(shape), dtype=wp.float32, device=device),
                      wp.array(words, dtype=wp.uint32, device=device), stored])
    return stored.numpy().ravel()


@pytest.mark.parametrize("storage", SIXTEEN_BITS)
def test_stochastic_rounding_matches_its_reference_and_is_exact_on_average(device, storage):
    """The step's store rounds up or down to a neighbouring code, bit for bit as the NumPy reference does with the
    same random words, and its mean over many words is the value itself (within 4 standard errors) where rounding to
    nearest is off by up to half a step: normal and subnormal values of each format."""
    rng = np.random.default_rng(11)
    magnitudes = 10.0 ** rng.uniform(-10, -0.5, 5000)
    values = (magnitudes * rng.choice([-1.0, 1.0], magnitudes.size)).astype(np.float32)
    words = rng.integers(0, 2 ** 32, values.size, dtype=np.uint64).astype(np.uint32)
    codes = kernel_dithered(values, words, storage, device)
    reference = ks.encode_dithered(values, words, storage)
    assert np.array_equal(codes.view(np.uint16), reference.view(np.uint16))
    rounded = ks.decode(reference, storage)
    step = np.where(np.abs(values) < (2.0 ** -29 if storage == "fp16s" else 2.0 ** -16),
                    2.0 ** (-39 if storage == "fp16s" else -27), np.abs(values) * 2.0 ** (-10 if storage == "fp16s"
                                                                                           else -11))
    assert np.all(np.abs(rounded - values) <= step)  # one of the two neighbours
    # the mean of many roundings of a few values between two codes, away from both
    for value in (np.float32(1.3e-3 + 1e-8), np.float32(-7.77e-6), np.float32(3.1e-10)):
        draws = rng.integers(0, 2 ** 32, 20000, dtype=np.uint64).astype(np.uint32)
        samples = ks.decode(ks.encode_dithered(np.full(draws.size, value), draws, storage), storage).astype(float)
        spread = samples.std() / np.sqrt(samples.size)
        assert abs(samples.mean() - value) <= 4 * spread + 1e-6 * abs(value)
        assert samples.std() > 0 or ks.decode(ks.encode(value, storage), storage) == value


@pytest.mark.parametrize("storage", SIXTEEN_BITS)
def test_one_step_matches_the_reference_to_a_storage_step(device, storage):
    """One fused step from a stored state with a body force and a moving-wall box (every face a wall, edge and corner
    links included), against the float64 reference run from the same decoded state: each population within one step
    of its stored format (stochastic rounding goes to either neighbour; plus float32 arithmetic)."""
    data = {"domain": {"shape": [5, 6, 7], "walls": "xyz"},
            "fluid": {"tau": 0.7, "body_force": [2e-5, -1e-5, 3e-5], "storage": storage},
            "walls": {"x_lower": [0.0, 0.01, -0.004], "z_upper": [0.03, -0.01, 0.0], "y_upper": [-0.02, 0.0, 0.01]},
            "initial": {"kind": "taylor_green", "amplitude": 0.02}}
    sim = Simulation(scene_from_dict(data), device)
    p = sim.derived.fluid
    fluid = sim.fluid
    assert fluid.populations.dtype == ks.population_dtype(storage)
    rng = np.random.default_rng(3)
    start = fluid.decode(fluid.populations.numpy()) + rng.normal(0, 1e-4, fluid.populations.shape).astype(np.float32)
    fluid.populations.assign(fluid.encode(start))
    f = fluid.decode(fluid.populations.numpy()).astype(np.float64) + W[:, None, None, None]
    force = np.broadcast_to(np.array(p.body_force), f.shape[1:] + (3,))
    sim.advance(1)
    expected, _, _ = collide(stream(f, p.wall_axes, p.wall_velocities), force, p.omega_plus, p.omega_minus)
    expected -= W[:, None, None, None]
    got = fluid.decode(fluid.populations.numpy()).astype(np.float64)
    step = 2.0 ** (-10 if storage == "fp16s" else -11)
    assert np.all(np.abs(got - expected) <= step * np.abs(expected) + 3e-8)
    # and it does round: a float32 step would be 1e3 times closer
    assert np.abs(got - expected).max() > 1e-3 * step * np.abs(expected).max()


@pytest.mark.parametrize("storage", SIXTEEN_BITS)
def test_taylor_green_viscosity_in_sixteen_bits(device, storage):
    """The decay of a 128^2 Taylor-Green vortex (u0 = 0.01) gives nu = (tau - 1/2)/3 within 0.05 % in 16-bit storage,
    where its populations change by about 2^-12 per step: measured -0.012 % in fp16s and -0.015 % in fp16c with
    stochastic rounding, -0.010 % in float32; rounding to nearest gave -1.2 % and -0.3 %. Mass within 1e-6."""
    n, tau, amplitude = 128, 0.8, 1e-2
    sim = Simulation(scene_from_dict({"domain": {"shape": [n, n, 1]}, "fluid": {"tau": tau, "storage": storage},
                                      "initial": {"kind": "taylor_green", "amplitude": amplitude}}), device)
    nu = (tau - 0.5) / 3.0
    rate = analytic.taylor_green_energy_decay_rate(n, 1.0)
    steps = int(round(1.0 / (nu * rate)))
    sim.advance(steps // 10)
    d0, s0 = sim.diagnostics(), sim.step_index
    sim.advance(steps)
    d1 = sim.diagnostics()
    measured = -np.log(d1.kinetic_energy / d0.kinetic_energy) / (sim.step_index - s0) / rate
    assert abs(measured / nu - 1.0) < 5e-4
    assert abs(d1.mass / (n * n) - 1.0) < 1e-6


def test_storage_is_structural_and_sixteen_bits_take_half_the_population_memory():
    scenes = [scene_from_dict({"domain": {"shape": [8, 8, 8]}, "fluid": {"storage": s}}) for s in STORAGE_CHOICES]
    keys = {batch.structure_key(s, derive(s)) for s in scenes}
    assert len(keys) == 3
    fp32, fp16s, _ = (batch.lattice_bytes_per_node(s) for s in scenes)
    assert fp32 - fp16s == 2 * 19 * 2


@cpu_only
def test_a_resumed_sixteen_bit_run_matches_an_uninterrupted_one_to_the_bit(tmp_path, device):
    """fp16s with a free sphere and a bending doublet: 40 steps straight against 15 + 25 from the checkpoint (an odd
    step: the other buffer phase, and the rounding's seed with it); the checkpoint holds the stored codes
    (float16)."""
    path = tmp_path / "scene.toml"
    path.write_text(sphere_and_fibre_scene(40).replace("[fluid]\ntau = 0.8", "[fluid]\ntau = 0.8\nstorage = \"fp16s\""))
    straight, split = tmp_path / "straight", tmp_path / "split"
    assert main(["run", str(path), "--device", device, "--out", str(straight), "--quiet"]) == 0
    assert main(["run", str(path), "--device", device, "--out", str(split), "--quiet", "--steps", "15"]) == 0
    assert main(["run", "--resume", str(split), "--device", device, "--steps", "40", "--quiet"]) == 0
    with h5py.File(straight / "checkpoint.h5") as a, h5py.File(split / "checkpoint.h5") as b:
        assert a["fluid/populations"].dtype == np.float16
        for name in ("fluid/populations", "spheres/position", "spheres/angular_velocity"):
            assert np.array_equal(a[name][...], b[name][...]), name


def test_a_resume_in_another_storage_is_refused_and_a_start_from_it_converts(tmp_path, device, capsys):
    """Resuming an fp32 checkpoint in fp16c is refused, naming both; a new fp16c run started from it
    (initial.kind = 'checkpoint') converts the populations: one step on, it agrees with an fp32 run started alike to
    the 16-bit rounding (2^-10 of the largest deviation; started from rest it would be off by all of it)."""
    path = tmp_path / "tg.toml"
    path.write_text("[domain]\nshape = [16, 16, 16]\n[fluid]\ntau = 0.8\n[initial]\nkind = \"taylor_green\"\n"
                    "amplitude = 0.01\n[run]\nsteps = 10\n")
    assert main(["run", str(path), "--device", device, "--out", str(tmp_path / "a"), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["run", "--resume", str(tmp_path / "a"), "--device", device, "--steps", "20", "--quiet",
                 "--set", "fluid.storage=fp16c"]) != 0
    assert "fluid.storage=fp16c is refused with --resume" in capsys.readouterr().err
    other = Simulation(load_scene(path, ["fluid.storage=fp16c"]), device)  # and the checkpoint itself says why
    with pytest.raises(checkpoint.CheckpointError, match="stored as fp32, this scene's fluid.storage is fp16c"):
        checkpoint.load_checkpoint(other.view(0), tmp_path / "a")
    start = ["--set", "initial.kind=checkpoint", "--set", f"initial.file={tmp_path / 'a'}", "--steps", "1"]
    for storage in ("fp32", "fp16c"):
        assert main(["run", str(path), "--device", device, "--out", str(tmp_path / storage), "--quiet", "--set",
                     f"fluid.storage={storage}", *start]) == 0
    with h5py.File(tmp_path / "fp32" / "checkpoint.h5") as a, h5py.File(tmp_path / "fp16c" / "checkpoint.h5") as b:
        assert b["fluid/populations"].dtype == np.uint16
        reference = a["fluid/populations"][...]
        converted = ks.decode(b["fluid/populations"][...], "fp16c")
        # a node's collision mixes the rounding of its 19 populations: bound it by the largest deviation
        assert np.abs(converted - reference).max() <= 2.0 ** -10 * np.abs(reference).max()


def test_the_pre_run_check_warns_where_sixteen_bits_lose_the_flow():
    """fp16c below the speeds it resolves (its velocity signal in the fixed steps under 2^-16) is warned, naming the
    key and what to use; the same scene at a speed it holds, or in fp32, is not."""
    def warnings(storage, amplitude):
        scene = scene_from_dict({"domain": {"shape": [16, 16, 16]}, "fluid": {"storage": storage},
                                 "initial": {"kind": "taylor_green", "amplitude": amplitude}})
        return [w for w in derive(scene).warnings if "fluid.storage" in w]

    slow = warnings("fp16c", 1e-5)
    assert len(slow) == 1 and "'fp16c'" in slow[0] and "fp32 or fp16s" in slow[0]
    assert warnings("fp16c", 1e-2) == [] and warnings("fp32", 1e-5) == [] and warnings("fp16s", 1e-5) == []
