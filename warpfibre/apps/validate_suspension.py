"""Validation cases of the rheology of suspensions: the relative viscosity read from the walls, the stresslet of a
torque-free sphere in shear against Batchelor (1970), and the two readings against each other."""

from __future__ import annotations

import math
import time

from ..setup.scene import scene_from_dict
from .validation import CaseResult


def _shear_run(data: dict, device: str, steps: int):
    from ..core.simulation import Simulation

    start = time.perf_counter()
    sim = Simulation(scene_from_dict(data, "validate suspension"), device)
    sim.advance(steps)
    return sim, time.perf_counter() - start


def couette_viscosity(height: int, device: str, tau: float = 0.8, tolerance: float = 1e-4) -> CaseResult:
    """Simple shear of the fluid alone between walls height nodes apart, started from rest and run for twelve decay
    times of its slowest mode: the relative viscosity read from the walls' shear stress (core.rheology) is 1, to
    the float32 round-off and the e^-12 left of the start-up."""
    from ..core.rheology import relative_viscosity

    nu = (tau - 0.5) / 3.0
    steps = int(12.0 * height ** 2 / (math.pi ** 2 * nu))
    data = {"domain": {"shape": [4, 4, height], "walls": "z"}, "fluid": {"tau": tau}, "shear": {"rate": 2e-4}}
    sim, seconds = _shear_run(data, device, steps)
    f = sim.derived.fluid
    (lower, upper) = (v[0] for v in f.wall_velocities[2])
    eta = relative_viscosity(sim.fields()[1], 2, 0, lower, upper, f.viscosity, f.shear_rate)
    return CaseResult(f"relative viscosity of the fluid, {height} nodes", 0.0, eta, 1.0, eta - 1.0, tolerance, steps,
                      16 * height, seconds, device, f"tau {tau}, rate {f.shear_rate:g}")


def sphere_stresslet(radius: float, box: int, height: int, device: str, tau: float = 1.0, steps: int | None = None,
                     tolerance: float = 0.03) -> CaseResult:
    """A torque-free sphere held on the mid-plane of simple shear u_x = rate z: its stresslet S_xz against
    Batchelor's S = (20/3) pi mu a^3 E (1970), E_xz = rate / 2, so S_xz = (10/3) pi mu a^3 rate. The walls stand
    height / 2 from the centre, the periodic width box (their confinement raises S by a few percent at 4 a).
    Reported value: S_xz / ((10/3) pi mu a^3 rate); the note gives the stresslet radius (S_xz / ...)^(1/3) a."""
    rate = 2e-4
    nu = (tau - 0.5) / 3.0
    steps = steps or int(1.2 * height ** 2 / nu)  # twelve e-folds of the slowest channel mode
    centre = [box / 2 - 0.5, box / 2 - 0.5, height / 2 - 0.5]
    data = {"domain": {"shape": [box, box, height], "walls": "z"}, "fluid": {"tau": tau}, "shear": {"rate": rate},
            "initial": {"kind": "couette"},
            "spheres": {"radius": radius, "positions": [centre], "translation": "fixed", "rotation": "free"}}
    sim, seconds = _shear_run(data, device, steps)
    s = sim.spheres.stresslets()[0]
    batchelor = 10.0 / 3.0 * math.pi * nu * radius ** 3 * rate
    value = s[0, 2] / batchelor
    return CaseResult("torque-free sphere in shear, stresslet S_xz (Batchelor)", radius, value, 1.0, value - 1.0,
                      tolerance, steps, box * box * height, seconds, device,
                      f"S_xz = {s[0, 2]:.5g}, S_zx = {s[2, 0]:.5g}, |S_xx| + |S_yy| + |S_zz| = "
                      f"{abs(s[0, 0]) + abs(s[1, 1]) + abs(s[2, 2]):.2g}; stresslet radius {value ** (1 / 3):.4f} a; "
                      f"box {box}x{box}x{height}, tau {tau}")


def viscosity_two_ways(radius: float, box: int, height: int, device: str, tau: float = 1.0, steps: int | None = None,
                       tolerance: float = 0.01) -> CaseResult:
    """One torque-free sphere on the mid-plane of a steady simple shear: the excess viscosity read from the walls,
    eta_r - 1, against the stresslet's share of the stress, S_xz / (V mu rate) (V the box), which a steady shear's
    momentum balance makes equal. Einstein's 2.5 phi is in the note (walls and a single sphere: not its setting)."""
    from ..core.rheology import relative_viscosity

    rate = 2e-4
    nu = (tau - 0.5) / 3.0
    steps = steps or int(1.2 * height ** 2 / nu)
    data = {"domain": {"shape": [box, box, height], "walls": "z"}, "fluid": {"tau": tau}, "shear": {"rate": rate},
            "initial": {"kind": "couette"},
            "spheres": {"radius": radius, "positions": [[box / 2 - 0.5, box / 2 - 0.5, height / 2 - 0.5]],
                        "translation": "fixed", "rotation": "free"}}
    sim, seconds = _shear_run(data, device, steps)
    f = sim.derived.fluid
    lower, upper = (v[0] for v in f.wall_velocities[2])
    excess = relative_viscosity(sim.fields()[1], 2, 0, lower, upper, f.viscosity, f.shear_rate) - 1.0
    volume = float(box * box * height)
    share = sim.spheres.stresslets()[0][0, 2] / (volume * f.viscosity * f.shear_rate)
    phi = 4.0 / 3.0 * math.pi * radius ** 3 / volume
    return CaseResult("one sphere in shear, eta_r - 1 (walls) / stresslet share", radius, excess, share,
                      excess / share - 1.0, tolerance, steps, int(volume), seconds, device,
                      f"eta_r - 1 = {excess:.5g} from the walls, {share:.5g} from the stresslet; Einstein 2.5 phi = "
                      f"{2.5 * phi:.5g} (phi {phi:.4g}); box {box}x{box}x{height}, tau {tau}")


def suspension_suite(device: str, quick: bool) -> list:
    """The suspension validation table (so far): the fluid's relative viscosity from the walls (1 to 1e-4), the
    stresslet of one torque-free sphere in shear against Batchelor (quick: a = 3 and 4 on the CPU at 6 %; full: a = 4
    and 6 at 3 %), and that sphere's excess viscosity from the walls against its stresslet's share (1 %). Einstein's
    dilute limit, Krieger-Dougherty and Jeffery's orbit are still to come."""
    if quick:
        return [(couette_viscosity, {"height": 24}),
                (sphere_stresslet, {"radius": 3.0, "box": 24, "height": 32, "steps": 2100, "tolerance": 0.06}),
                (sphere_stresslet, {"radius": 4.0, "box": 32, "height": 48, "steps": 4000, "tolerance": 0.06}),
                (viscosity_two_ways, {"radius": 3.0, "box": 24, "height": 32, "steps": 2400})]
    return [(couette_viscosity, {"height": 48}),
            (sphere_stresslet, {"radius": 4.0, "box": 40, "height": 64}),
            (sphere_stresslet, {"radius": 6.0, "box": 64, "height": 96}),
            (viscosity_two_ways, {"radius": 6.0, "box": 64, "height": 96})]
