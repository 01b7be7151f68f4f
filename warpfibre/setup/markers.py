"""Lagrangian markers on a sphere surface (METHOD.md §2.4-2.5).

Markers sit on the retracted radius R_L = a - r_d on a Fibonacci (golden-spiral) lattice. Each marker
carries the volume of an even share of a shell one lattice spacing thick around the marker sphere,
dV = pi (12 R_L^2 + 1) / (3 N_L); the default count makes dV about one cell, so markers are about one
lattice spacing apart.
"""

from __future__ import annotations

import math

import numpy as np

#: The tau at which a calibrated retraction sets the marker count (the count is part of a batch's structure; tau is
#: not, so the scenes of a sweep over tau keep one count and differ in R_L and dV only).
REFERENCE_TAU = 1.0


def calibrated_retraction(radius: float, tau: float) -> float:
    """The inward retraction r_d(tau, a) = 1/3 + (5 - 2 tau) / (6 a) that puts the Stokes drag radius of a sphere
    (Roma kernel, 2 multi-direct iterations, TRT Lambda = 3/16) on its radius a whatever the viscosity.

    Breugem (2012) retracts by a fixed 0.3; here the drag radius at a fixed r_d fell with tau (r_d = 0.4, a = 6:
    1.0065 a at tau = 0.6, 0.9981 a at 1.5; a = 4: 1.0222 to 1.0048). The retraction that gives a_h = a, found by
    interpolating r_d = 0.3, 0.4, 0.5 (bench/drag_radius_over_tau.py, H100, 2026-12-22), is linear in tau within
    0.002 and falls with a: 0.440 .. 0.388 at a = 6, 0.494 .. 0.419 at a = 4 over tau = 0.6 .. 1.5; the formula
    fits both within 0.003 (a drag radius within 0.1 % of a). Measured for a = 4 and 6, tau = 0.6 .. 1.5; outside
    that it is an extrapolation (docs/VALIDATION.md has the rows that check it at a = 3 and 8).
    """
    return 1.0 / 3.0 + (5.0 - 2.0 * tau) / (6.0 * radius)


def marker_retraction(spec, tau: float) -> float:
    """r_d of a [spheres] section at a scene's tau: spheres.retraction if given, else calibrated_retraction."""
    return spec.retraction if spec.retraction is not None else calibrated_retraction(spec.radius, tau)


def marker_count(spec) -> int:
    """N_L of a [spheres] section: spheres.markers, else the default count at the retraction of REFERENCE_TAU."""
    return spec.markers or default_marker_count(spec.radius, marker_retraction(spec, REFERENCE_TAU))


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
