"""Exact solutions and published laws the runs are checked against (METHOD.md §7), in lattice units.

Positions follow the lattice: node i sits at i, half-way walls at -1/2 and n - 1/2.
"""

from __future__ import annotations

import math

import numpy as np


def wall_coordinate(n: int) -> np.ndarray:
    """Distance of each node from the lower half-way wall, (n,)."""
    return np.arange(n) + 0.5


def couette_startup(n: int, lower: float, upper: float, viscosity: float, t: float, terms: int = 400) -> np.ndarray:
    """Velocity across a channel of n nodes whose walls move at lower/upper from rest at t = 0.

    Steady part linear between the walls; the transient is the sine series of the initial deficit,
    each mode decaying at nu k^2 (k = m pi / n). Returns (n,).
    """
    s = wall_coordinate(n)
    steady = lower + (upper - lower) * s / n
    if t == np.inf:
        return steady
    m = np.arange(1, terms + 1)[:, None]
    k = m * np.pi / n
    # coefficients of -steady(s) on sin(k s), s in [0, n]
    coef = -2.0 / (m * np.pi) * (lower - upper * (-1.0) ** m)
    return steady + (coef * np.sin(k * s) * np.exp(-viscosity * k * k * t)).sum(axis=0)


def poiseuille(n: int, force: float, viscosity: float) -> np.ndarray:
    """Steady body-force channel flow between resting half-way walls, (n,): g s (n - s) / (2 nu)."""
    s = wall_coordinate(n)
    return force * s * (n - s) / (2.0 * viscosity)


def taylor_green_energy_decay_rate(n: int, viscosity: float, wavenumber: int = 1) -> float:
    """Decay rate of the kinetic energy of the 2-D Taylor-Green vortex in a square n x n box: 4 nu k^2."""
    k = 2.0 * np.pi * wavenumber / n
    return 4.0 * viscosity * k * k


def hasimoto_drag_factor(volume_fraction: float) -> float:
    """K(phi) of a simple cubic array of spheres in Stokes flow, dilute limit (Hasimoto 1959; METHOD.md §7.2)."""
    phi = volume_fraction
    return 1.0 / (1.0 - 1.7601 * phi ** (1.0 / 3.0) + phi - 1.5593 * phi ** 2)


def drag_hydrodynamic_radius(force: float, superficial_velocity: float, viscosity: float, box: float) -> float:
    """Solve F = 6 pi mu a_h U_s K(phi(a_h)) for a_h (fixed-point iteration; rho_f = 1)."""
    radius = abs(force) / (6.0 * math.pi * viscosity * abs(superficial_velocity))
    for _ in range(100):
        phi = 4.0 / 3.0 * math.pi * radius ** 3 / box ** 3
        radius = abs(force) / (6.0 * math.pi * viscosity * abs(superficial_velocity) * hasimoto_drag_factor(phi))
    return radius
