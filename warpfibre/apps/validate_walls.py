"""Validation cases of walls on several axes: Poiseuille flow in a square duct against its series, the lid-driven
cavity against Ghia, Ghia & Shin (1982), and the drag of a sphere between two walls against Faxen's correction."""

from __future__ import annotations

import math
import time

import numpy as np

from ..setup.analytic import GHIA_CAVITY, duct_poiseuille
from .validation import CaseResult, case_scene, case_storage


def square_duct(width: int, device: str, tau: float = 0.8, tolerance: float = 0.01) -> CaseResult:
    """Body-force flow along x in a square duct of width x width nodes (walls normal to y and z), run until its
    slowest mode has decayed by e^-12, against the series solution (setup.analytic.duct_poiseuille).

    Reported value: the centre-line speed against the series'; the error is the largest deviation over the whole
    cross-section relative to the series' peak. TRT with Lambda = 3/16 puts each wall half-way, so what is left is
    the second-order error of the corners' bounce-back.
    """
    from ..core.simulation import Simulation

    nu = (tau - 0.5) / 3.0
    force = 4e-3 * nu / width ** 2  # a peak speed of 0.2947 g (width / 2)^2 / nu = 3e-4 at any width: low Mach
    steps = int(math.ceil(12.0 * width ** 2 / (2.0 * math.pi ** 2 * nu)))
    start = time.perf_counter()
    sim = Simulation(case_scene({"scene": {"name": "square duct"}, "domain": {"shape": [2, width, width],
                                      "walls": "yz"}, "fluid": {"tau": tau, "body_force": [force, 0.0, 0.0]}},
                                     "validate"), device)
    sim.advance(steps)
    seconds = time.perf_counter() - start
    u = sim.fields()[1][..., 0].mean(axis=0)  # (width, width)
    exact = duct_poiseuille(width, width, force, nu)
    error = float(np.abs(u - exact).max() / exact.max())
    centre = slice(width // 2 - 1 + width % 2, width // 2 + 1)
    value, reference = float(u[centre, centre].mean()), float(exact[centre, centre].mean())
    l2 = float(np.sqrt(((u - exact) ** 2).sum() / (exact ** 2).sum()))
    # the error is the field's largest deviation, not the centre's alone
    return CaseResult(f"square duct {width}^2, centre-line speed", 0.0, value, reference, error, tolerance, steps,
                      2 * width * width, seconds, device, f"max deviation / peak {error:.2e}, L2 {l2:.2e}, tau {tau}")


#: In 16-bit storage the cavity's profiles are the mean of this many snapshots over the last lid pass: one snapshot
#: carries the rounding's noise, 1.3e-4 U at 128^2 and 4.1e-4 U at 256^2 from pass to pass (H100, fp16s), where
#: float32 settles below 1e-5; the means, with the threshold below, settle as float32 does.
SIXTEEN_BIT_SNAPSHOTS = 32
#: ... and the threshold per pass (of U) for those means: their own noise floor is 3.2e-5 U at 48^2 (fp16s, CPU;
#: the profiles then within 2e-5 U of float32's).
SIXTEEN_BIT_SETTLED = 1e-4


def lid_driven_cavity(reynolds: float, size: int, device: str, lid_speed: float = 0.1, tolerance: float = 0.02,
                      max_passes: int = 400, settled: float = 1e-5) -> list[CaseResult]:
    """The square cavity of size x size nodes (walls normal to x and z, one node periodic along y: a 2-D flow), its
    lid z = size - 1/2 moving in +x at lid_speed, Re = U size / nu, run until steady, against Ghia, Ghia & Shin (1982).

    Steady: the centre-line profiles change by less than settled * U over one lid pass (size / U steps). Two rows:
    u on the vertical centre line and v on the horizontal one, each the largest deviation from the 15 interior
    points of Ghia's table relative to U (linear interpolation between nodes; the walls at -1/2 and size - 1/2
    are x, z = 0 and 1). The lid's two upper corners are singular; the links that cross the lid and a side wall at
    once take the mean of their velocities, U / 2 (kernels.grid.make_gather).
    """
    from ..core.simulation import Simulation

    reference = GHIA_CAVITY[int(reynolds)]
    nu = lid_speed * size / reynolds
    start = time.perf_counter()
    sim = Simulation(case_scene({"scene": {"name": f"cavity Re {reynolds:g}"},
                                      "domain": {"shape": [size, 1, size], "walls": "xz"},
                                      "fluid": {"viscosity": nu}, "walls": {"z_upper": [lid_speed, 0.0, 0.0]}},
                                     "validate"), device)
    s = np.concatenate([[0.0], (np.arange(size) + 0.5) / size, [1.0]])  # walls and nodes in unit coordinates
    mid = [size // 2 - 1, size // 2] if size % 2 == 0 else [size // 2]
    chunk = max(1, int(size / lid_speed))

    def profiles():
        v = sim.fields()[1][:, 0, :, :] / lid_speed  # (x, z, 3)
        u_line = np.concatenate([[0.0], v[mid, :, 0].mean(axis=0), [1.0]])  # u(z) on x = 1/2, lid at z = 1
        v_line = np.concatenate([[0.0], v[:, mid, 2].mean(axis=1), [0.0]])  # v(x) on z = 1/2
        return u_line, v_line

    snapshots = 1
    if case_storage() != "fp32":  # 16-bit storage: average the rounding's noise out of each pass's profiles
        snapshots = SIXTEEN_BIT_SNAPSHOTS
        settled = max(settled, SIXTEEN_BIT_SETTLED)
    between = max(1, chunk // snapshots)

    def pass_profiles():
        """One lid pass (chunk steps) on; its profiles at the end, or the mean of `snapshots` over it."""
        taken = []
        for k in range(snapshots):
            sim.advance(chunk - between * (snapshots - 1) if k == 0 else between)
            taken.append(profiles())
        return tuple(np.mean([t[j] for t in taken], axis=0) for j in range(2))

    last, steps, change = profiles(), 0, math.inf
    for _ in range(max_passes):
        now = pass_profiles()
        steps += chunk
        change = max(np.abs(now[0] - last[0]).max(), np.abs(now[1] - last[1]).max())
        last = now
        if change < settled:
            break
    seconds = time.perf_counter() - start
    u_line, v_line = last
    rows = []
    for name, line, at, ref in (("u on x = 1/2", u_line, GHIA_CAVITY["y"], reference["u"]),
                                ("v on z = 1/2", v_line, GHIA_CAVITY["x"], reference["v"])):
        at, ref = np.array(at)[1:-1], np.array(ref)[1:-1]  # the 15 interior points
        measured = np.interp(at, s, line)
        deviation = measured - ref
        k = int(np.argmax(np.abs(deviation)))
        extreme = int(np.argmax(np.abs(ref)))
        rows.append(CaseResult(f"cavity Re {reynolds:g} {size}^2, {name}", 0.0, float(measured[extreme]),
                               float(ref[extreme]), float(np.abs(deviation).max()), tolerance, steps, size * size,
                               seconds, device, f"value: at the table's extreme; error: the largest deviation / U, "
                               f"{deviation[k]:+.4f} at {at[k]:.4f}; U {lid_speed}, tau {0.5 + 3 * nu:.4f}, "
                               f"last pass changed {change:.1e} U" + ("" if change < settled else " (NOT steady)")))
    return rows


def faxen_midplane_factor(ratio: float) -> float:
    """Faxen's wall correction K = F / (6 pi mu a U) of a sphere translating parallel to two plane walls midway
    between them, ratio = a / l with l the distance from its centre to each wall (Faxen 1923; Happel & Brenner, Low
    Reynolds Number Hydrodynamics, 1965, eq. 7-4.39): K = 1 / (1 - 1.004 r + 0.418 r^3 + 0.21 r^4 - 0.169 r^5). A
    series in a / l, accurate to about a percent up to r ~ 0.4 and less so beyond."""
    r = ratio
    return 1.0 / (1.0 - 1.004 * r + 0.418 * r ** 3 + 0.21 * r ** 4 - 0.169 * r ** 5)


def translating_sphere_drag(radius: float, height: int, width: int, device: str, tau: float, steps: int):
    """A sphere moving at U (Re = 2 a U / nu = 0.1) along x on the mid-plane between walls normal to z, height nodes
    apart, in a box periodic in x and y of width nodes: (K = F / (6 pi mu a U), the mean fluid velocity / U, seconds),
    the force averaged over the last fifth of the run."""
    from ..core.simulation import Simulation

    nu = (tau - 0.5) / 3.0
    speed = 0.1 * nu / (2.0 * radius)
    data = {"scene": {"name": "sphere between walls"}, "domain": {"shape": [width, width, height], "walls": "z"},
            "fluid": {"tau": tau},
            "spheres": {"radius": radius, "positions": [[width / 2 - 0.37, width / 2 - 0.23, height / 2 - 0.5]],
                        "translation": "prescribed", "rotation": "fixed", "velocity": [speed, 0.0, 0.0]}}
    start = time.perf_counter()
    sim = Simulation(case_scene(data, "validate"), device)
    forces, means = [], []
    chunk = max(1, steps // 40)
    for _ in range(40):
        sim.advance(chunk)
        forces.append(sim.spheres.state()["hydro_force"][0][0])
        d = sim.diagnostics()
        means.append(d.momentum[0] / d.mass)
    drag = -float(np.mean(forces[-8:]))  # the lattice crossing makes the force ripple by ~0.5 %
    return drag / (6.0 * math.pi * nu * radius * speed), float(np.mean(means[-8:])) / speed, time.perf_counter() - start


def sphere_between_walls(radius: float, ratio: float, device: str, widths: tuple[float, float] = (4.0, 6.0),
                         tau: float = 1.0, tolerance: float = 0.03) -> CaseResult:
    """Stokes drag of a sphere translating parallel to two walls midway between them (walls 2 a / ratio apart), against
    Faxen's wall correction (faxen_midplane_factor).

    The box is periodic along the walls: the sphere's force drives a mean flow through it, u_s, which falls as
    1 / width^2 and lowers the drag in proportion. Two widths (widths times the wall distance) give K at two u_s / U;
    the value is K extrapolated linearly in u_s / U to u_s = 0, the unbounded slit of Faxen's result (measured at
    a = 3, ratio 0.5: K = 1.760 at width 4 H with u_s = 5.9 % of U, 1.801 at 6 H with 2.7 %).
    """
    height = int(round(2.0 * radius / ratio))
    nu = (tau - 0.5) / 3.0
    steps = int(3.0 * height ** 2 / nu)  # the channel's viscous time, three times
    runs = [translating_sphere_drag(radius, height, int(round(w * height)), device, tau, steps) for w in widths]
    (k1, m1, t1), (k2, m2, t2) = runs
    unbounded = k2 + (k2 - k1) * m2 / (m1 - m2)
    reference = faxen_midplane_factor(ratio)
    return CaseResult(f"sphere between walls, a/l = {ratio:g} (Faxen)", radius, unbounded, reference,
                      unbounded / reference - 1.0, tolerance, 2 * steps, int(height * (widths[1] * height) ** 2),
                      t1 + t2, device, f"K = {k1:.4f} at width {widths[0]:g} H (u_s / U = {m1:.4f}), {k2:.4f} at "
                      f"{widths[1]:g} H ({m2:.4f}); extrapolated to u_s = 0; H = {height}, tau {tau}")


def walls_suite(device: str, quick: bool) -> list:
    """The walls validation table: the square duct, the lid-driven cavity at Re = 100 and 1000, and a sphere between
    two walls (Faxen's correction).

    Tolerances: the duct's error falls as width^-2 (9.1e-4 at 16^2, 4.0e-4 at 24^2 measured); the cavity's is
    0.5 % of U at 48^2, Re = 100, and a wall half a node out of place would move the profiles by about 10 %.
    --quick: the duct at 16^2 and Re = 100 on 48^2 (CPU, seconds); full: the duct at 16^2 and 48^2, Re = 100 on
    128^2 and Re = 1000 on 256^2 (a GPU: Re = 1000 takes about 10^6 steps).
    """
    if quick:
        return [(square_duct, {"width": 16, "tolerance": 2e-3}),
                (lid_driven_cavity, {"reynolds": 100, "size": 48, "tolerance": 0.015}),
                (sphere_between_walls, {"radius": 3.0, "ratio": 0.5, "tolerance": 0.05})]
    return [(square_duct, {"width": 16, "tolerance": 2e-3}), (square_duct, {"width": 48, "tolerance": 3e-4}),
            (lid_driven_cavity, {"reynolds": 100, "size": 128, "tolerance": 0.01}),
            (lid_driven_cavity, {"reynolds": 1000, "size": 256, "tolerance": 0.01, "max_passes": 400}),
            (sphere_between_walls, {"radius": 6.0, "ratio": 1.0 / 3.0, "tolerance": 0.02}),
            (sphere_between_walls, {"radius": 6.0, "ratio": 0.5, "tolerance": 0.05})]
