"""Cohesion (contacts.cohesion): the attraction law on the device against the NumPy reference, a cohesive pair at and
past its pull-off force, joined neighbours excluded, clusters of the contact graph, and bad input refused."""

from dataclasses import replace

import numpy as np
import pytest

from warpfibre.apps import validate_contacts as validate
from warpfibre.core.clusters import cluster_row, fibre_clusters
from warpfibre.core.contacts import contact_forces
from warpfibre.core.fibres import build_fibres
from warpfibre.core.particles import ADVANCE_ARGUMENTS, granular_update
from warpfibre.runtime import init_warp
from warpfibre.setup.derive import COHESION_LAWS, contact_parameters, derive
from warpfibre.setup.layout import straight_chain
from warpfibre.setup.scene import Contacts, SceneError, scene_from_dict

wp = init_warp()

A, RHO = 6.0, 3.0
MASS = RHO * 4 / 3 * np.pi * A ** 3


def cohesive(law: str, force: float = 0.5, reach: float = 0.6, **keys):
    p = contact_parameters(Contacts(**keys), A, MASS, 1.0 / 6.0, 0.01)
    return replace(p, cohesion=COHESION_LAWS[law], cohesion_force=force, cohesion_range=reach)


@pytest.mark.parametrize("law", ["constant", "van_der_waals"])
def test_the_law_and_its_pull_off_force(law):
    """F(h) is 0 from h_a on, F_p at h_r and below (the largest attraction), and for van der Waals the shifted
    Derjaguin form A a* / 6 (1/h^2 - 1/h_a^2) between, continuous at both ends."""
    p = cohesive(law)
    h_r, h_a = p.repulsion_range, p.cohesion_range
    assert p.cohesion_at(h_a) == 0.0 and p.cohesion_at(h_a + 1.0) == 0.0
    assert p.cohesion_at(h_r) == pytest.approx(0.5) and p.cohesion_at(0.3 * h_r) == pytest.approx(0.5)
    h = np.linspace(h_r, h_a, 200)
    f = p.cohesion_at(h)
    assert f.max() == pytest.approx(0.5)
    if law == "van_der_waals":
        c = 0.5 / (1 / h_r ** 2 - 1 / h_a ** 2)
        assert np.allclose(f[:-1], c * (1 / h[:-1] ** 2 - 1 / h_a ** 2))
        assert p.cohesion_at(h_a * (1 - 1e-9)) == pytest.approx(0.0, abs=1e-6)  # continuous at the cut-off
    assert p.search_range == pytest.approx(max(p.cutoff, h_a) + p.skin)


def cluster_of_fibres():
    """A fibre of three nearly touching spheres (rod ratio 1.02: gaps 0.24 < h_a), two free spheres near its ends
    and one far away."""
    chain = straight_chain([30.0, 30.0, 30.0], [1.0, 0.0, 0.0], 3, 1.02 * A)
    free = [chain[0][0] + [0.0, 2 * A + 0.3, 0.0], chain[0][2] + [0.0, 0.0, -2 * A - 0.1], [8.0, 8.0, 8.0]]
    chains = [chain] + [(np.array(c)[None, :], np.empty((0, 3))) for c in free]
    fibres = build_fibres(chains, ["flexible"] * 4, [0.0] * 4, [1.02 * A] * 4)
    return fibres, np.concatenate([c for c, _ in chains])


@pytest.mark.parametrize("law", ["constant", "van_der_waals"])
def test_device_and_host_paths_agree_with_cohesion(device, law):
    """A flexible fibre and free spheres within the cohesion range, with lubrication and random loads: the
    device's one-block step and the NumPy reference agree to round-off; the joined neighbours feel no cohesion
    (the reference's forces on the fibre's middle sphere are the lubrication's only)."""
    fibres, x = cluster_of_fibres()
    p = cohesive(law, force=0.2)
    radius, mass = np.full(len(x), A), np.full(len(x), MASS)
    rng = np.random.default_rng(4)
    loads = rng.normal(0.0, 0.01, (5, len(x), 3))
    runs = {}
    for solver in ("device", "host"):
        update, arrays = granular_update(x, radius, mass, (60.0, 60.0, 60.0), p, device, p.substeps, solver=solver,
                                         fibres=fibres)
        for load in loads:
            arrays["load_force"].assign(load)
            update.advance(*[arrays[k] for k in ADVANCE_ARGUMENTS], dt=1.0)
        runs[solver] = {k: arrays[k].numpy() for k in ("position", "velocity")}
    assert np.abs(runs["device"]["position"] - runs["host"]["position"]).max() < 1e-10
    assert np.abs(runs["device"]["velocity"] - runs["host"]["velocity"]).max() < 1e-13
    pairs = np.array([(0, 1), (1, 2), (0, 3), (2, 4)])
    sphere_fibre = fibres.sphere_fibre(len(x))
    still = np.zeros_like(x)
    force = contact_forces(x, still, still, mass, radius, pairs, replace(p, lubrication=False), np.full(3, 60.0), 0,
                           1.0, sphere_fibre)
    assert np.allclose(force[1], 0.0)  # the middle sphere: joined to both neighbours
    assert np.linalg.norm(force[3]) == pytest.approx(p.cohesion_at(0.3))  # a free sphere: pulled to the fibre
    assert np.allclose(force.sum(axis=0), 0.0, atol=1e-14)


@pytest.mark.parametrize("law", ["constant", "van_der_waals"])
@pytest.mark.parametrize("fraction", [0.98, 1.02])
def test_a_cohesive_pair_holds_below_its_pull_off_force_and_separates_above(device, law, fraction):
    """`validate contacts`' cohesion rows (2000 steps of hold here): at 0.98 F_p the pair rests at the gap where the
    repulsion balances the net attraction, h_r - (F_p - L) / k_r, to 1e-3 h_r; at 1.02 F_p it separates."""
    result = validate.cohesive_pair_under_load(device, law, fraction, hold=2000)
    assert result.passed, result.note
    if fraction < 1:
        assert result.value < validate._contact_params(lubrication=False)[0].repulsion_range


def test_clusters_are_the_components_of_the_bonded_fibres():
    """Fibres 0-1-2 bonded in a chain, 3-4 a pair, 5 alone; a bond within one fibre (0's own spheres) changes
    nothing, a pair past the bond gap does not bond."""
    sphere_fibre = np.array([0, 0, 1, 2, 3, 4, 5])
    pairs = np.array([(0, 1), (1, 2), (2, 3), (4, 5), (3, 6)])
    gaps = np.array([0.0, 0.1, 0.2, 0.3, 0.9])
    labels = fibre_clusters(pairs, gaps, 0.5, sphere_fibre, 6)
    assert list(labels) == [0, 0, 0, 1, 1, 2]
    row = cluster_row(labels, 3)
    assert row == {"clusters": 3, "largest": 3, "mean_size": 2.0, "clustered_fraction": 5 / 6, "bonded_pairs": 3}


def flock_scene(contacts: dict, **shear):
    data = {"domain": {"shape": [32, 24, 24], "walls": "z"}, "fluid": {"tau": 0.8},
            "shear": {"rate": 1e-4, **shear}, "initial": {"kind": "couette"},
            "spheres": {"radius": 3.0, "positions": [[10.0, 12.0, 12.0], [16.3, 12.0, 12.0]]},
            "contacts": {"cohesion": "constant", "cohesion_force": 0.01, **contacts}}
    return data


@pytest.mark.parametrize("change, key", [
    ({"cohesion_force": None}, "contacts.cohesion_force"),
    ({"cohesion_force": -1.0}, "contacts.cohesion_force"),
    ({"cohesion_range": 2.0}, "contacts.cohesion_range"),  # past the skin (1)
    ({"cohesion_range": 0.001}, "contacts.cohesion_range"),  # inside the repulsion range
    ({"repulsion": False}, "contacts.repulsion"),
    ({"cohesion": "sticky"}, "contacts.cohesion"),
    ({"cohesion_force": 1e3}, "contacts.cohesion_force"),  # presses through the repulsion
])
def test_bad_cohesion_input_is_refused_naming_the_key(change, key):
    data = flock_scene({})
    data["contacts"].update(change)
    data["contacts"] = {k: v for k, v in data["contacts"].items() if v is not None}
    with pytest.raises(SceneError) as error:
        derive(scene_from_dict(data, "test"))
    assert error.value.key == key


def test_a_van_der_waals_law_stiffer_than_the_repulsion_is_refused():
    """Within half the repulsion's reach the pull-off force is held, but a cut-off just past h_r makes the law's
    slope 2 C / h_r^3 steeper than k_r, which the sub-steps do not resolve."""
    data = flock_scene({"cohesion": "van_der_waals"})
    p = derive(scene_from_dict(data, "test")).contacts
    data["contacts"].update(cohesion_force=0.4 * p.stiffness * p.repulsion_range,
                            cohesion_range=1.05 * p.repulsion_range)
    with pytest.raises(SceneError, match="van der Waals stiffness") as error:
        derive(scene_from_dict(data, "test"))
    assert error.value.key == "contacts.cohesion_force"
    data["contacts"]["cohesion_range"] = 0.5
    assert derive(scene_from_dict(data, "test")).contacts.cohesion_range == 0.5


def test_stokes_units_need_a_shear_and_scale_by_the_viscous_force():
    data = flock_scene({"cohesion_units": "stokes", "cohesion_force": 2.0})
    d = derive(scene_from_dict(data, "test"))
    viscous = 6 * np.pi * d.fluid.viscosity * 3.0 ** 2 * 1e-4
    assert d.contacts.cohesion_force == pytest.approx(2.0 * viscous)
    assert d.numbers["cohesion_over_viscous"] == pytest.approx(2.0)
    del data["shear"]
    data["domain"]["walls"] = "none"
    data["initial"] = {"kind": "rest"}
    with pytest.raises(SceneError) as error:
        derive(scene_from_dict(data, "test"))
    assert error.value.key == "contacts.cohesion_units"


def test_stability_rows_of_the_cohesion(device):
    """`validate stability`: a cohesive pair pulled together through the fluid's lubrication rests at the gap where
    the repulsion balances the attraction (to 1 % of h_r; measured 4e-6), and a pull-off force past k_r h_r / 2 is
    refused before the run, naming the key."""
    from warpfibre.apps.validate_stability import cohesion_too_strong, cohesive_pair_in_fluid

    rest = cohesive_pair_in_fluid(device)
    assert rest.passed, rest.note
    assert rest.value < rest.reference + 1e-4 * 0.009
    strong = cohesion_too_strong(device)
    assert strong.passed and strong.outcome == "refused", strong.note


def test_cohesion_on_neutrally_buoyant_spheres_warns():
    data = flock_scene({})
    data["spheres"]["density_ratio"] = 1.0
    assert any("density ratio 1" in w for w in derive(scene_from_dict(data, "test")).warnings)
    data["spheres"]["density_ratio"] = 3.0
    assert not any("contacts.cohesion on spheres" in w for w in derive(scene_from_dict(data, "test")).warnings)


def test_the_kernels_and_the_scene_number_the_van_der_waals_law_alike():
    from warpfibre.kernels import contact as kc
    from warpfibre.setup.derive import COHESION_VAN_DER_WAALS

    assert kc.COHESION_VAN_DER_WAALS == COHESION_VAN_DER_WAALS
