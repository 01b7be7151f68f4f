"""Spheres coupled through the immersed boundary (METHOD.md §2-3, §7.2, §7.4), CPU device, small radii."""

import numpy as np
import pytest

from warpfibre.apps.validate_spheres import array_drag, fixed_sphere_drag, sphere_in_shear, spinning_sphere
from warpfibre.core.simulation import Simulation
from warpfibre.setup.derive import derive
from warpfibre.setup.scene import SceneError, scene_from_dict


def test_spinning_sphere_torque(device):
    """T = -8 pi mu a^3 Omega: the torque radius is within 3 % of a at a = 4 (2 % is the a = 6 target)."""
    r = spinning_sphere(4.0, 32, device, steps=500, tolerance=0.03)
    assert r.passed, r


def test_fixed_sphere_drag_against_sangani_acrivos(device):
    """Drag on a fixed sphere in a periodic box: the drag radius is within 3 % of a at a = 4."""
    r = fixed_sphere_drag(4.0, 32, device, steps=800, tolerance=0.03)
    assert r.passed, r


def test_the_drag_radius_does_not_depend_on_tau(device):
    """a = 4 in a 24^3 cube at tau = 0.7 and 1.4, the calibrated retraction: both drag radii within 0.5 % of a and of
    each other (the issue's target at a = 4; with the fixed r_d = 0.4 they were 1.6 % apart over that range)."""
    radii = [fixed_sphere_drag(4.0, 24, device, tau=tau).value / 4.0 for tau in (0.7, 1.4)]
    assert radii == pytest.approx([1.0, 1.0], abs=0.005)
    assert abs(radii[0] - radii[1]) < 0.005


def test_scenes_of_one_batch_at_different_tau_keep_one_marker_count_and_their_own_shells(device):
    """The retraction follows each scene's tau; the marker count (structure) is the one at tau = 1 in both."""
    from warpfibre.setup.markers import calibrated_retraction, marker_count
    from warpfibre.setup.scene import Spheres

    scenes = [scene_from_dict({"domain": {"shape": [24, 24, 24]}, "fluid": {"tau": tau},
                               "spheres": {"radius": 4.0, "positions": [[11.5, 11.5, 11.5]]}}) for tau in (0.6, 1.5)]
    sim = Simulation(scenes, device)
    shells = sim.spheres.marker_radius.numpy()
    assert shells == pytest.approx([4.0 - calibrated_retraction(4.0, 0.6), 4.0 - calibrated_retraction(4.0, 1.5)],
                                   abs=1e-6)
    assert sim.spheres.marker_total == 2 * marker_count(Spheres(radius=4.0))
    volumes = sim.spheres.marker_volume.numpy().reshape(2, -1)
    assert volumes[0, 0] < volumes[1, 0]  # the deeper shell of tau = 0.6 carries less volume per marker


def test_a_dense_array_drags_as_the_sangani_acrivos_series_says(device):
    """phi = 0.2 (a = 8 in a 22^3 cube, where Hasimoto's three terms are 55 % high): K within 3 % of the series
    (-0.7 % measured), and the drag radius solved in the dense box within 1 % of a (0.998)."""
    r = array_drag(8.0, 0.2, device, tolerance=0.03)
    assert r.passed, r
    a_h = float(r.note.split("a_h / a = ")[1].split(",")[0])
    assert a_h == pytest.approx(1.0, abs=0.01)


def test_torque_free_sphere_spins_at_half_the_shear_rate(device):
    """Omega = shear rate / 2 within 1 % (a = 3 on the mid-plane between moving walls)."""
    r = sphere_in_shear(3.0, 24, 32, device, steps=2100, tolerance=0.01)
    assert r.passed, r


@pytest.mark.parametrize("internal_fluid", ["integrate", "rigid"])
def test_fluid_plus_sphere_momentum_is_conserved(device, internal_fluid):
    """Periodic box, no external force, a moving and spinning sphere: total momentum is conserved to float32
    round-off (the fluid momentum changes by ~10 % of the total while the sphere slows down)."""
    scene = scene_from_dict({"domain": {"shape": [20, 20, 20]}, "fluid": {"tau": 0.8},
                             "spheres": {"radius": 4.0, "positions": [[9.3, 9.6, 9.5]], "velocity": [0.01, 0.002, 0],
                                         "angular_velocity": [0, 0, 0.001], "internal_fluid": internal_fluid}})
    sim = Simulation(scene, device)

    def total():
        return np.array(sim.diagnostics().momentum) + sim.spheres.momentum()

    p0 = total()
    u0 = sim.spheres.state()["velocity"][0].copy()
    sim.advance(300)
    assert np.linalg.norm(sim.spheres.state()["velocity"][0]) < 0.5 * np.linalg.norm(u0)  # it did slow down
    assert np.linalg.norm(total() - p0) < 1e-5 * np.linalg.norm(p0)


def test_neutrally_buoyant_sphere_is_stable(device):
    """Density ratio 1.0 with the internal-fluid integration: a released sphere slows down smoothly, no blow-up."""
    scene = scene_from_dict({"domain": {"shape": [20, 20, 20]}, "fluid": {"tau": 0.8},
                             "spheres": {"radius": 4.0, "density_ratio": 1.0, "positions": [[9.5, 9.5, 9.5]],
                                         "velocity": [0.01, 0, 0], "angular_velocity": [0, 0.002, 0]}})
    sim = Simulation(scene, device)
    speeds = []
    for _ in range(6):
        sim.advance(50)
        state = sim.spheres.state()
        assert np.all(np.isfinite(state["velocity"])) and np.all(np.isfinite(state["angular_velocity"]))
        speeds.append(np.linalg.norm(state["velocity"][0]))
    assert speeds[-1] < speeds[0] < 0.01
    assert sim.diagnostics().max_speed < 0.02


def test_explicitly_unstable_case_is_stable_with_the_implicit_update(device):
    """A light small sphere spinning freely (rho_s/rho_f = 0.5, a = 3): spin decays, nothing diverges."""
    scene = scene_from_dict({"domain": {"shape": [16, 16, 16]}, "fluid": {"tau": 1.0},
                             "spheres": {"radius": 3.0, "density_ratio": 0.5, "positions": [[7.5, 7.5, 7.5]],
                                         "translation": "free", "angular_velocity": [0, 0, 2e-3]}})
    sim = Simulation(scene, device)
    sim.advance(200)
    w = sim.spheres.state()["angular_velocity"][0]
    assert np.all(np.isfinite(w)) and abs(w[2]) < 2e-3


def test_scene_without_spheres_reads_no_force_field(device):
    sim = Simulation(scene_from_dict({"domain": {"shape": [4, 4, 4]}}), device)
    assert sim.spheres is None and not sim.fluid.has_force_field and sim.fluid.force_field.size == 0


@pytest.mark.parametrize("spheres, domain, key, text", [
    ({"positions": [[10, 10, 10], [14, 10, 10]]}, {}, "spheres.positions[1]", "must not overlap"),
    ({"positions": [[10, 10, 4]]}, {"walls": "z"}, "spheres.positions[0]", "from the walls"),
    ({"positions": [[10, 10, 10]], "density_ratio": 1.0, "internal_fluid": "rigid"}, {}, "spheres.density_ratio",
     "must be > 1"),
    ({"positions": [[10, 10, 10]], "angular_velocity": [0, 0, 0.05]}, {}, "spheres.angular_velocity", "Mach"),
    ({"positions": [[10, 10, 30]]}, {"walls": "z"}, "spheres.positions[0]", "between the walls"),
    ({"arrangement": "random", "count": 500}, {}, "spheres.count", "without overlap"),
    ({"positions": [[10, 20, 10]]}, {"walls": "xy"}, "spheres.positions[0]", "from the walls normal to y"),
    ({"positions": [[10, 10, 19.5]]}, {"walls": "xyz"}, "spheres.positions[0]", "from the walls normal to z"),
])
def test_bad_sphere_layouts_are_refused(spheres, domain, key, text):
    data = {"domain": {"shape": [24, 24, 24], **domain}, "spheres": {"radius": 4.0, **spheres}}
    with pytest.raises(SceneError) as error:
        derive(scene_from_dict(data, "s.toml"))
    assert str(error.value).startswith(f"s.toml: {key} = ") and text in str(error.value)


@pytest.mark.parametrize("radius", [3.0, 4.0, 5.0, 6.0])
def test_a_fibre_of_touching_spheres_is_accepted_at_every_radius(radius):
    """rod_ratio = 1 puts neighbours in contact (gap 0 up to the chain arithmetic's round-off, -1.8e-15 at a = 4):
    accepted at every radius, as is a surface exactly at the wall margin (a + 2 from a wall); a real overlap is still
    refused."""
    n = int(4 * radius + 16)
    data = {"domain": {"shape": [n, n, n], "walls": "z"}, "spheres": {"radius": radius},
            "fibres": {"spheres": 3, "rod_ratio": 1.0, "positions": [[n / 2 + 0.1, n / 2 + 0.3, n / 2 - 0.2]],
                       "directions": [[1.0, 0.7, 0.3]]}}
    centres = derive(scene_from_dict(data)).sphere_centres
    gaps = np.linalg.norm(np.diff(centres, axis=0), axis=1) - 2 * radius
    assert np.all(np.abs(gaps) < 1e-9)
    at_margin = {"domain": {"shape": [n, n, n], "walls": "z"}, "spheres": {"radius": radius,
                                                                          "positions": [[10.0, 10.0, radius + 1.5]]}}
    derive(scene_from_dict(at_margin))
    with pytest.raises(SceneError, match="must not overlap"):
        derive(scene_from_dict({"domain": {"shape": [n, n, n]}, "spheres": {"radius": radius, "positions": [
            [10.0, 10.0, 10.0], [10.0 + 2 * radius - 1e-6, 10.0, 10.0]]}}))


def test_sphere_generators_are_seeded_and_non_overlapping():
    data = {"domain": {"shape": [48, 48, 48]}, "spheres": {"radius": 4.0, "arrangement": "random", "count": 12},
            "run": {"seed": 7}}
    a = derive(scene_from_dict(data)).sphere_centres
    assert a == derive(scene_from_dict(data)).sphere_centres and len(a) == 12
    lattice = derive(scene_from_dict({"domain": {"shape": [48, 48, 48]},
                                      "spheres": {"radius": 4.0, "arrangement": "lattice", "count": 8}}))
    assert len(lattice.sphere_centres) == 8


def test_settling_sphere_reaches_the_stokes_hasimoto_velocity(device):
    """Gravity with buoyancy: (rho_s - rho_f) V g = 6 pi mu a U K(phi) at terminal velocity, within 3 % (a = 4).

    The fully periodic box carries the counter-force that keeps the mixture's momentum zero (derive.counter_force).
    """
    from warpfibre.setup.analytic import hasimoto_drag_factor

    a, box, tau, ratio, g = 4.0, 32, 1.0, 3.0, 2e-6
    scene = scene_from_dict({"domain": {"shape": [box] * 3}, "fluid": {"tau": tau},
                             "spheres": {"radius": a, "density_ratio": ratio, "positions": [[15.5, 15.5, 15.5]],
                                         "gravity": [0, 0, -g]}})
    sim = Simulation(scene, device)
    assert sim.derived.fluid.body_force[2] == pytest.approx((ratio - 1) * 4 / 3 * np.pi * a ** 3 * g / box ** 3)
    sim.advance(1200)
    d = sim.diagnostics()
    relative = sim.spheres.state()["velocity"][0][2] - d.momentum[2] / d.mass
    volume = 4 / 3 * np.pi * a ** 3
    stokes = -(ratio - 1) * volume * g / (6 * np.pi * (tau - 0.5) / 3 * a * hasimoto_drag_factor(volume / box ** 3))
    assert relative / stokes == pytest.approx(1.0, abs=0.03)


def test_peskin_kernel_couples_too(device):
    """The 4-point kernel couples too: its torque radius is within 4 % of a at a = 4 (measured 1.033 a). The wider
    kernel smears the surface further out, and the retraction is calibrated for the Roma kernel."""
    scene = scene_from_dict({"domain": {"shape": [28] * 3}, "fluid": {"tau": 1.0},
                             "spheres": {"radius": 4.0, "delta": "peskin", "positions": [[13.5, 13.5, 13.5]],
                                         "translation": "fixed", "rotation": "prescribed",
                                         "angular_velocity": [1e-3, 0, 0]}})
    sim = Simulation(scene, device)
    sim.advance(400)
    torque = sim.spheres.state()["hydro_torque"][0][0]
    assert torque < 0
    radius = (torque / (-8 * np.pi * (0.5 / 3) * 1e-3)) ** (1 / 3)
    assert radius / 4.0 == pytest.approx(1.0, abs=0.04)


def test_many_spheres_run_and_conserve_momentum(device):
    """40 moving spheres (a = 3, random, seeded) in 40^3: all state finite, total momentum conserved."""
    scene = scene_from_dict({"domain": {"shape": [40] * 3}, "fluid": {"tau": 0.8},
                             "spheres": {"radius": 3.0, "arrangement": "random", "count": 40,
                                         "velocity": [0.005, -0.003, 0.002]}, "run": {"seed": 3}})
    sim = Simulation(scene, device)

    def total():
        return np.array(sim.diagnostics().momentum) + sim.spheres.momentum()

    p0 = total()
    sim.advance(30)
    state = sim.spheres.state()
    assert all(np.all(np.isfinite(v)) for v in state.values())
    assert np.linalg.norm(total() - p0) < 1e-5 * np.linalg.norm(p0)


def test_close_pairs_match_brute_force_with_periodic_images_and_walls():
    """layout.close_pairs: the pairs closer than a gap, against a direct double loop; across a wall axis no
    periodic image counts (two spheres near opposite walls are far apart)."""
    import itertools

    from warpfibre.setup.layout import close_pairs

    rng = np.random.default_rng(3)
    box = np.array([30.0, 30.0, 30.0])
    centres = rng.uniform(0, 30, (300, 3))
    for wall, mask in ((-1, 0), (2, 0b100)):
        expected = []
        for i, j in itertools.combinations(range(len(centres)), 2):
            d = centres[j] - centres[i]
            for axis in range(3):
                if axis != wall:
                    d[axis] -= box[axis] * np.round(d[axis] / box[axis])
            gap = np.linalg.norm(d) - 6.0
            if gap < 1.0:
                expected.append((i, j, gap))
        found = close_pairs(centres, 3.0, box, mask, below=1.0)
        assert [(i, j) for i, j, _ in found] == [(i, j) for i, j, _ in expected]
        assert np.allclose([g for *_, g in found], [g for *_, g in expected])
    near_walls = np.array([[15.0, 15.0, 3.5], [15.0, 15.0, 26.5]])  # 23 apart, 7 through the periodic image
    assert close_pairs(near_walls, 3.0, box, 0b100, below=2.0) == []
    assert len(close_pairs(near_walls, 3.0, box, 0, below=2.0)) == 1


def test_the_neighbour_grid_decides_as_a_brute_force_search_does():
    """Random candidates against random placed centres, periodic and with walls on x and z: the grid's verdict equals
    the minimum-image distance test over every placed centre."""
    from warpfibre.setup.layout import NeighbourGrid

    rng = np.random.default_rng(5)
    box = np.array([30.0, 24.0, 18.0])
    for walls in ((), (0, 2)):
        grid = NeighbourGrid(box, 5.0, walls)
        placed = rng.uniform(-0.5, box - 0.5, (40, 3))
        grid.add(placed)
        candidates = rng.uniform(-0.5, box - 0.5, (500, 3))
        d = placed[None] - candidates[:, None]
        for axis in range(3):
            if axis not in walls:
                d[..., axis] -= box[axis] * np.round(d[..., axis] / box[axis])
        expected = np.linalg.norm(d, axis=-1).min(axis=1) >= 5.0
        assert np.array_equal(grid.clear(candidates), expected)
        assert 50 < expected.sum() < 450  # both verdicts occur


def test_a_volume_fraction_sets_the_count_and_a_dense_suspension_is_placed():
    """spheres.volume_fraction = 0.3 at a = 3 in 64^3 with gap 0.2 (and [contacts]): round(0.3 V / (4/3 pi a^3)) =
    695 spheres, none closer than the gap, printed as sphere_count; fibres.volume_fraction derives the fibre count
    the same way with the spheres per fibre."""
    data = {"domain": {"shape": [64, 64, 64]}, "spheres": {"radius": 3.0, "arrangement": "random",
                                                            "volume_fraction": 0.3, "gap": 0.2}, "contacts": {}}
    scene = scene_from_dict(data)
    d = derive(scene)
    assert scene.spheres.count == round(0.3 * 64 ** 3 / (4 / 3 * np.pi * 27)) == d.numbers["sphere_count"] == 695
    from warpfibre.setup.layout import smallest_gaps

    _, gap = smallest_gaps(d.sphere_centres, 3.0, np.array([64.0, 64.0, 64.0]))
    assert gap >= 0.2
    fibres = scene_from_dict({"domain": {"shape": [48, 48, 48], "walls": "z"}, "spheres": {"radius": 3.0},
                              "fibres": {"arrangement": "random", "volume_fraction": 0.02, "spheres": 4}})
    assert fibres.fibres[0].count == round(0.02 * 48 ** 3 / (4 * 4 / 3 * np.pi * 27))
    assert len(derive(fibres).sphere_centres) == 4 * fibres.fibres[0].count
    again = scene_from_dict({**data, "spheres": {**data["spheres"], "count": 695}})  # as a resumed scene gives it
    assert again.spheres.count == 695


@pytest.mark.parametrize("change, key, text", [
    ({"spheres": {"radius": 3.0, "arrangement": "random", "volume_fraction": 0.1, "count": 12}}, "spheres.count",
     "not both"),
    ({"spheres": {"radius": 3.0, "positions": [[5, 5, 5]], "volume_fraction": 0.1}}, "spheres.volume_fraction",
     "arrangement"),
    ({"spheres": {"radius": 3.0, "arrangement": "random", "volume_fraction": 1e-6}}, "spheres.volume_fraction",
     "at least one"),
    ({"spheres": {"radius": 3.0}, "fibres": {"volume_fraction": 0.05}}, "fibres.volume_fraction", "random"),
    ({"spheres": {"radius": 3.0, "gap": 1.0}, "fibres": {"arrangement": "random", "volume_fraction": 0.2,
                                                          "spheres": 6}},
     "fibres.volume_fraction", "a volume fraction of"),
    ({"spheres": {"radius": 3.0, "arrangement": "random", "volume_fraction": 0.3}}, "spheres.volume_fraction",
     "spheres.gap"),
])
def test_a_volume_fraction_that_cannot_be_had_is_refused_with_what_was_reached(change, key, text):
    with pytest.raises(SceneError) as error:
        derive(scene_from_dict({"domain": {"shape": [40, 40, 40]}, **change}, "s.toml"))
    assert str(error.value).startswith(f"s.toml: {key} = ") and text in str(error.value), str(error.value)
