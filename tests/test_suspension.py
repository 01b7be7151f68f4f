"""A suspension's readings in a run: suspension.csv beside the other series, and the two ways its viscosity is read
agree (the walls' shear stress and the spheres' stresslets)."""

import dataclasses
import json

import numpy as np
import pytest

from conftest import ROOT
from warpfibre.apps.cli import main
from warpfibre.apps.validate_suspension import viscosity_two_ways


def test_a_sphere_in_shear_raises_the_wall_stress_by_its_stresslet(device):
    """Steady shear with one torque-free sphere (a = 3, 24 x 24 x 32): eta_r - 1 read from the walls' momentum
    exchange (0.015200) equals the stresslet's share S_xz / (V mu rate) (0.015217) within 1 % (-0.12 % measured):
    the momentum balance the suspension's viscosity rests on."""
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


def test_a_rigid_doublet_raises_the_wall_stress_by_its_whole_stresslet(tmp_path, device):
    """A welded doublet (a = 3, j/a = 1.2, 24 x 24 x 32, rate 4e-3, Re_p = 0.11) over one Jeffery flip,
    2 pi / (rate sqrt(1 - C^2)) = 2076 steps: the mean of eta_r - 1 read from the walls equals the particle
    stress's share within 2 % (0.03 % measured; 0.02 % at rate 2e-3 over 4150 steps). The doublet's stresslet is
    the sum over its markers with lever arms from its centre: the two spheres' own stresslets hold only 52 % of it
    (the moment of the forces the weld balances is the rest), which this test fails by far."""
    scene = tmp_path / "doublet.toml"
    scene.write_text("""[domain]\nshape = [24, 24, 32]\nwalls = "z"\n[fluid]\ntau = 1.5\n[shear]\nrate = 4e-3\n
[initial]\nkind = "couette"\n[spheres]\nradius = 3.0\ndensity_ratio = 3.0\n[fibres]\nspheres = 2\n
rod_ratio = 1.2\njoints = "stiff"\npositions = [[11.5, 11.5, 15.5]]\ndirections = [[0.996, 0.0, -0.087]]\n""")
    out = tmp_path / "run"
    assert main(["run", str(scene), "--device", device, "--out", str(out), "--quiet", "--steps", "2600",
                 "--set", "run.diagnostics_every=26", "--set", "output.render=false",
                 "--set", "output.checkpoint_every=0", "--set", "output.snapshot_every=0"]) == 0
    rows = np.genfromtxt(out / "suspension.csv", delimiter=",", names=True)
    flip = (rows["step"] >= 520) & (rows["step"] < 520 + 2076)
    walls, particles = rows["relative_viscosity"][flip].mean() - 1.0, rows["stresslet_viscosity"][flip].mean()
    assert 0.02 < walls < 0.1
    assert abs(particles / walls - 1.0) < 0.02, (walls, particles)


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


def test_a_length_mixture_is_shared_out_by_weight_and_placed_longest_first():
    """fibres.lengths with length_weights: one kind per length, longest first; a count is shared out by the weights
    (parts adding up to it), a volume fraction gives the count with the mixture's mean length; every fibre's spheres
    lie on their chain (neighbours 2 j apart) with no overlap, clear of the walls; the resolved scene reads back
    equal (as a resumed run reads it)."""
    from warpfibre.setup.derive import derive
    from warpfibre.setup.layout import smallest_gaps
    from warpfibre.setup.scene import scene_from_dict, shares

    assert shares(10, [0.5, 0.3, 0.2]) == [5, 3, 2] and shares(7, [1, 1, 1]) == [3, 2, 2]
    base = {"domain": {"shape": [48, 48, 48], "walls": "z"}, "spheres": {"radius": 3.0}}
    counted = scene_from_dict({**base, "fibres": {"arrangement": "random", "count": 10, "lengths": [2, 4, 8],
                                                  "length_weights": [0.5, 0.3, 0.2]}})
    assert [(f.spheres, f.count) for f in counted.fibres] == [(8, 2), (4, 3), (2, 5)]
    scene = scene_from_dict({**base, "fibres": {"arrangement": "random", "volume_fraction": 0.05, "lengths": [1, 4, 8],
                                                "length_weights": [2, 1, 1], "rod_ratio": 1.1}})
    each, volume = 4 / 3 * np.pi * 27, 48.0 ** 3
    count = round(0.05 * volume / (3.5 * each))  # mean length (2 * 1 + 4 + 8) / 4
    assert sum(f.count for f in scene.fibres) == count and [f.spheres for f in scene.fibres] == [8, 4, 1]
    assert scene_from_dict(json.loads(json.dumps(scene.to_dict()))) == scene
    d = derive(scene)
    centres = np.asarray(d.sphere_centres)
    solid = len(centres) * each / volume
    assert abs(solid - 0.05) < 8 * each / volume  # within one long fibre of the target
    start = 0
    for spec in scene.fibres:
        for _ in range(spec.count):
            chain = centres[start:start + spec.spheres]
            start += spec.spheres
            np.testing.assert_allclose(np.linalg.norm(np.diff(chain, axis=0), axis=1), 2 * 1.1 * 3.0, rtol=1e-9)
    assert start == len(centres)
    _, gap = smallest_gaps(centres, 3.0, np.array([48.0] * 3), walls=4)
    assert gap > 0
    wall_gaps = np.concatenate([centres[:, 2] + 0.5, 47.5 - centres[:, 2]]) - 3.0  # the walls at -1/2, 47.5
    assert wall_gaps.min() >= 2.0


@pytest.mark.parametrize("fibres, key, text", [
    ({"arrangement": "random", "length_weights": [1, 2]}, "fibres.length_weights", "needs fibres.lengths"),
    ({"arrangement": "random", "lengths": [2, 4], "length_weights": [1]}, "fibres.length_weights", "one weight"),
    ({"arrangement": "random", "lengths": [2, 2]}, "fibres.lengths", "repeat"),
    ({"arrangement": "random", "lengths": [2, 4], "spheres": 3}, "fibres.spheres", "not both"),
    ({"lengths": [2, 4]}, "fibres.lengths", "random"),
    ({"arrangement": "random", "lengths": [2, 4], "count": 3, "volume_fraction": 0.05}, "fibres.count", "not both"),
    ({"arrangement": "random", "lengths": [2, "4"]}, "fibres.lengths", "list of integers"),
    ({"arrangement": "random", "spheres": 14}, "fibres.spheres", "longer than the box's diagonal 83.14"),
    ({"arrangement": "random", "lengths": [2, 20]}, "fibres.lengths", "at most 11 spheres fit"),
])
def test_a_length_mixture_that_does_not_add_up_is_refused(fibres, key, text):
    from warpfibre.setup.scene import SceneError, scene_from_dict

    with pytest.raises(SceneError) as error:
        scene_from_dict({"domain": {"shape": [48, 48, 48]}, "spheres": {"radius": 3.0}, "fibres": fibres}, "s.toml")
    assert str(error.value).startswith(f"s.toml: {key} = ") and text in str(error.value), str(error.value)


def test_the_contact_stress_is_the_virial_of_the_contact_forces():
    """Three spheres pressed within the repulsion range and closing (lubrication): contact_stress of the pair forces
    equals the traceless symmetric part of -sum_i x_i F_i of the same forces summed onto the spheres (the virial,
    no periodic image in between), and a pair pushed apart along x is compressive along x (negative xx)."""
    from warpfibre.core.contacts import contact_forces, contact_pair_forces
    from warpfibre.core.rheology import contact_stress
    from warpfibre.setup.derive import derive
    from warpfibre.setup.scene import scene_from_dict

    params = derive(scene_from_dict({"domain": {"shape": [40, 40, 40]}, "spheres": {"radius": 3.0},
                                     "contacts": {"restitution": 0.5}})).contacts
    x = np.array([[10.0, 10.0, 10.0], [16.005, 10.3, 9.8], [13.0, 15.2, 10.1]])
    u = np.array([[1e-3, 0.0, 0.0], [-1e-3, 2e-4, 0.0], [0.0, -1e-3, 0.0]])
    mass, radius, box = np.full(3, 340.0), np.full(3, 3.0), np.full(3, 40.0)
    pairs = np.array([[0, 1], [0, 2], [1, 2]])
    forces = contact_pair_forces(x, u, np.zeros_like(x), mass, radius, pairs, params, box, 0, 0.0)
    assert np.all(forces.along > 0)
    stress = contact_stress(forces.n, forces.h + 6.0, forces.along)
    total = contact_forces(x, u, np.zeros_like(x), mass, radius, pairs, params, box, 0, 0.0)
    virial = -np.einsum("si,sj->ij", x, total)
    virial = 0.5 * (virial + virial.T) - np.trace(virial) * np.eye(3) / 3
    np.testing.assert_allclose(stress, virial, rtol=1e-9, atol=1e-12 * np.abs(virial).max())
    one = contact_pair_forces(x[:2], u[:2], np.zeros((2, 3)), mass[:2], radius[:2], pairs[:1], params, box, 0, 0.0)
    assert contact_stress(one.n, one.h + 6.0, one.along)[0, 0] < 0


def test_a_suspension_warns_once_of_its_close_pairs_and_not_of_periodic_images():
    """The shipped suspension_shear (132 spheres at phi = 0.1): its close pairs make one warning line, not one per
    pair, and no fibre is warned of its periodic images (in a suspension the other fibres are nearer)."""
    from warpfibre.setup.derive import derive
    from warpfibre.setup.scene import load_scene

    warnings = derive(load_scene(ROOT / "scenarios/suspension_shear.toml")).warnings
    close = [w for w in warnings if "stencils overlap" in w]
    assert len(close) == 1 and "sphere pairs start less than 2 lattice spacings apart" in close[0], warnings
    assert not any("periodic images" in w for w in warnings)


def test_random_fibres_longer_than_the_box_never_meet_themselves():
    """Fibres of six spheres (a = 3, span 34.8) placed at random in a box 14 wide along y: a chain that wraps across
    the periodic faces must not come back onto its own spheres (placement used to check other fibres only, and the
    layout check then refused the scene)."""
    from warpfibre.setup.derive import derive
    from warpfibre.setup.scene import scene_from_dict

    scene = scene_from_dict({"domain": {"shape": [48, 14, 48]}, "spheres": {"radius": 3.0},
                             "fibres": {"arrangement": "random", "count": 3, "spheres": 6}})
    for seed in range(20):
        assert len(derive(dataclasses.replace(scene, run=dataclasses.replace(scene.run, seed=seed))).sphere_centres) \
            == 18


def test_spheres_past_what_random_addition_reaches_are_relaxed_apart():
    """phi = 0.3 of a = 3 spheres between walls 48 apart with gap 0.2: the walls keep the centres in 37 of the 48
    nodes, so random sequential addition stalls (it reaches about 0.29); the rest are dropped at random and the
    overlaps relaxed away. Every gap keeps spheres.gap, every centre keeps a + 2 from the walls, and the count is the
    volume fraction's."""
    from warpfibre.setup.derive import derive
    from warpfibre.setup.layout import smallest_gaps
    from warpfibre.setup.scene import scene_from_dict

    scene = scene_from_dict({"domain": {"shape": [48, 48, 48], "walls": "z"},
                             "spheres": {"radius": 3.0, "arrangement": "random", "volume_fraction": 0.3, "gap": 0.2},
                             "contacts": {}})
    centres = np.asarray(derive(scene).sphere_centres)
    assert len(centres) == round(0.3 * 48 ** 3 / (4 / 3 * np.pi * 27))
    _, gap = smallest_gaps(centres, 3.0, np.array([48.0] * 3), walls=4)
    assert gap >= 0.2 - 1e-9
    assert centres[:, 2].min() >= -0.5 + 5.0 - 1e-9 and centres[:, 2].max() <= 47.5 - 5.0 + 1e-9


def test_the_walls_momentum_exchange_balances_the_body_force(device):
    """Poiseuille flow between walls 16 apart under a body force g along x, run to steady (3 H^2 / nu): the momentum
    exchange gives each wall g H / 2 along the flow (the body force on the fluid, shared by two walls), to float32
    round-off (1e-4 asked), and nothing across the flow."""
    from warpfibre.core.rheology import wall_momentum_exchange
    from warpfibre.core.simulation import Simulation
    from warpfibre.setup.scene import scene_from_dict

    g, height, tau = 1e-5, 16, 0.8
    sim = Simulation(scene_from_dict({"domain": {"shape": [4, 4, height], "walls": "z"}, "fluid": {
        "tau": tau, "body_force": [g, 0.0, 0.0]}}), device)
    sim.advance(int(3 * height ** 2 / ((tau - 0.5) / 3)))
    lower, upper = wall_momentum_exchange(sim.fluid.wall_populations(0, 2), 2, np.zeros(3), np.zeros(3))
    assert lower[0] == pytest.approx(g * height / 2, rel=1e-4) and upper[0] == pytest.approx(g * height / 2, rel=1e-4)
    assert abs(lower[1]) < 1e-12 and abs(upper[1]) < 1e-12 and abs(lower[2] + upper[2]) < 1e-3 * g * height


def test_a_length_mixture_reports_bend_and_joint_loads_by_length(tmp_path, device):
    """A run of fibres of two and three spheres (fibres.lengths) writes run.json's fibre_lengths: one entry per
    length with its fibre count and the fibres' mean psi-bar, joint force and torque, each the mean of that length's
    fibres in summary.fibres (with the standard error over them)."""
    scene = tmp_path / "mixture.toml"
    scene.write_text('[domain]\nshape = [32, 24, 24]\nwalls = "z"\n[fluid]\ntau = 1.5\n[shear]\nrate = 2e-3\n'
                     '[initial]\nkind = "couette"\n[spheres]\nradius = 3.0\n[fibres]\narrangement = "random"\n'
                     'count = 4\nlengths = [2, 3]\njoints = "bending"\nbending_stiffness = 10.0\n[contacts]\n')
    out = tmp_path / "run"
    assert main(["run", str(scene), "--device", device, "--out", str(out), "--quiet", "--steps", "60",
                 "--set", "run.diagnostics_every=20", "--set", "output.render=false"]) == 0
    summary = json.loads((out / "run.json").read_text())["summary"]
    classes = summary["fibre_lengths"]
    assert [(c["spheres"], c["fibres"]) for c in classes] == [(2, 2), (3, 2)]
    fibres = summary["fibres"]
    for c, members in zip(classes, (fibres[2:], fibres[:2]), strict=True):  # the longest placed first
        assert c["joint_force_mean"] == pytest.approx(np.mean([f["joint_force_mean_time_mean"] for f in members]))
        assert c["psi_mean_deg"] >= 0 and "joint_torque_mean_error" in c
