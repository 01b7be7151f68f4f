"""Pair search (kernels.contact) against a brute-force NumPy check, periodic wrap and buffer growth included."""

import numpy as np
import pytest

from warpfibre.contacts import ContactList
from warpfibre.runtime import init_warp

wp = init_warp()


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
    contacts = ContactList(radius, box, gap_range=1.0, device=device, capacity=8)
    p = wp.array(position, dtype=wp.vec3d, device=device)
    contacts.update(p)
    grew = contacts.check_overflow(p)
    expected = brute_force(position, radius, box, 1.0)
    assert len(expected) > 8 and grew and contacts.grown == 1  # the small buffer overflowed and was grown
    assert np.array_equal(contacts.pair_array(), expected)
    assert not contacts.check_overflow(p)


def test_no_pairs_when_far_apart(device):
    position = np.array([[2.0, 2.0, 2.0], [12.0, 12.0, 12.0]])
    contacts = ContactList(np.array([1.0, 1.0]), (24.0, 24.0, 24.0), gap_range=1.0, device=device)
    contacts.update(wp.array(position, dtype=wp.vec3d, device=device))
    assert len(contacts.pair_array()) == 0
