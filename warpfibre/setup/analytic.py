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
    """K(phi) of a simple cubic array of spheres in Stokes flow, dilute limit (Hasimoto 1959; METHOD.md §7.2): the
    first three terms of the Sangani-Acrivos series, 0.7 % high at phi = 0.065 and singular near 0.29."""
    phi = volume_fraction
    return 1.0 / (1.0 - 1.7601 * phi ** (1.0 / 3.0) + phi - 1.5593 * phi ** 2)


#: Simple cubic packing: spheres touch at phi = pi / 6.
SIMPLE_CUBIC_PACKING = math.pi / 6.0


def sangani_acrivos_drag_factor(volume_fraction: float) -> float:
    """K(phi) = F / (6 pi mu a U_s) of a simple cubic array of spheres in Stokes flow, the series of Sangani &
    Acrivos (Int. J. Multiphase Flow 8, 1982, 343) in chi = phi^(1/3):
    K = 1 / (1 - 1.7601 chi + chi^3 - 1.5593 chi^6 + 3.9799 chi^8 - 3.0734 chi^10 + O(chi^11)).
    The first three terms are Hasimoto's (1959). Its truncation error grows with chi^11: a fraction of a percent up
    to phi ~ 0.2, a few percent by 0.34 (their numerical table goes on to touching spheres). phi in [0, pi/6]."""
    phi = float(volume_fraction)
    if not 0.0 <= phi <= SIMPLE_CUBIC_PACKING:
        raise ValueError(f"volume fraction {phi:g} outside [0, pi/6] of a simple cubic array")
    chi = phi ** (1.0 / 3.0)
    return 1.0 / (1.0 - 1.7601 * chi + chi ** 3 - 1.5593 * chi ** 6 + 3.9799 * chi ** 8 - 3.0734 * chi ** 10)


def drag_hydrodynamic_radius(force: float, superficial_velocity: float, viscosity: float, box: float,
                             drag_factor=sangani_acrivos_drag_factor) -> float:
    """The radius a_h of a sphere in a periodic cube of side `box` whose Stokes drag is `force` at the superficial
    velocity U_s: the root of 6 pi mu a U_s K(phi(a)) = |F| (rho_f = 1), phi = 4/3 pi a^3 / box^3.

    The drag grows monotonically with a up to touching spheres (a = box / 2), so the root is bracketed in
    (0, box / 2] and found by bisection to round-off, in dense boxes too (a fixed-point iteration diverges there).
    Raises ValueError when even touching spheres drag less than `force`.
    """
    target = abs(force)
    scale = 6.0 * math.pi * viscosity * abs(superficial_velocity)

    def drag(a: float) -> float:
        phi = min(4.0 / 3.0 * math.pi * a ** 3 / box ** 3, SIMPLE_CUBIC_PACKING)
        return scale * a * drag_factor(phi)

    low, high = 0.0, 0.5 * box
    if not drag(high) >= target:
        raise ValueError(f"a drag of {target:.4g} at U_s = {superficial_velocity:.4g} exceeds that of touching spheres "
                         f"({drag(high):.4g}) in a box of {box:g}")
    for _ in range(200):
        middle = 0.5 * (low + high)
        if drag(middle) < target:
            low = middle
        else:
            high = middle
        if high - low <= 1e-15 * high:
            break
    return 0.5 * (low + high)


def duct_poiseuille(ny: int, nz: int, force: float, viscosity: float, terms: int = 200) -> np.ndarray:
    """Steady body-force flow along x in a rectangular duct of ny x nz nodes between resting half-way walls, (ny, nz).

    The series of the Poisson problem nu (u_yy + u_zz) = -g with u = 0 on the walls (White, Viscous Fluid Flow,
    eq. 3-48), half-widths b = ny / 2 (in y) and c = nz / 2 (in z), coordinates from the duct's axis:
    u = 16 g b^2 / (nu pi^3) sum_{i odd} (-1)^((i-1)/2) / i^3 [1 - cosh(i pi z / 2b) / cosh(i pi c / 2b)]
    cos(i pi y / 2b). Terms fall as i^-3; 200 leave < 1e-7 of the peak.
    """
    b, c = ny / 2.0, nz / 2.0
    y = (wall_coordinate(ny) - b)[:, None]
    z = (wall_coordinate(nz) - c)[None, :]
    u = np.zeros((ny, nz))
    for i in range(1, 2 * terms, 2):
        k = i * math.pi / (2.0 * b)
        # cosh(k z) / cosh(k c) as exp(k (|z| - c)) (1 + exp(-2 k |z|)) / (1 + exp(-2 k c)): no overflow at large k
        ratio = np.exp(k * (np.abs(z) - c)) * (1.0 + np.exp(-2.0 * k * np.abs(z))) / (1.0 + math.exp(-2.0 * k * c))
        u += (-1.0) ** ((i - 1) // 2) / i ** 3 * (1.0 - ratio) * np.cos(k * y)
    return 16.0 * force * b * b / (viscosity * math.pi ** 3) * u


#: Ghia, Ghia & Shin, J. Comput. Phys. 48 (1982) 387, Tables I and II: the lid-driven square cavity (lid at y = 1
#: moving in +x at U = 1). "u": u on the vertical centre line x = 1/2 at the heights "y"; "v": v on the horizontal
#: centre line y = 1/2 at the abscissae "x"; by Reynolds number U L / nu.
GHIA_CAVITY = {
    "y": (1.0, 0.9766, 0.9688, 0.9609, 0.9531, 0.8516, 0.7344, 0.6172, 0.5, 0.4531, 0.2813, 0.1719, 0.1016, 0.0703,
          0.0625, 0.0547, 0.0),
    "x": (1.0, 0.9688, 0.9609, 0.9531, 0.9453, 0.9063, 0.8594, 0.8047, 0.5, 0.2344, 0.2266, 0.1563, 0.0938, 0.0781,
          0.0703, 0.0625, 0.0),
    100: {"u": (1.0, 0.84123, 0.78871, 0.73722, 0.68717, 0.23151, 0.00332, -0.13641, -0.20581, -0.21090, -0.15662,
                -0.10150, -0.06434, -0.04775, -0.04192, -0.03717, 0.0),
          "v": (0.0, -0.05906, -0.07391, -0.08864, -0.10313, -0.16914, -0.22445, -0.24533, 0.05454, 0.17527, 0.17507,
                0.16077, 0.12317, 0.10890, 0.10091, 0.09233, 0.0)},
    1000: {"u": (1.0, 0.65928, 0.57492, 0.51117, 0.46604, 0.33304, 0.18719, 0.05702, -0.06080, -0.10648, -0.27805,
                 -0.38289, -0.29730, -0.22220, -0.20196, -0.18109, 0.0),
           "v": (0.0, -0.21388, -0.27669, -0.33714, -0.39188, -0.51550, -0.42665, -0.31966, 0.02526, 0.32235, 0.33075,
                 0.37095, 0.32627, 0.30353, 0.29012, 0.27485, 0.0)},
}
