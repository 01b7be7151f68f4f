"""Lagrangian markers on a sphere surface (METHOD.md §2.4-2.5).

Markers sit on the retracted radius R_L = a - r_d on a Fibonacci (golden-spiral) lattice. Each marker
carries the volume of an even share of a shell one lattice spacing thick around the marker sphere,
dV = pi (12 R_L^2 + 1) / (3 N_L); the default count makes dV about one cell, so markers are about one
lattice spacing apart.
"""

from __future__ import annotations

import math

import numpy as np


def default_marker_count(radius: float, retraction: float = 0.3) -> int:
    """N_L with dV ~ 1: round(pi/3 (12 R_L^2 + 1)). a = 6, r_d = 0.3 gives 409."""
    marker_radius = radius - retraction
    return int(round(math.pi / 3.0 * (12.0 * marker_radius ** 2 + 1.0)))


def marker_volume(radius: float, retraction: float, count: int) -> float:
    """Volume dV carried by each marker (lattice units)."""
    marker_radius = radius - retraction
    return math.pi * (12.0 * marker_radius ** 2 + 1.0) / (3.0 * count)


def fibonacci_directions(count: int) -> np.ndarray:
    """Unit vectors of a golden-spiral lattice, (count, 3) float64, near-uniform on the sphere."""
    index = np.arange(count)
    z = 1.0 - (2.0 * index + 1.0) / count
    rho = np.sqrt(1.0 - z * z)
    phi = index * math.pi * (3.0 - math.sqrt(5.0))
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)
