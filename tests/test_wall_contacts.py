"""Sphere-wall contacts (lubrication and repulsion against every wall face) without fluid against the
sphere-plane laws, the device path against the NumPy reference, and in fluid: the immersed boundary does not reach
across a wall, and a settling sphere comes to rest on the wall without touching it."""

import numpy as np
import pytest

from warpfibre.apps import validate_contacts as validate
from warpfibre.core.contacts import contact_forces, wall_gaps
from warpfibre.core.particles import ADVANCE_ARGUMENTS, granular_update
from warpfibre.core.simulation import Simulation
from warpfibre.setup.derive import contact_parameters, derive
from warpfibre.setup.scene import Contacts, SceneError, scene_from_dict

A, RHO = 6.0, 3.0
MASS = RHO * 4 / 3 * np.pi * A ** 3


@pytest.mark.parametrize("solver", ["device", "host"])
def test_a_sphere_pushed_onto_a_wall_follows_the_sphere_plane_squeeze_law(device, solver):
    """t(h) = (6 pi mu a^2 / F) [ln(h0/h) - (h0 - h)/h_c] within 1 % at h = 0.5 .. 0.005 (0.25 % measured): the
    sphere-plane coefficient is a^2, four times a pair's a*^2."""
    r = validate.wall_squeeze_film(device, solver=solver)
    assert r.passed, r.note
    assert abs(r.error) < 0.01


@pytest.mark.parametrize("solver", ["device", "host"])
def test_a_sphere_bounces_off_a_wall_elastically_as_the_spring_law_says(device, solver):
    r = validate.wall_bounce(device, solver=solver)
    assert r.passed and r.samples["smallest_gap"] > 0.0
    assert r.samples["smallest_gap"] == pytest.approx(r.samples["predicted_gap"], rel=0.01)


def test_every_face_of_every_wall_axis_is_a_partner():
    """A sphere in a corner of a closed box: the repulsion of the two faces it is within h_r of pushes it out along
    their axes, the far faces do nothing; the lubrication of the three faces within h_c resists its motion towards
    or away from each of them."""
    box, radius, mass, none = (24.0, 24.0, 24.0), np.full(1, A), np.full(1, MASS), np.zeros((0, 2), int)
    p = contact_parameters(Contacts(lubrication=False), A, MASS, 0.1, 0.01)
    x = np.array([[-0.5 + A + 0.5 * p.repulsion_range, 23.5 - A - 0.5 * p.repulsion_range, -0.5 + A + 0.5]])
    _, _, gap = wall_gaps(x, radius, box, 0b111)
    assert len(gap) == 6 and np.sum(gap < p.repulsion_range) == 2 and np.sum(gap < p.cutoff) == 3
    f = contact_forces(x, np.zeros((1, 3)), np.zeros((1, 3)), mass, radius, none, p, box, 0b111, 1.0)[0]
    push = p.stiffness * 0.5 * p.repulsion_range
    assert f == pytest.approx([push, -push, 0.0])
    p = contact_parameters(Contacts(repulsion=False), A, MASS, 0.1, 0.01)
    for axis in range(3):
        for sign in (1.0, -1.0):
            velocity = np.zeros((1, 3))
            velocity[0, axis] = sign * 1e-3
            f = contact_forces(x, velocity, np.zeros((1, 3)), mass, radius, none, p, box, 0b111, 1.0)[0]
            assert np.sign(f[axis]) == -sign and np.count_nonzero(f) == 1  # against the motion, whichever way
    assert np.all(contact_forces(x, np.ones((1, 3)), np.zeros((1, 3)), mass, radius, none, p, box, 0, 1.0) == 0.0)


def test_device_and_host_paths_agree_near_walls(device):
    """Six spheres of a closed box, some near its faces and corners, one pair close, random loads, lubrication and
    repulsion with the adaptive sub-steps: the device's one-block kernel and the NumPy reference agree to
    round-off, and none reaches a wall."""
    from dataclasses import replace

    rng = np.random.default_rng(4)
    p = replace(contact_parameters(Contacts(), A, MASS, 0.1, 0.02), adaptive=True, rebuild_every=4)
    box = (40.0, 36.0, 30.0)
    # gaps to the nearest faces 0.2 (x lower), 0.3 (y upper), 0.3 (z lower), 0.5 / 0.2 / 0.3 (a corner)
    x = np.array([[5.7, 18.0, 15.0], [20.0, 29.2, 15.0], [20.0, 18.0, 5.8], [33.0, 5.7, 23.2],
                  [8.0, 8.0, 15.0], [20.0, 18.0, 5.8 + 2 * A + 0.3]])
    v = rng.normal(0.0, 0.01, x.shape)
    v[[0, 2, 3], :] = [[-0.01, 0.0, 0.0], [0.0, 0.0, -0.01], [0.01, -0.01, 0.01]]  # towards their faces
    mass, radius = np.full(len(x), MASS), np.full(len(x), A)
    loads = rng.normal(0.0, 0.05, (10, len(x), 3))
    runs = {}
    for solver in ("device", "host"):
        update, arrays = granular_update(x, radius, mass, box, p, device, p.substeps, solver=solver, velocity=v,
                                         quiet_substeps=2, walls=0b111)
        smallest = np.inf
        for load in loads:
            arrays["load_force"].assign(load)
            update.advance(*[arrays[k] for k in ADVANCE_ARGUMENTS])
            _, _, gaps = wall_gaps(arrays["position"].numpy(), radius, box, 0b111)
            smallest = min(smallest, gaps.min())
        runs[solver] = arrays["position"].numpy(), arrays["velocity"].numpy(), smallest
    (xd, vd, hd), (xh, vh, hh) = runs["device"], runs["host"]
    assert np.abs(xd - xh).max() < 1e-10 and np.abs(vd - vh).max() < 1e-12
    assert hd > 0.0 and hh > 0.0
    assert np.abs(vd - v).max() > 1e-3  # the walls and the loads did act


def test_a_soft_contact_that_would_reach_the_wall_is_refused():
    data = {"domain": {"shape": [32, 32, 32], "walls": "z"}, "spheres": {"radius": 4.0, "positions": [[16, 16, 16]]},
            "contacts": {"stiffness": 400.0, "max_approach_speed": 0.01}}
    periodic = {**data, "domain": {"shape": [32, 32, 32]}}
    derive(scene_from_dict(periodic))  # a pair (half the mass) stops within h_r: penetration 0.0100 < 0.012
    with pytest.raises(SceneError, match="contacts.stiffness .* into a wall's repulsion"):
        derive(scene_from_dict(data))


def settling_scene(walls="z", steps=1200):
    return {"domain": {"shape": [16, 16, 20], "walls": walls}, "fluid": {"tau": 0.8},
            "spheres": {"radius": 3.0, "density_ratio": 3.0, "positions": [[7.5, 7.5, 4.5]],
                        "gravity": [0.0, 0.0, -1e-4]}, "contacts": {}, "run": {"steps": steps}}


def test_the_immersed_boundary_does_not_reach_across_a_wall(device):
    """A sphere put 0.3 from the lower wall (closer than the Roma support): its IB force lies on nodes z = 0, 1, ...
    and on none of the upper wall's nodes, where a periodic stencil would wrap it."""
    sim = Simulation(scene_from_dict(settling_scene()), device)
    position = sim.spheres.position.numpy()
    position[0, 2] = -0.5 + 3.0 + 0.3
    sim.spheres.position.assign(position)
    sim.spheres.particles.mark_stale()
    sim.advance(1)
    force = np.linalg.norm(sim.fluid.force_field.numpy(), axis=-1)  # (nx, ny, nz)
    assert force[:, :, :4].max() > 0.0
    assert force[:, :, -3:].max() == 0.0


def test_a_sphere_that_reaches_a_wall_stops_the_run_with_the_face_named(device):
    """Without [contacts] nothing holds a sphere off a wall: the health check stops the run naming the sphere, the
    face and the fix."""
    from warpfibre.core.simulation import UnstableRunError

    data = settling_scene()
    del data["contacts"]
    sim = Simulation(scene_from_dict(data), device)
    position = sim.spheres.position.numpy()
    position[0, 2] = -0.5 + 3.0 - 0.2  # 0.2 into the lower wall
    sim.spheres.position.assign(position)
    with pytest.raises(UnstableRunError, match="crosses the lower wall normal to z by 0.2.*add a \\[contacts\\]"):
        sim.check_health(sim.diagnostics())


def test_a_settling_sphere_lands_on_the_wall_as_the_sphere_plane_law_says(device):
    """a = 3, rho_p = 3 under gravity in a 16 x 16 x 20 channel with [contacts], from a gap of 2: the last part of
    its approach follows Cox & Brenner's sphere-plane resistance, F = 6 pi mu a U (a/h + (1/5) ln(a/h) + 0.971)
    (the resolved flow and the lubrication correction together; measured 9 % and 5 % slow at h = 0.04 and 0.02),
    and it comes to rest at the gap where the repulsion holds its weight, h_r - W' / k_r, never touching."""
    scene = scene_from_dict(settling_scene(steps=6000))
    sim = Simulation(scene, device)
    p = sim.derived.contacts
    gaps, speeds = [], []
    for _ in range(60):
        sim.advance(100)
        state = sim.spheres.state()
        gaps.append(state["position"][0, 2] + 0.5 - 3.0)
        speeds.append(-state["velocity"][0, 2])
    gaps, speeds = np.array(gaps), np.array(speeds)
    weight = (3.0 - 1.0) * 4.0 / 3.0 * np.pi * 27.0 * 1e-4
    a, mu = 3.0, sim.derived.fluid.viscosity
    moving = (gaps > 0.015) & (gaps < 0.05)
    assert moving.sum() >= 2
    law = weight / (6 * np.pi * mu * a * (a / gaps + 0.2 * np.log(a / gaps) + 0.971))
    assert speeds[moving] == pytest.approx(law[moving], rel=0.15)
    assert gaps.min() > 0.0
    assert gaps[-1] == pytest.approx(p.repulsion_range - weight / p.stiffness, rel=0.05)
    assert abs(speeds[-1]) < 1e-3 * speeds.max()
