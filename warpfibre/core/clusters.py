"""Clusters of particles: the connected components of the contact graph (the measure of flocculation).

Two fibres (free spheres are fibres of one) are bonded when a sphere of one is within a surface gap of a sphere of
the other; a cluster is a connected component of that graph, its size the number of fibres in it. The gap is
contacts.cohesion_range (h_a), whether or not the cohesion is on, so that runs with and without it count alike.
"""

from __future__ import annotations

import numpy as np


def fibre_clusters(pairs: np.ndarray, gaps: np.ndarray, bond_gap: float, sphere_fibre: np.ndarray,
                   fibre_count: int) -> np.ndarray:
    """(F,) the cluster label of every fibre (0 .. clusters - 1, in order of each cluster's lowest fibre).

    pairs: (P, 2) sphere pairs; gaps: (P,) their surface gaps; sphere_fibre: (S,) each sphere's fibre (0 .. F - 1).
    Pairs with a gap below bond_gap bond their fibres (pairs within one fibre change nothing)."""
    pairs = np.asarray(pairs, int).reshape(-1, 2)
    bonded = pairs[np.asarray(gaps) < bond_gap]
    u, v = sphere_fibre[bonded[:, 0]], sphere_fibre[bonded[:, 1]]
    labels = np.arange(fibre_count)
    while True:  # label propagation: each fibre takes the lowest label among its bonded fibres until none changes
        lowest = np.minimum(labels[u], labels[v])
        before = labels.copy()
        np.minimum.at(labels, u, lowest)
        np.minimum.at(labels, v, lowest)
        labels = labels[labels]  # follow each label to its own label (path halving)
        if np.array_equal(labels, before):
            break
    _, compact = np.unique(labels, return_inverse=True)
    return compact.reshape(-1)


def cluster_row(labels: np.ndarray, bonds: int) -> dict:
    """A clusters.csv row's numbers: the cluster count (single fibres included), the largest cluster and the mean
    cluster size (fibres), the fraction of fibres in clusters of two or more, and the bonded sphere pairs."""
    sizes = np.bincount(labels) if len(labels) else np.zeros(0, int)
    return {"clusters": int(len(sizes)), "largest": int(sizes.max()) if len(sizes) else 0,
            "mean_size": float(sizes.mean()) if len(sizes) else 0.0,
            "clustered_fraction": float(sizes[sizes > 1].sum() / max(len(labels), 1)),
            "bonded_pairs": int(bonds)}
