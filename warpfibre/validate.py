"""`warpfibre validate`: physics cases against analytical or published values, with the error against the run time.

Each case is a function returning a CaseResult (value, reference, error, tolerance, steps, wall time).
Tests call the same functions at small sizes; `warpfibre validate NAME [--quick]` runs the table of a
suite, prints it, writes it as JSON, and exits non-zero when a case misses its stated tolerance.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from .scene import scene_from_dict


@dataclass
class CaseResult:
    """One validation case: what was measured, against what, how well, at what cost."""

    case: str
    radius: float
    value: float
    reference: float
    error: float  # relative
    tolerance: float  # relative
    steps: int
    nodes: int
    wall_seconds: float
    device: str
    note: str = ""

    @property
    def passed(self) -> bool:
        return bool(np.isfinite(self.error) and abs(self.error) <= self.tolerance)

    def to_dict(self) -> dict:
        return {**asdict(self), "passed": self.passed}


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


def _sphere_scene(radius: float, box: tuple[int, int, int], tau: float, spheres: dict, **sections) -> dict:
    centre = [n / 2 - 0.5 for n in box]
    data = {"domain": {"shape": list(box)}, "fluid": {"tau": tau},
            "spheres": {"radius": radius, "positions": [centre], **spheres}}
    data.update(sections)
    return data


def _run(data: dict, device: str, steps: int):
    from .simulation import Simulation

    start = time.perf_counter()
    sim = Simulation(scene_from_dict(data, "validate"), device)
    sim.advance(steps)
    return sim, time.perf_counter() - start


def spinning_sphere(radius: float, box: int, device: str, tau: float = 1.0, steps: int | None = None,
                    tolerance: float = 0.02, retraction: float | None = None) -> CaseResult:
    """Torque on a sphere held spinning in quiescent fluid, T = -8 pi mu a^3 Omega (METHOD.md §7.4).

    Reported value: the torque radius a_h = (|T| / (8 pi mu Omega))^(1/3) against a.
    """
    omega, nu = 1e-3 * 6.0 / radius, (tau - 0.5) / 3.0
    steps = steps or int(10 * radius ** 2 / nu)
    extra = {} if retraction is None else {"retraction": retraction}
    sim, seconds = _run(_sphere_scene(radius, (box,) * 3, tau, {"translation": "fixed", "rotation": "prescribed",
                                                                "angular_velocity": [0.0, 0.0, omega], **extra}),
                        device, steps)
    torque = sim.spheres.state()["hydro_torque"][0]
    a_h = (abs(torque[2]) / (8.0 * math.pi * nu * omega)) ** (1.0 / 3.0)
    return CaseResult("spinning sphere torque radius", radius, a_h, radius, a_h / radius - 1.0, tolerance, steps,
                      box ** 3, seconds, device, f"T_z = {torque[2]:.5g}, box {box}^3, tau {tau}")


def fixed_sphere_drag(radius: float, box: int, device: str, tau: float = 1.0, steps: int | None = None,
                      tolerance: float = 0.02, retraction: float | None = None) -> CaseResult:
    """Drag on a fixed sphere in a periodic box under a body force, against Hasimoto's dilute array (METHOD.md §7.2).

    The fluid starts at the superficial velocity Hasimoto predicts for a_h = a, so only the local flow has to
    develop (~L^2 / (4 pi^2 nu)); the drag is read against the superficial velocity of the same step, which holds
    quasi-statically while U_s still adjusts. Reported value: the drag radius a_h against a.
    """
    nu, force = (tau - 0.5) / 3.0, 2e-6
    phi = 4.0 / 3.0 * math.pi * radius ** 3 / box ** 3
    guess = force * box ** 3 / (6.0 * math.pi * nu * radius * hasimoto_drag_factor(phi))
    steps = steps or int(0.15 * box ** 2 / nu)  # six e-folds of the slowest box mode
    extra = {} if retraction is None else {"retraction": retraction}
    centre = [n / 2 - 0.5 + d for n, d in zip((box,) * 3, (0.13, 0.27, 0.0), strict=True)]  # off the node grid
    data = _sphere_scene(radius, (box,) * 3, tau, {"translation": "fixed", "rotation": "fixed", **extra},
                         initial={"kind": "uniform", "velocity": [guess, 0.0, 0.0]})
    data["fluid"]["body_force"] = [force, 0.0, 0.0]
    data["spheres"]["positions"] = [centre]
    sim, seconds = _run(data, device, steps)
    drag = sim.spheres.state()["hydro_force"][0][0]
    d = sim.diagnostics()
    superficial = d.momentum[0] / d.mass
    a_h = drag_hydrodynamic_radius(drag, superficial, nu, box)
    return CaseResult("fixed sphere drag radius (Hasimoto)", radius, a_h, radius, a_h / radius - 1.0, tolerance, steps,
                      box ** 3, seconds, device, f"F = {drag:.5g}, U_s = {superficial:.5g}, box {box}^3, tau {tau}")


def sphere_in_shear(radius: float, box: int, height: int, device: str, steps: int | None = None,
                    tolerance: float = 0.01) -> CaseResult:
    """A torque-free sphere on the mid-plane of simple shear spins at Omega = shear rate / 2 (METHOD.md §7.4)."""
    rate, tau = 2e-4, 1.0
    nu = (tau - 0.5) / 3.0
    steps = steps or int(1.2 * height ** 2 / nu)  # twelve e-folds of the slowest channel mode
    data = _sphere_scene(radius, (box, box, height), tau, {"translation": "fixed", "rotation": "free"},
                         shear={"rate": rate})
    data["domain"]["walls"] = "z"
    sim, seconds = _run(data, device, steps)
    omega = sim.spheres.state()["angular_velocity"][0][1]
    value = omega / (0.5 * rate)
    return CaseResult("torque-free sphere in shear, Omega / (rate/2)", radius, value, 1.0, value - 1.0, tolerance,
                      steps, box * box * height, seconds, device, f"box {box}x{box}x{height}, Re = "
                      f"{rate * radius ** 2 / nu:.3g}")


def sphere_suite(device: str, quick: bool) -> list:
    """The [spheres] validation table: (case function, arguments) for a = 3, 4, 6, 8 (quick: 3 and 4, small boxes).

    Tolerances: 2 % on the drag and torque radii at a >= 6 (the calibration target), 4 % below; 1 % on the
    rotation in shear. --quick runs on the CPU in minutes with looser stated tolerances (5 %, 5 %, 2 %).
    """
    if quick:
        return [(spinning_sphere, dict(radius=3.0, box=24, steps=400, tolerance=0.05)),
                (spinning_sphere, dict(radius=4.0, box=32, steps=500, tolerance=0.05)),
                (fixed_sphere_drag, dict(radius=3.0, box=24, steps=500, tolerance=0.05)),
                (fixed_sphere_drag, dict(radius=4.0, box=32, steps=800, tolerance=0.05)),
                (sphere_in_shear, dict(radius=3.0, box=24, height=32, steps=2100, tolerance=0.02))]
    cases = []
    for a, box in ((3.0, 32), (4.0, 40), (6.0, 64), (8.0, 80)):
        tol = 0.02 if a >= 6 else 0.04
        cases.append((spinning_sphere, dict(radius=a, box=box, tolerance=tol)))
        cases.append((fixed_sphere_drag, dict(radius=a, box=box, tolerance=tol)))
    cases.append((fixed_sphere_drag, dict(radius=6.0, box=64, tau=0.7, tolerance=0.02)))
    for a, box, height in ((3.0, 32, 48), (4.0, 40, 64), (6.0, 64, 96)):
        cases.append((sphere_in_shear, dict(radius=a, box=box, height=height, tolerance=0.01)))
    return cases


SUITES = {"sphere": sphere_suite}


def run_suite(name: str, device: str, quick: bool, say=print) -> list[CaseResult]:
    """Run a validation suite case by case, printing each row as it finishes."""
    results = []
    say(f"{'case':<46} {'a':>4} {'value':>10} {'reference':>10} {'error':>8} {'tol':>6} {'steps':>7} "
        f"{'nodes':>9} {'wall s':>8}  ok")
    for case, kwargs in SUITES[name](device, quick):
        r = case(device=device, **kwargs)
        results.append(r)
        say(f"{r.case:<46} {r.radius:>4g} {r.value:>10.5g} {r.reference:>10.5g} {100 * r.error:>7.2f}% "
            f"{100 * r.tolerance:>5.1f}% {r.steps:>7} {r.nodes:>9} {r.wall_seconds:>8.1f}  "
            f"{'yes' if r.passed else 'NO'}")
    return results
