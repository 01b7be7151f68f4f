"""Contact friction (contacts.friction): oblique impacts against the rigid-body impulse law (Chung & Ooi 2011), the
device path against the NumPy reference, conservation across an impact, the tangential springs kept across
rebuilds and growth of the pair lists, and bad input refused."""

from dataclasses import replace

import numpy as np
import pytest

from warpfibre.apps import validate_contacts as validate
from warpfibre.core.contacts import ContactForces
from warpfibre.core.fibres import build_fibres
from warpfibre.core.particles import ADVANCE_ARGUMENTS, granular_update
from warpfibre.runtime import init_warp
from warpfibre.setup.derive import derive
from warpfibre.setup.layout import straight_chain
from warpfibre.setup.scene import SceneError, scene_from_dict

wp = init_warp()

A = validate.CONTACT_RADIUS


def frictional(mu: float = 0.3, restitution: float = 0.9, v_max: float = 0.02):
    p, mass = validate._contact_params(lubrication=True, restitution=restitution, v_max=v_max)
    return replace(p, friction=mu, tangential_stiffness=2.0 / 7.0 * p.stiffness), mass


@pytest.mark.parametrize("ratio, restitution", [(2.0, 1.0), (4.0, 0.9)])
def test_gross_sliding_drops_the_slip_by_the_impulse_law(device, ratio, restitution):
    """Sliding throughout the impact, the slip velocity of two equal spheres drops by (7/2) mu_f (1 + e) v_n (e the
    restitution the impact leaves) to 1 % (measured within 0.06 % at e = 1, 0.01 % at e = 0.9)."""
    result = validate.oblique_impact(device, ratio, restitution=restitution)
    assert result.passed, result.note
    assert abs(result.error) < 2e-3


def test_a_sticking_impact_drops_less_and_a_frictionless_one_not_at_all(device):
    """Below the transition the contact sticks for part of the impact: the drop is under the sliding law's (0.951 of
    it at half the transition ratio, e = 0.9); with mu_f = 0 the slip does not change (2 parts in 10^4 of it do
    as the line of centres turns while the pair slides past)."""
    stick = validate.oblique_impact(device, 0.5, restitution=0.9)
    assert stick.passed and 0.9 < stick.value < 0.99, stick.note
    p, mass = validate._contact_params(lubrication=False, restitution=0.9, v_max=0.1)
    run = validate.oblique_run(device, p, mass, 0.01, 0.02)
    # (2e-4 of it from the normal force turning with the line of centres while the pair slides past, v_t t_c / 2a)
    assert run["slip"] == pytest.approx(0.02, rel=5e-4)


def test_an_impact_conserves_momentum_and_angular_momentum(device):
    p, mass = validate._contact_params(lubrication=False, restitution=0.5, v_max=0.1)
    p = replace(p, friction=0.3, tangential_stiffness=2.0 / 7.0 * p.stiffness)
    v_n, v_t = 0.01, 0.05
    x = np.array([[20.0, 20.0, 20.0], [20.0 + 2 * A + p.repulsion_range, 20.0, 20.0]])
    u = np.array([[0.5 * v_n, 0.5 * v_t, 0.0], [-0.5 * v_n, -0.5 * v_t, 0.0]])
    before = mass * np.cross(x, u).sum(axis=0)[2]
    run = validate.oblique_run(device, p, mass, v_n, v_t)
    assert np.abs(run["momentum"]).max() < 1e-12
    assert run["angular_momentum"] == pytest.approx(before, rel=1e-12)
    assert abs(run["slip"] - v_t) > 1e-3  # the friction acted


def pressed_system():
    """A bent flexible fibre of three spheres and four free spheres, pairs inside the repulsion range with sliding
    and spinning surfaces."""
    chain = straight_chain([30.0, 30.0, 30.0], [1.0, 0.0, 0.0], 3, 1.2 * A, bend_angle=0.3, bend_axis=[0, 0, 1])
    h = 0.01
    free = [chain[0][0] + [0.0, 2 * A + h, 0.0], chain[0][2] + [0.0, 0.0, -2 * A - h],
            chain[0][2] + [0.0, 0.0, -4 * A - 2 * h], [8.0, 8.0, 8.0]]
    chains = [chain] + [(np.array(c)[None, :], np.empty((0, 3))) for c in free]
    fibres = build_fibres(chains, ["flexible"] * 5, [0.0] * 5, [1.2 * A] * 5)
    return fibres, np.concatenate([c for c, _ in chains])


def test_device_and_host_paths_agree_with_friction(device):
    """Sliding, spinning pairs pressed into contact, with lubrication, a dashpot and random loads, over eight steps: the
    one-block device step and the NumPy reference (friction_loads with its spring history) agree to round-off in
    position, velocity and angular velocity."""
    fibres, x = pressed_system()
    p, mass1 = frictional()
    radius, mass = np.full(len(x), A), np.full(len(x), mass1)
    rng = np.random.default_rng(5)
    v = rng.normal(0.0, 0.004, x.shape)
    omega = rng.normal(0.0, 0.002, x.shape)
    loads = rng.normal(0.0, 0.5, (8, len(x), 3))
    loads[:, 3, 1] -= 30.0  # the free spheres pressed onto the fibre (k_r h_r = 120): the contacts last
    loads[:, 4:6, 2] += 30.0
    runs, torques = {}, []
    for solver in ("device", "host"):
        update, arrays = granular_update(x, radius, mass, (60.0, 60.0, 60.0), p, device, p.substeps, solver=solver,
                                         velocity=v, fibres=fibres)
        arrays["angular_velocity"].assign(omega)
        for load in loads:
            arrays["load_force"].assign(load)
            update.advance(*[arrays[k] for k in ADVANCE_ARGUMENTS], dt=1.0)
            if solver == "device":
                torques.append(np.abs(update.contacts.torque.numpy()).max())
        runs[solver] = {k: arrays[k].numpy() for k in ("position", "velocity", "angular_velocity")}
    assert min(torques) > 1e-6  # the friction acted in every step
    for k, tolerance in (("position", 1e-10), ("velocity", 1e-12), ("angular_velocity", 1e-12)):
        assert np.abs(runs["device"][k] - runs["host"][k]).max() < tolerance, k


def test_springs_follow_their_pairs_across_rebuilds_and_growth(device):
    """The tangential spring of a pair stays with that pair when a rebuild lists the partners in another order
    (kernels.contact.carry_springs) and when the partner slots grow (host remap); a pair new to the list starts
    without one."""
    p, _ = frictional()
    h = 0.5 * p.repulsion_range
    position = np.array([[20.0, 20.0, 20.0], [20.0 + 2 * A + h, 20.0, 20.0], [20.0, 20.0 + 2 * A + h, 20.0],
                         [20.0, 20.0, 20.0 + 2 * A + h]])
    forces = ContactForces(p, np.full(4, A), np.full(3, 60.0), 0, device, slots=2)
    x = wp.array(position, dtype=wp.vec3d, device=device)
    forces.update(x)
    lst = forces.pairs

    def code(i, j):
        return [float(i), float(j), 1.0]

    def set_codes(skip=()):
        partner, degree = lst.partner.numpy(), lst.degree.numpy()
        spring = np.zeros((len(partner), 3))
        for i in range(4):
            for k in range(degree[i]):
                if (i, int(partner[i * lst.slots + k])) not in skip:
                    spring[i * lst.slots + k] = code(i, partner[i * lst.slots + k])
        forces.spring.assign(spring)

    def springs():
        partner, degree, spring = lst.partner.numpy(), lst.degree.numpy(), forces.spring.numpy()
        return {(i, int(partner[i * lst.slots + k])): tuple(spring[i * lst.slots + k])
                for i in range(4) for k in range(degree[i])}

    set_codes()
    listed = set(springs())
    assert forces.check(x) and lst.slots >= 3  # sphere 0 has three partners: the slots grew
    after = springs()
    for pair, value in after.items():
        assert value == (tuple(code(*pair)) if pair in listed else (0.0, 0.0, 0.0)), pair
    assert len(after) == 6 and len(listed) == 5
    # a rebuild that lists sphere 0's partners in the reverse order: each spring follows its partner
    set_codes()
    partner = lst.partner.numpy()
    spring = forces.spring.numpy()
    first, n = 0, int(lst.degree.numpy()[0])
    partner[first:first + n] = partner[first:first + n][::-1]
    spring[first:first + n] = spring[first:first + n][::-1]
    lst.partner.assign(partner)
    forces.spring.assign(spring)
    forces.update(x)
    assert all(value == tuple(code(*pair)) for pair, value in springs().items())


def friction_scene(contacts: dict):
    return {"domain": {"shape": [32, 24, 24]}, "fluid": {"tau": 0.8},
            "spheres": {"radius": 3.0, "positions": [[12.0, 12.0, 12.0], [18.3, 12.0, 12.0]]},
            "contacts": {"friction": 0.3, **contacts}}


@pytest.mark.parametrize("change, key", [
    ({"friction": -0.1}, "contacts.friction"),
    ({"repulsion": False}, "contacts.repulsion"),
    ({"tangential_stiffness": 1.0}, "contacts.tangential_stiffness"),  # its contact time is not resolved
    ({"tangential_stiffness": 0.0}, "contacts.tangential_stiffness"),
])
def test_bad_friction_input_is_refused_naming_the_key(change, key):
    data = friction_scene(change)
    with pytest.raises(SceneError) as error:
        derive(scene_from_dict(data, "test"))
    assert error.value.key == key


def test_a_frictional_scene_derives_its_tangential_spring():
    d = derive(scene_from_dict(friction_scene({}), "test"))
    assert d.contacts.friction == 0.3
    assert d.contacts.tangential_stiffness == pytest.approx(2.0 / 7.0 * d.contacts.stiffness)


def test_two_spheres_sliding_past_each_other_in_fluid_spin_up_with_friction(device):
    """Two free spheres of a = 3 in fluid driven past each other off-centre (gap 0.3, lattice speed 0.015 each):
    with friction the contact spins them (the torque of the tangential force), without they keep far less spin."""
    from warpfibre.core.simulation import Simulation

    spins = {}
    for mu in (0.0, 0.5):
        data = friction_scene({"friction": mu, "max_approach_speed": 0.03})
        data["spheres"]["positions"] = [[12.0, 12.0, 12.0], [18.3, 13.0, 12.0]]
        data["spheres"]["density_ratio"] = 50.0
        sim = Simulation(scene_from_dict(data, "test"), device)
        sim.spheres.velocity.assign(np.array([[0.015, 0.0, 0.0], [-0.015, 0.0, 0.0]]))
        sim.advance(60)
        state = sim.spheres.state()
        assert np.all(np.isfinite(state["angular_velocity"]))
        spins[mu] = np.abs(state["angular_velocity"][:, 2]).max()
    assert spins[0.5] > 3 * spins[0.0], spins


def test_a_too_stiff_tangential_spring_is_a_caught_row_of_the_stability_map(device):
    from warpfibre.apps.validate_stability import tangential_spring_too_stiff

    row = tangential_spring_too_stiff(device)
    assert row.passed and row.outcome == "refused" and "sub-steps" in row.message, row.note


@pytest.mark.parametrize("angle", [20.0, 60.0])
def test_a_sphere_on_an_inclined_wall_rolls_or_slides_as_the_law_says(device, angle):
    """mu_f = 0.3 (transition at tan(theta) = (7/2) mu_f, theta = 46.4 degrees): at 20 degrees it rolls at (5/7) g
    sin(theta) (measured +0.17 %: the lever to the contact point is a + h, not a), its contact point at rest; at 60
    it slides at g (sin(theta) - mu_f cos(theta)) (measured to 1e-13)."""
    result = validate.sphere_on_incline(device, angle)
    assert result.passed, result.note
    assert abs(result.error) < (3e-3 if angle < 45 else 1e-9)


def test_wall_friction_device_and_host_agree(device):
    runs = [validate.sphere_on_incline(device, 20.0, steps=200, solver=solver) for solver in ("device", "host")]
    assert runs[0].value == pytest.approx(runs[1].value, rel=1e-10)


@pytest.mark.parametrize("solver", ["device", "host"])
def test_a_moving_wall_drags_a_resting_sphere_at_mu_g(device, solver):
    """A sphere resting under gravity g on the lower face of a z wall that moves at U along x slides on it: the
    friction mu_f m g accelerates it at mu_f g along U and spins it up at (5/2) mu_f g / a, until it rolls."""
    p, mass = validate._contact_params(lubrication=False)
    p = replace(p, friction=0.3, tangential_stiffness=2.0 / 7.0 * p.stiffness)
    g, speed = 1e-6, 0.01
    faces = np.zeros((6, 3))
    faces[4] = [speed, 0.0, 0.0]  # face 2 axis + side: z, lower
    x = np.array([[20.0, 20.0, -0.5 + A + p.repulsion_range - mass * g / p.stiffness]])
    update, arrays = granular_update(x, np.full(1, A), np.full(1, mass), (40.0, 40.0, 40.0), p, device, p.substeps,
                                     solver=solver, walls=0b100, wall_velocity=faces)
    arrays["load_force"].assign(np.array([[0.0, 0.0, -mass * g]]))
    for _ in range(100):
        update.advance(*[arrays[k] for k in ADVANCE_ARGUMENTS], dt=1.0)
    u, omega = arrays["velocity"].numpy()[0], arrays["angular_velocity"].numpy()[0]
    assert u[0] / 100 == pytest.approx(0.3 * g, rel=0.02)
    assert -omega[1] / 100 == pytest.approx(2.5 * 0.3 * g / A, rel=0.02)  # the contact at -z: Omega_y < 0
