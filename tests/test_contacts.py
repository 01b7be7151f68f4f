"""Contacts (METHOD.md §5): pair search against brute force, soft-sphere collisions and lubrication without fluid
against analytic laws, the device path against the NumPy reference, and [contacts] in a scene."""


import numpy as np
import pytest

from conftest import fake_checkpoint, roundoff
from warpfibre.apps import validate_contacts as validate
from warpfibre.core.contacts import ContactList
from warpfibre.core.fibres import build_fibres
from warpfibre.core.particles import ADVANCE_ARGUMENTS, granular_update
from warpfibre.runtime import init_warp
from warpfibre.setup.derive import contact_parameters, derive
from warpfibre.setup.layout import straight_chain
from warpfibre.setup.scene import Contacts, SceneError, scene_from_dict

wp = init_warp()

A, RHO = 6.0, 3.0
MASS = RHO * 4 / 3 * np.pi * A ** 3


def brute_force(position, radius, box, gap_range):
    pairs = []
    for i in range(len(position)):
        d = position[i + 1:] - position[i]
        d -= box * np.round(d / box)
        gap = np.linalg.norm(d, axis=1) - radius[i] - radius[i + 1:]
        pairs += [(i, i + 1 + k) for k in np.nonzero(gap < gap_range)[0]]
    return np.array(sorted(pairs), dtype=int).reshape(-1, 2)


@pytest.mark.parametrize("count, box, seed", [(300, (48.0, 40.0, 36.0), 0), (60, (20.0, 20.0, 20.0), 1),
                                              (25, (9.0, 30.0, 12.0), 2)])
def test_pairs_match_brute_force_with_periodic_wrap(device, count, box, seed):
    rng = np.random.default_rng(seed)
    box = np.array(box)
    position = rng.uniform(-0.5, 1.5, (count, 3)) * box  # positions outside the box too: unwrapped fibres
    radius = rng.uniform(1.0, 3.0, count)
    contacts = ContactList(radius, box, gap_range=1.0, device=device, slots=2, cell_slots=1)
    p = wp.array(position, dtype=wp.vec3d, device=device)
    contacts.update(p)
    grew = contacts.check_overflow(p)
    expected = brute_force(position, radius, box, 1.0)
    most = np.bincount(expected.ravel(), minlength=count).max()
    in_cell = np.bincount(contacts.sphere_cell.numpy()).max()
    # two partner slots per sphere and one sphere slot per cell overflowed, and both were grown at once
    assert most > 2 and in_cell > 1 and grew and contacts.grown == 1
    assert int(contacts.most.numpy()[0]) == most and contacts.slots >= most
    assert int(contacts.most_in_cell.numpy()[0]) == in_cell and contacts.cell_slots >= in_cell
    assert np.array_equal(contacts.pair_array(), expected)
    assert np.array_equal(contacts.degree.numpy(), np.bincount(expected.ravel(), minlength=count))
    assert not contacts.check_overflow(p)


def test_the_scenes_of_a_batch_pair_only_among_themselves(device):
    """Three scenes' clouds in one box of coordinates (a batch): each scene has its own cells, so the pairs are the
    brute-force pairs of each scene alone, though the clouds overlap each other everywhere."""
    rng = np.random.default_rng(3)
    box, count, scenes = np.array([30.0, 24.0, 27.0]), 120, 3
    position = rng.uniform(0.0, 1.0, (count, 3)) * box
    radius = rng.uniform(1.0, 2.0, count)
    scene = np.repeat(np.arange(scenes), count // scenes)
    contacts = ContactList(radius, box, gap_range=1.0, device=device, scene_index=scene)
    p = wp.array(position, dtype=wp.vec3d, device=device)
    contacts.update(p)
    contacts.check_overflow(p)
    expected = brute_force(position, radius, box, 1.0)
    across = scene[expected[:, 0]] != scene[expected[:, 1]]
    assert across.sum() > 20  # the clouds overlap: one cell list would list these pairs
    assert np.array_equal(contacts.pair_array(), expected[~across])
    assert contacts.sphere_cell.numpy().max() >= 2 * int(np.prod(contacts.cells))  # the third scene's own cells


def test_no_pairs_when_far_apart(device):
    position = np.array([[2.0, 2.0, 2.0], [12.0, 12.0, 12.0]])
    contacts = ContactList(np.array([1.0, 1.0]), (24.0, 24.0, 24.0), gap_range=1.0, device=device)
    contacts.update(wp.array(position, dtype=wp.vec3d, device=device))
    assert len(contacts.pair_array()) == 0


def test_no_pairs_across_walls(device):
    """Spheres touching opposite walls of a z-walled box are periodic images of a close pair, not a pair."""
    position = np.array([[5.0, 5.0, 1.0], [5.0, 5.0, 22.5], [5.0, 11.5, 22.5]])
    radius = np.full(3, 3.0)
    for walls, expected in ((0, [[0, 1], [0, 2], [1, 2]]), (0b100, [[1, 2]])):
        contacts = ContactList(radius, (24.0, 24.0, 24.0), gap_range=1.0, device=device, walls=walls)
        contacts.update(wp.array(position, dtype=wp.vec3d, device=device))
        assert contacts.pair_array().tolist() == expected


def params(**keys):
    """Contact parameters for a = 6, rho_p = 3 (viscosity 1/6 unless given; v_max 0.01 unless given)."""
    viscosity = keys.pop("viscosity", 1.0 / 6.0)
    v_max = keys.pop("v_max", 0.01)
    return contact_parameters(Contacts(**keys), A, MASS, viscosity, v_max)


@pytest.mark.parametrize("v_max, stiffness, contact_time, substeps", [(0.005, 4.2e2, 5.7, 4), (0.01, 1.7e3, 2.8, 8),
                                                                      (0.02, 6.7e3, 1.4, 15)])
def test_stiffness_and_substeps_follow_the_method_table(v_max, stiffness, contact_time, substeps):
    """k_r = m* (v_max / (h_r / 2))^2, t_c = pi sqrt(m* / k_r), dt_s <= t_c / 20 (METHOD.md §5.3 table)."""
    p = params(v_max=v_max)
    assert p.stiffness == pytest.approx(stiffness, rel=0.03)  # the table gives two digits
    assert p.contact_time == pytest.approx(contact_time, rel=0.02)
    assert p.substeps == substeps


def advance(update, arrays, dt=1.0):
    update.advance(*[arrays[k] for k in ADVANCE_ARGUMENTS], dt=dt)


@pytest.mark.parametrize("substeps, tolerance", [(None, 3e-3), (32, 3e-4)])
def test_head_on_collision_is_elastic_and_penetrates_as_the_spring_law_says(device, substeps, tolerance):
    """Repulsion alone: restitution 1 (to O(dt_s^2): 3e-3 at the derived dt_s = t_c / 22.6, 3e-4 at 4x finer),
    momentum exact, smallest gap h_r - v_n sqrt(m*/k_r) = h_r / 2 at v_n = v_max (METHOD.md §5.3)."""
    result = validate.head_on_collision(device, substeps=substeps, tolerance=tolerance)
    s = result.samples
    assert result.passed and abs(result.value - 1.0) < tolerance
    assert s["momentum"] == pytest.approx(0.0, abs=1e-12)
    assert s["predicted_gap"] == pytest.approx(0.5 * s["repulsion_range"], rel=1e-12)
    assert s["smallest_gap"] == pytest.approx(s["predicted_gap"], rel=0.02)


@pytest.mark.parametrize("restitution", [0.2, 0.5, 0.9])
@pytest.mark.parametrize("wall", [False, True], ids=["pair", "wall"])
def test_a_set_restitution_is_what_a_collision_leaves(device, restitution, wall):
    """contacts.restitution = e: the repulsion's dashpot (trapezoidal in the sub-step) leaves a head-on pair, or a
    sphere hitting a wall, at e times its approach speed within 1 % (2 % at e = 0.2; measured +1.0, +0.7, -0.1, +0.1,
    +0.03, 0.00 % at the t_c / 160 sub-steps a damped contact takes), never overlapping; the NumPy path gives the same
    to round-off."""
    r = validate.inelastic_collision(device, restitution, wall=wall, tolerance=0.02 if restitution < 0.3 else 0.01)
    assert r.passed, r.note
    if wall:
        host = validate.inelastic_collision(device, restitution, wall=True, solver="host")
        assert host.value == pytest.approx(r.value, abs=1e-12)


def test_the_dashpot_needs_more_substeps_and_leaves_the_elastic_contact_as_it_was():
    """e < 1 takes t_c / 160 sub-steps (its entry impulse is O(dt_s)), e = 1 keeps t_c / 20 and no dashpot; the
    damping ratio is -ln e / sqrt(pi^2 + ln^2 e)."""
    elastic, damped = params(), params(restitution=0.5)
    assert elastic.damping_ratio == 0.0 and damped.damping_ratio == pytest.approx(0.2155, abs=1e-4)
    assert damped.substeps >= 8 * elastic.substeps - 7 and damped.stiffness == elastic.stiffness


def test_dense_cloud_collides_elastically(device):
    """27 spheres at volume fraction 0.33 in a periodic box, random velocities, repulsion only: over 100+
    collisions the energy (validate.cloud_collisions) stays within 0.1 %, no pair ever overlaps, momentum holds."""
    result = validate.cloud_collisions(device, steps=2800, tolerance=1e-3)
    assert result.samples["collisions"] >= 100
    assert abs(result.value - 1.0) < 1e-3 and result.passed
    assert result.samples["smallest_gap"] > 0.0
    assert result.samples["momentum_drift"] < 1e-10


def test_approach_speeds_match_the_pair_law_without_overlap(device):
    """Lubrication + repulsion (nu = 0.0048, k_r for v_max = 0.05): a slow approach stopped by lubrication and a
    fast one stopped by the repulsion reach the smallest gap of the pair ODE to 1 %, never overlapping."""
    for speed, steps in ((1e-3, 150), (5e-2, 20)):
        result = validate.contact_approach(device, speed, steps, tolerance=0.01)
        assert result.passed and result.value > 0.0, result.note


def squeeze(device, force, h0, substeps, steps, p, mass=MASS, speed=0.0, quiet=None):
    """Two spheres pushed together by +-force (or approaching at +-speed/2), no fluid: gaps over time (quiet: the
    sub-steps of a step without an engaged pair, ParticleUpdate's quiet_substeps)."""
    x = np.array([[20.0, 20.0, 20.0], [20.0 + 2 * A + h0, 20.0, 20.0]])
    v = np.array([[0.5 * speed, 0.0, 0.0], [-0.5 * speed, 0.0, 0.0]])
    update, arrays = granular_update(x, np.full(2, A), np.full(2, mass), (64.0, 40.0, 40.0), p, device, substeps,
                                     velocity=v, quiet_substeps=quiet)
    arrays["load_force"].assign(np.array([[force, 0.0, 0.0], [-force, 0.0, 0.0]]))
    gaps, speeds = [], []
    for _ in range(steps):
        advance(update, arrays)
        x, u = arrays["position"].numpy(), arrays["velocity"].numpy()
        gaps.append(x[1, 0] - x[0, 0] - 2 * A)
        speeds.append(u[0, 0] - u[1, 0])
    return np.array(gaps), np.array(speeds)


def test_squeeze_film_under_a_constant_force_follows_the_lubrication_law(device):
    """Lubrication alone, a light pair (zeta dt_s / m* up to 1e4: inertia negligible, and a test of the implicit
    update's stability) pushed by F: t(h) = (6 pi mu a*^2 / F) [ln(h0/h) - (h0 - h)/h_c] to 1 %; below h_min the
    approach speed is the saturated F / zeta(h_min) and the velocities stay finite."""
    p = params(repulsion=False)
    force, h0, light = 0.2, 0.9, 1.0
    prefactor = 6 * np.pi * p.viscosity * (A / 2) ** 2
    gaps, speeds = squeeze(device, force, h0, 4, 1000, p, mass=light)
    time = np.arange(1, len(gaps) + 1)
    for h in (0.5, 0.1, 0.02, 0.005):
        t_sim = np.interp(-h, -gaps, time)
        t_law = prefactor / force * (np.log(h0 / h) - (h0 - h) / p.cutoff)
        assert t_sim == pytest.approx(t_law, rel=0.01), h
    saturated = gaps < p.saturation_gap
    assert saturated.sum() > 5 and np.all(np.isfinite(speeds))
    zeta_max = prefactor * (1 / p.saturation_gap - 1 / p.cutoff)
    assert speeds[saturated][1:] == pytest.approx(force / zeta_max, rel=1e-6)


def test_inertial_approach_slows_as_the_lubrication_law_says(device):
    """Lubrication alone, a = 6, rho_p = 3, nu = 0.0048 (the paper's), approach at 1e-3, no load: m* dv/dh =
    zeta(h) gives v(h) = V - (6 pi mu a*^2 / m*) [ln(h_c/h) - 1 + h/h_c] (METHOD.md §5.2), to 1 %."""
    p = params(repulsion=False, viscosity=0.0048)
    speed = 1e-3
    gaps, speeds = squeeze(device, 0.0, 0.99, 2, 1800, p, speed=speed)
    rate = 6 * np.pi * p.viscosity * (A / 2) ** 2 / p.reduced_mass
    for h in (0.5, 0.2, 0.1):
        law = speed - rate * (np.log(p.cutoff / h) - 1 + h / p.cutoff)
        assert np.interp(-h, -gaps, speeds) == pytest.approx(law, rel=0.01), h
    assert gaps.min() > 0.0


def mixed_system():
    """Two bent fibres of 3 spheres (one flexible, one bending), close to each other, and three free spheres."""
    rng = np.random.default_rng(8)
    a1 = straight_chain([30.0, 30.0, 30.0], [1.0, 0.0, 0.0], 3, 1.2 * A, bend_angle=0.4, bend_axis=[0, 0, 1])
    a2 = straight_chain([30.0, 30.0 + 2 * A + 0.3, 30.0], [1.0, 0.0, 0.0], 3, 1.2 * A, bend_angle=0.4,
                        bend_axis=[0, 0, 1])
    free = [a1[0][0] + [0.0, 0.0, 2 * A + 0.2], a2[0][2] + [0.0, 0.0, -2 * A - 0.5], [5.0, 5.0, 5.0]]
    chains = [a1, a2] + [(np.array(c)[None, :], np.empty((0, 3))) for c in free]
    fibres = build_fibres(chains, ["flexible", "bending", "flexible", "flexible", "flexible"], [0, 150.0, 0, 0, 0],
                          [1.2 * A] * 5)
    x = np.concatenate([c for c, _ in chains])
    v = rng.normal(0.0, 0.004, x.shape)
    return fibres, x, v, rng


@pytest.mark.parametrize("projection", [True, False], ids=["projected", "not-projected"])
def test_device_and_host_paths_agree(device, projection):
    """Fibres and free spheres with lubrication and repulsion and random loads: the device path (one block for the
    whole step) and the NumPy path (advance_chains with contact_forces) agree to round-off, with and without the
    position projection after every sub-step."""
    fibres, x, v, rng = mixed_system()
    p = params(v_max=0.02)
    radius, mass = np.full(len(x), A), np.full(len(x), MASS)
    runs = {}
    loads = rng.normal(0.0, 0.02, (6, len(x), 3))
    for solver in ("device", "host"):
        update, arrays = granular_update(x, radius, mass, (60.0, 60.0, 60.0), p, device, p.substeps, solver=solver,
                                         velocity=v, fibres=fibres, projection=projection)
        for k, load in enumerate(loads):
            arrays["load_force"].assign(load)
            advance(update, arrays)
            if k == 0 and solver == "device":  # the last sub-step's contact forces
                assert np.abs(update.contacts.contact_force.numpy()).max() > 1e-3  # lubrication acts
        runs[solver] = ({k: arrays[k].numpy() for k in ("position", "velocity", "orientation")},
                        update.step_result())
    (dev, dev_joints), (host, host_joints) = runs["device"], runs["host"]
    assert np.abs(dev["position"] - host["position"]).max() < 1e-10
    assert np.abs(dev["velocity"] - host["velocity"]).max() < 1e-13
    assert np.abs(dev["orientation"] - host["orientation"]).max() < 1e-12
    assert np.abs(dev_joints.joint_force[fibres.active] - host_joints.joint_force[fibres.active]).max() < 1e-10


def test_adaptive_substeps_per_step_agree_with_the_host_reference(device):
    """The adaptive sub-steps: a step with a pair within the engage gap runs the repulsion's 15 sub-steps, any other
    3. Fibres, free spheres, one pair receding out of the engage gap and one approaching into it (engaged, quiet,
    engaged steps): the device's one-block kernel plans the same counts as the NumPy reference and follows it to
    round-off."""
    from dataclasses import replace

    fibres, x, v, rng = mixed_system()
    x[7] = x[5] + [0.0, 0.0, -2 * A - 0.1]  # free sphere 7 below the second fibre's end, receding
    v[7] = [0.0, 0.0, -0.05]
    v[6] = [0.0, 0.0, -0.03]  # free sphere 6 approaches the first fibre's head from a gap of 0.2
    p = replace(params(v_max=0.02), rebuild_every=8, adaptive=True)
    radius, mass = np.full(len(x), A), np.full(len(x), MASS)
    loads = rng.normal(0.0, 0.02, (8, len(x), 3))
    runs = {}
    for solver in ("device", "host"):
        update, arrays = granular_update(x, radius, mass, (60.0, 60.0, 60.0), p, device, p.substeps,
                                         solver=solver, velocity=v, fibres=fibres, quiet_substeps=3)
        planned = []
        for load in loads:
            arrays["load_force"].assign(load)
            advance(update, arrays)
            if solver == "device":
                planned.append(int(update.contacts.schedule.numpy()[0]))
        runs[solver] = {k: arrays[k].numpy() for k in ("position", "velocity", "orientation")}, planned
    (dev, planned), (host, _) = runs["device"], runs["host"]
    assert planned[:4] == [15, 3, 3, 15]  # engaged, then quiet once sphere 7 left, engaged once sphere 6 came
    assert np.abs(dev["position"] - host["position"]).max() < 1e-10
    assert np.abs(dev["velocity"] - host["velocity"]).max() < 1e-13
    assert np.abs(dev["orientation"] - host["orientation"]).max() < 1e-12


def test_lubrication_never_adds_energy_to_a_stiff_cloud(device):
    """The implicit lubrication's unconditional stability (warpfibre.core.contacts; validate_stability.
    stiff_lubricated_cloud): 27 light spheres (M = 1) on a periodic cubic lattice 0.2 apart, random velocities,
    lubrication alone at nu = 1/6 with the adaptive sub-steps: zeta dt / m* is ~10^2 at the start (an explicit force
    would blow up), yet the kinetic energy falls at every step, through quiet steps (3 sub-steps) and engaged ones
    (8)."""
    from warpfibre.apps.validate_stability import stiff_lubricated_cloud

    p = params(repulsion=False)
    zeta = 6 * np.pi * p.viscosity * (A / 2) ** 2 * (1 / 0.2 - 1 / p.cutoff)
    assert zeta * 1.0 / 0.5 > 50  # m* = 1/2
    result = stiff_lubricated_cloud(device)
    energy, planned = result.samples["energy"], result.samples["substeps_ran"]
    assert result.passed and len(energy) == 61
    assert np.all(np.diff(energy) < 0.0) and energy[-1] < 0.5 * energy[0]
    assert {3, 8} <= set(planned)


def test_adaptive_substeps_follow_the_engage_gap_of_the_study_scene():
    """The study's scene: the repulsion needs 15 sub-steps (v_max = 0.02), the fibres alone 1; a step takes the 15
    only when a pair is within h_r + skin / K of contact (K = 4 at v = 0.1); adaptive_substeps = false runs 15
    always, the fibres with them."""
    from warpfibre.setup.scene import load_scene, scenario_path

    scene = load_scene(scenario_path("fibre_turbulence"), ["initial.kind=random"])
    d = derive(scene)
    c = d.contacts
    assert (d.substeps, d.quiet_substeps, c.rebuild_every) == (15, 1, 4) and c.adaptive
    assert c.engage_gap == pytest.approx(3e-3 * scene.spheres.radius + 1.0 / 4)
    assert d.numbers["quiet_substeps"] == 1 and [f.substeps for f in d.fibres] == [1]
    fixed = derive(load_scene(scenario_path("fibre_turbulence"), ["initial.kind=random",
                                                                  "contacts.adaptive_substeps=false"]))
    assert (fixed.substeps, fixed.quiet_substeps, [f.substeps for f in fixed.fibres]) == (15, 15, [15])


@pytest.mark.parametrize("solver", ["device", "host"])
def test_adaptive_substeps_resolve_a_collision_as_the_fixed_count_does(device, solver):
    """Head-on at v_n = v_max = 0.02 from a gap of 0.6, repulsion only (15 sub-steps, quiet steps 1, engage gap
    h_r + 1/8): the steps far from contact run 1 sub-step, those near it 15, and the collision comes out as with 15
    sub-steps throughout (restitution 1 to 3e-3; the state to round-off, since the quiet steps are free flight)."""
    from dataclasses import replace

    p = replace(params(v_max=0.02, lubrication=False), rebuild_every=8)
    n, speed = p.substeps, 0.02
    x = np.array([[20.0, 20.0, 20.0], [20.0 + 2 * A + 0.6, 20.0, 20.0]])
    v = np.array([[0.5 * speed, 0.0, 0.0], [-0.5 * speed, 0.0, 0.0]])
    runs = {}
    for quiet in (1, n):
        update, arrays = granular_update(x, np.full(2, A), np.full(2, MASS), (64.0, 40.0, 40.0), p, device, n,
                                         solver=solver, velocity=v, quiet_substeps=quiet)
        planned, gaps = [], []
        for _ in range(60):
            position = arrays["position"].numpy()
            gaps.append(position[1, 0] - position[0, 0] - 2 * A)
            advance(update, arrays)
            if solver == "device":
                planned.append(int(update.contacts.schedule.numpy()[0]))
        runs[quiet] = arrays["velocity"].numpy(), arrays["position"].numpy(), planned, np.array(gaps)
    (v_adaptive, x_adaptive, planned, gaps), (v_fixed, x_fixed, _, _) = runs[1], runs[n]
    restitution = (v_adaptive[1, 0] - v_adaptive[0, 0]) / speed
    assert abs(restitution - 1.0) < 3e-3
    assert np.abs(v_adaptive - v_fixed).max() < 1e-12 and np.abs(x_adaptive - x_fixed).max() < 1e-10
    if solver == "device":
        near = gaps < p.engage_gap
        assert near.any() and (~near).sum() > 20  # both kinds of step were taken
        assert np.array_equal(np.array(planned), np.where(near, n, 1))


def test_listed_pairs_in_the_skin_feel_nothing_until_they_come_into_range(device):
    """A pair listed only through the skin (h_c < h < h_c + skin) gets no force; the forces use the current
    positions every sub-step, so once it moves into range within the same list (no rebuild: step 1 of 8) it does."""
    from dataclasses import replace

    p = replace(params(), rebuild_every=8)
    x = np.array([[20.0, 20.0, 20.0], [20.0 + 2 * A + p.cutoff + 0.3, 20.0, 20.0]])
    update, arrays = granular_update(x, np.full(2, A), np.full(2, MASS), (64.0, 40.0, 40.0), p, device, 1,
                                     velocity=np.array([[1e-6, 0.0, 0.0], [-1e-6, 0.0, 0.0]]))
    state = [arrays[k] for k in ADVANCE_ARGUMENTS]
    forces = update.contacts
    update.advance(*state, dt=1e-3, step=0)  # builds the list: the contact force of its one sub-step lands in it
    assert forces.pairs.pair_array().tolist() == [[0, 1]]
    assert np.all(forces.contact_force.numpy() == 0.0)
    arrays["position"].assign(x + [[0.2, 0, 0], [-0.2, 0, 0]])  # now h = h_c - 0.1, same list
    update.advance(*state, dt=1e-3, step=1)
    f = forces.contact_force.numpy()
    assert f[0, 0] < 0.0 and f[1, 0] == pytest.approx(-f[0, 0], rel=1e-12)


def two_sphere_scene(contacts: dict | None, gap: float = 0.3, **spheres):
    a = 3.0
    data = {"domain": {"shape": [32, 24, 24]}, "fluid": {"tau": 0.8},
            "spheres": {"radius": a, "positions": [[12.0, 12.0, 12.0], [12.0 + 2 * a + gap, 12.0, 12.0]],
                        **spheres}}
    if contacts is not None:
        data["contacts"] = contacts
    return data


def drive_together(sim, chunks: int, steps: int):
    """Send the two spheres of two_sphere_scene at each other (0.015 each) and advance chunks x steps; return the
    smallest surface gap seen at the chunk ends and the final positions."""
    sim.spheres.velocity.assign(np.array([[0.015, 0.0, 0.0], [-0.015, 0.0, 0.0]]))
    smallest = np.inf
    for _ in range(chunks):
        sim.advance(steps)
        x = sim.spheres.state()["position"]
        smallest = min(smallest, np.linalg.norm(x[1] - x[0]) - 6.0)
    return smallest, x


def test_scene_with_contacts_keeps_spheres_apart_in_fluid(device):
    """Two free spheres driven into each other in fluid: without [contacts] they overlap, with it they do not;
    the scene without [contacts] builds no contact code."""
    from warpfibre.core.simulation import Simulation, UnstableRunError

    gaps = {}
    for contacts in (None, {"max_approach_speed": 0.03}):
        data = two_sphere_scene(contacts, density_ratio=50.0)  # heavy: the fluid barely slows them
        sim = Simulation(scene_from_dict(data, "test"), device)
        smallest, _ = drive_together(sim, 12, 5)
        if contacts is None:  # the health check stops a run whose spheres overlap (issue #9)
            with pytest.raises(UnstableRunError, match="overlap by .* add a \\[contacts\\] section"):
                sim.check_health(sim.diagnostics())
        else:
            sim.check_health(sim.diagnostics())
        gaps[contacts is None] = smallest
        if contacts is None:
            assert sim.spheres.particles is None
        else:
            assert sim.spheres.particles.contacts is not None and sim.derived.numbers["contact_substeps"] >= 8
    assert gaps[True] < 0.0 < gaps[False]


@pytest.mark.parametrize("skin, speed, interval", [(1.0, 0.1, 4), (1.0, 0.02, 8), (0.5, 0.1, 2), (0.5, 0.2, 1),
                                                   (0.25, 0.01, 8)])
def test_pair_list_interval_keeps_the_shrink_of_a_gap_within_the_skin(skin, speed, interval):
    from warpfibre.setup.derive import pair_list_interval

    k = pair_list_interval(skin, speed)
    assert k == interval and 2 * speed * k < skin and (k == 8 or 2 * speed * 2 * k >= skin)


def test_pair_list_every_few_steps_gives_the_same_collision(device, tmp_path):
    """Two spheres colliding in fluid, first out of the pair list's range, with the list rebuilt every K = 8 steps
    (the derived interval) and every step: the same trajectory to round-off, with one rebuild per K steps; a
    checkpoint loaded mid-interval rebuilds the list at its first step."""
    from warpfibre.core.simulation import Simulation
    from warpfibre.io.checkpoint import load_checkpoint, write_checkpoint

    data = two_sphere_scene({"max_approach_speed": 0.03}, gap=3.0, density_ratio=50.0)
    runs = {}
    for every in (None, 1):
        sim = Simulation(scene_from_dict(data, "test"), device)
        particles = sim.spheres.particles
        if every is not None:
            particles.rebuild_every = every
        rebuilds = []
        update = particles.contacts.update
        particles.contacts.update = lambda position, update=update: rebuilds.append(sim.step_index) or update(
            position)
        smallest, x = drive_together(sim, 12, 10)
        runs[every] = x, rebuilds, sim, smallest
    (x_k, rebuilds_k, sim_k, smallest), (x_1, rebuilds_1, _, _) = runs[None], runs[1]
    assert sim_k.derived.contacts.rebuild_every == 8 and sim_k.graph_steps % 8 == 0
    if device == "cpu":  # on a GPU the steps replay as a captured graph, which the Python hook does not see
        assert rebuilds_k == list(range(0, 120, 8)) and rebuilds_1 == list(range(120))
    assert 0.0 < smallest < 0.5  # the pair entered the list at a rebuild, then the lubrication range
    assert np.abs(x_k - x_1).max() < roundoff(device, 1e-12, 1e-6)
    sim_k.advance(3)
    write_checkpoint(sim_k.view(0), tmp_path)
    fresh = Simulation(scene_from_dict(data, "test"), device)
    load_checkpoint(fresh.view(0), tmp_path)
    seen = []
    update = fresh.spheres.particles.contacts.update
    fresh.spheres.particles.contacts.update = lambda position: seen.append(fresh.step_index) or update(position)
    fresh.advance(6)
    if device == "cpu":
        assert seen == [123, 128]


def test_fibre_scene_without_contacts_has_none(device):
    from warpfibre.core.simulation import Simulation

    data = {"domain": {"shape": [40, 24, 24]}, "spheres": {"radius": 3.0},
            "fibres": {"count": 1, "spheres": 3, "positions": [[20.0, 12.0, 12.0]]}}
    sim = Simulation(scene_from_dict(data, "test"), device)
    assert sim.spheres.particles.contacts is None and sim.derived.contacts is None


@pytest.mark.parametrize("change, key", [
    (lambda d: d.pop("spheres"), "contacts"),
    (lambda d: d["contacts"].update(saturation=0.5), "contacts.saturation"),
    (lambda d: d["contacts"].update(stiffness=10.0), "contacts.stiffness"),
    (lambda d: d["contacts"].update(skin=0.01) or d["spheres"].update(velocity=[0.01, 0.0, 0.0]), "contacts.skin"),
    (lambda d: d["contacts"].update(cutoff=-1.0), "contacts.cutoff"),
    (lambda d: d["contacts"].update(restitution=0.0), "contacts.restitution"),
    (lambda d: d["contacts"].update(restitution=1.2), "contacts.restitution"),
    (lambda d: d["spheres"].update(translation="fixed"), "spheres.translation"),
    (lambda d: d["contacts"].update(quiet_forces="hold"), "contacts.quiet_forces"),
])
def test_bad_contact_input_is_refused_naming_the_key(change, key):
    data = two_sphere_scene({})
    change(data)
    with pytest.raises(SceneError) as error:
        derive(scene_from_dict(data, "test"))
    assert error.value.key == key


def test_contact_stiffness_does_not_depend_on_how_turbulence_starts(tmp_path):
    """The repulsion is sized by the largest expected speed, the turbulence's included: a random start and a
    spin-up's checkpoint give the same contact parameters (they once differed, 0.1 against 0.01)."""
    fake_checkpoint(tmp_path / "checkpoint.h5", shape=(48, 48, 48))  # its lattice is checked before the run
    base = {"domain": {"shape": [48, 48, 48]}, "turbulence": {"rms_velocity": 0.02, "radius_over_eta": 4.0,
                                                              "reynolds_rms": 12.0, "length": 3.0},
            "spheres": {"radius": 3.0}, "fibres": {"count": 1, "spheres": 2, "positions": [[23.5, 23.5, 23.5]]},
            "contacts": {}}
    starts = [{"kind": "random", "wavenumber": 3}, {"kind": "checkpoint", "file": str(tmp_path)}]
    params = [derive(scene_from_dict({**base, "initial": start})).contacts for start in starts]
    assert params[0] == params[1]
    assert params[0].max_approach_speed == pytest.approx(5 * 0.02)
