"""Validation cases of spheres and doublets in fluid: the torque on a spinning sphere, the drag against Hasimoto,
the rotation in shear, and Arp & Mason's rigid doublet in shear (the paper's Table 1, Figure 2)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..setup.analytic import drag_hydrodynamic_radius, sangani_acrivos_drag_factor
from .validation import CaseResult, case_scene


def _sphere_scene(radius: float, box: tuple[int, int, int], tau: float, spheres: dict, **sections) -> dict:
    centre = [n / 2 - 0.5 for n in box]
    data = {"domain": {"shape": list(box)}, "fluid": {"tau": tau},
            "spheres": {"radius": radius, "positions": [centre], **spheres}}
    data.update(sections)
    return data


def _run(data: dict, device: str, steps: int):
    from ..core.simulation import Simulation

    start = time.perf_counter()
    sim = Simulation(case_scene(data, "validate"), device)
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


def _drag_run(radius: float, box: int, device: str, tau: float, steps: int | None, retraction: float | None,
              reynolds: float) -> tuple[float, float, float, int, float]:
    """A fixed sphere in a periodic cube under a body force (fixed_sphere_drag): (drag, superficial velocity, nu,
    steps, seconds)."""
    nu = (tau - 0.5) / 3.0
    phi = 4.0 / 3.0 * math.pi * radius ** 3 / box ** 3
    guess = reynolds * nu / (2.0 * radius)
    force = guess * 6.0 * math.pi * nu * radius * sangani_acrivos_drag_factor(phi) / box ** 3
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
    return drag, d.momentum[0] / d.mass, nu, steps, seconds


def fixed_sphere_drag(radius: float, box: int, device: str, tau: float = 1.0, steps: int | None = None,
                      tolerance: float = 0.02, retraction: float | None = None,
                      reynolds: float = 0.1) -> CaseResult:
    """Drag on a fixed sphere in a periodic box under a body force, against the Sangani-Acrivos series of simple
    cubic arrays (METHOD.md §7.2; Hasimoto's in the dilute limit).

    The body force is chosen for the particle Reynolds number 2 a U_s / nu = reynolds (Stokes conditions; a fixed
    force would put a = 8 at Re = 2.7 and tau = 0.7 at Re = 8.6, where inertia adds drag). The fluid starts at the
    superficial velocity the series predicts for a_h = a, so only the local flow has to develop (~L^2 / (4 pi^2 nu));
    the drag is read against the superficial velocity of the same step, which holds quasi-statically while U_s
    still adjusts. Reported value: the drag radius a_h against a (analytic.drag_hydrodynamic_radius).
    """
    drag, superficial, nu, steps, seconds = _drag_run(radius, box, device, tau, steps, retraction, reynolds)
    a_h = drag_hydrodynamic_radius(drag, superficial, nu, box)
    return CaseResult("fixed sphere drag radius (Sangani-Acrivos)", radius, a_h, radius, a_h / radius - 1.0, tolerance,
                      steps, box ** 3, seconds, device,
                      f"F = {drag:.5g}, U_s = {superficial:.5g}, Re = {2 * radius * superficial / nu:.3g}, "
                      f"box {box}^3, tau {tau}")


def array_drag(radius: float, volume_fraction: float, device: str, tau: float = 1.0, steps: int | None = None,
               tolerance: float = 0.05) -> CaseResult:
    """The drag factor K = F / (6 pi mu a U_s) of a simple cubic array (one fixed sphere in a periodic cube of side
    L = a (4 pi / (3 phi))^(1/3), rounded to whole nodes) against the Sangani-Acrivos series at the cube's phi.
    The error holds the input radius's offset from the hydrodynamic one (a_h != a: K grows with a_h at a rate
    that rises with phi) and, past phi ~ 0.2, the series' truncation; the drag radius solved from the run is in the
    note, the same in every box to the extent that a_h does not depend on phi."""
    box = int(round(radius * (4.0 * math.pi / (3.0 * volume_fraction)) ** (1.0 / 3.0)))
    drag, superficial, nu, steps, seconds = _drag_run(radius, box, device, tau, steps, None, 0.1)
    phi = 4.0 / 3.0 * math.pi * radius ** 3 / box ** 3
    measured = drag / (6.0 * math.pi * nu * radius * superficial)
    reference = sangani_acrivos_drag_factor(phi)
    a_h = drag_hydrodynamic_radius(drag, superficial, nu, box)
    return CaseResult(f"array drag K, phi {phi:.3g} (Sangani-Acrivos)", radius, measured, reference,
                      measured / reference - 1.0, tolerance, steps, box ** 3, seconds, device,
                      f"box {box}^3, a_h / a = {a_h / radius:.4f}, tau {tau}")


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
    rotation in shear; the array drag table ARRAY_DRAG says its own. --quick runs on the CPU in minutes with looser
    stated tolerances (5 %, 5 %, 2 %; ARRAY_DRAG_QUICK).
    """
    if quick:
        return [(spinning_sphere, dict(radius=3.0, box=24, steps=400, tolerance=0.05)),
                (spinning_sphere, dict(radius=4.0, box=32, steps=500, tolerance=0.05)),
                (fixed_sphere_drag, dict(radius=3.0, box=24, steps=500, tolerance=0.05)),
                (fixed_sphere_drag, dict(radius=4.0, box=32, steps=800, tolerance=0.05)),
                (sphere_in_shear, dict(radius=3.0, box=24, height=32, steps=2100, tolerance=0.02)),
                *ARRAY_DRAG_QUICK]
    cases = []
    for a, box in ((3.0, 32), (4.0, 40), (6.0, 64), (8.0, 80)):
        tol = 0.02 if a >= 6 else 0.04
        cases.append((spinning_sphere, dict(radius=a, box=box, tolerance=tol)))
        cases.append((fixed_sphere_drag, dict(radius=a, box=box, tolerance=tol)))
    cases.append((fixed_sphere_drag, dict(radius=6.0, box=64, tau=0.7, tolerance=0.02)))
    for a, box, height in ((3.0, 32, 48), (4.0, 40, 64), (6.0, 64, 96)):
        cases.append((sphere_in_shear, dict(radius=a, box=box, height=height, tolerance=0.01)))
    return cases + ARRAY_DRAG


#: The drag table of simple cubic arrays against the Sangani-Acrivos series, phi = 0.001 .. 0.34. A radius per phi
#: keeps the cube at least 2a + 4 nodes wide (the sphere box); a = 14 in a 32^3 cube reaches phi = 0.35. The error
#: of K carries the radius's offset amplified (2.3 a_h/a - 1 at phi = 0.05) and, past phi ~ 0.2, the series'
#: truncation (a few percent at 0.34). Quick, measured on the CPU: +4.6 and +6.7 % at a = 3 (a_h / a = 1.029),
#: +4.2 % at a = 4, -0.7 % at a = 8, +3.8 % at a = 14 (phi 0.35).
ARRAY_DRAG_QUICK = [(array_drag, dict(radius=3.0, volume_fraction=0.01, tolerance=0.08)),
                    (array_drag, dict(radius=3.0, volume_fraction=0.05, tolerance=0.08)),
                    (array_drag, dict(radius=4.0, volume_fraction=0.1, tolerance=0.08)),
                    (array_drag, dict(radius=8.0, volume_fraction=0.2, tolerance=0.05)),
                    (array_drag, dict(radius=14.0, volume_fraction=0.34, tolerance=0.08))]
ARRAY_DRAG = [(array_drag, dict(radius=6.0, volume_fraction=phi, tolerance=0.03 if phi <= 0.2 else 0.08))
              for phi in (0.001, 0.01, 0.05, 0.1, 0.2)] + [
    (array_drag, dict(radius=14.0, volume_fraction=0.34, tolerance=0.08))]


#: Arp & Mason (1977) C of a rigid sphere doublet in simple shear, by rod ratio j/a (METHOD.md §7.1; paper Table 1).
#: j/a = 1, touching spheres: Arp & Mason's effective axis ratio r_e = 1.98 of a doublet of touching spheres (after
#: the exact solution of Nir & Acrivos 1973), C = (r_e^2 - 1) / (r_e^2 + 1) = 0.593; METHOD.md §4.1 has the same
#: value as C_0 + 0.165 at d/a = 2.
ARP_MASON = {1.0: 0.593, 1.2: 0.654, 1.5: 0.724, 2.0: 0.805}


def fit_doublet_coefficient(theta: np.ndarray, omega: np.ndarray, rate: float) -> float:
    """Least-squares C of Omega_y = (rate/2)(1 + C cos 2 theta), theta from the velocity-gradient axis: the mean
    rotation rate held at Jeffery's rate/2."""
    c2 = np.cos(2.0 * theta)
    return float(np.sum((2.0 * omega / rate - 1.0) * c2) / np.sum(c2 * c2))


def fit_doublet_with_mean(theta: np.ndarray, omega: np.ndarray, rate: float) -> tuple[float, float]:
    """Least-squares (C, m) of Omega_y = m (rate/2)(1 + C cos 2 theta): the mean rate fitted too, so that a deficit
    of the mean (m < 1: the walls, the finite Reynolds number, the resolution) does not go into C."""
    design = np.column_stack([np.ones_like(theta), np.cos(2.0 * theta)])
    (mean, amplitude), *_ = np.linalg.lstsq(design, 2.0 * np.asarray(omega) / rate, rcond=None)
    return float(amplitude / mean), float(mean)


def jeffery_time(theta_from: float, theta_to: float, rate: float, c: float, mean: float = 1.0) -> float:
    """Time for theta to go from theta_from to theta_to (radians, within one flip) under dtheta/dt = m (rate/2)(1 +
    C cos 2 theta), by quadrature."""
    grid = np.linspace(theta_from, theta_to, 4001)
    speed = mean * 0.5 * rate * (1.0 + c * np.cos(2.0 * grid))
    return float(np.trapezoid(1.0 / speed, grid))


@dataclass
class RigidFibreRun:
    """The samples of rigid_fibre_in_shear: theta (radians from +z toward +x, unwrapped), omega (Omega_y), steps,
    the shear rate, the wall time and the box."""

    theta: np.ndarray
    omega: np.ndarray
    steps: np.ndarray
    rate: float
    seconds: float
    box: tuple[int, int, int]


def rigid_fibre_in_shear(spheres: int, rod_ratio: float, radius: float, device: str, c_guess: float,
                         box: tuple[int, int, int] | None = None, tau: float = 1.0, reynolds: float = 0.05,
                         samples: int = 60, tight: bool = False, flips: int = 1) -> RigidFibreRun:
    """Run a welded fibre of `spheres` spheres on the mid-plane of simple shear (walls normal to z, flow along x),
    its axis in the x-z plane starting 95 degrees from z, and sample its orientation and rotation rate until it has
    turned through `flips` half-turns (to 95 + 180 flips - 10 degrees). c_guess (the expected C) spaces the samples.

    The fluid starts from the steady Couette profile. The walls stand 15 a + L/2 from the fibre's centre (L its
    length), the periodic width across the shear plane is 14 a + 4: closer walls slow the flip and raise C (measured
    on an H200 at a = 4, j/a = 1.5: +4.6 % with the walls at 3 a + L/2, +1.3 % at 15 a + L/2, +1.1 % with the width
    doubled as well). tight: the walls at 3 a + L/2 and a width of 6 a + 8 (the CPU quick versions)."""
    from ..core.simulation import Simulation

    length = 2.0 * rod_ratio * radius * (spheres - 1) + 2.0 * radius
    if box is None:
        box = ((int(2 * length + 8 * radius), int(6 * radius + 8), int(6 * radius + length)) if tight else
               (int(2 * length + 8 * radius), int(14 * radius + 4), int(30 * radius + length)))
    angle = np.radians(95.0)
    data = {"domain": {"shape": list(box), "walls": "z"}, "fluid": {"tau": tau},
            "shear": {"reynolds": reynolds, "length": radius}, "initial": {"kind": "couette"},
            "spheres": {"radius": radius},
            "fibres": {"count": 1, "spheres": spheres, "joints": "stiff", "rod_ratio": rod_ratio,
                       "positions": [[n / 2 - 0.5 for n in box]], "directions": [[np.sin(angle), 0.0, np.cos(angle)]]}}
    start = time.perf_counter()
    sim = Simulation(case_scene(data, "validate rigid fibre"), device)
    rate = sim.derived.fluid.shear_rate
    flip = 2.0 * np.pi / np.sqrt(1.0 - c_guess ** 2) / rate  # time for theta to advance by pi
    end = np.radians(95.0 + 180.0 * flips - 10.0)
    chunk = max(1, int(flip * flips * (170.0 / 180.0) / (samples * flips)))
    thetas, omegas, times = [], [], []
    while True:
        sim.advance(chunk)
        state = sim.spheres.state()
        axis = state["position"][spheres - 1] - state["position"][0]
        theta = np.arctan2(axis[0], axis[2]) % (2 * np.pi)  # from +z toward +x
        if thetas:
            theta = thetas[-1] + (theta - thetas[-1] + np.pi) % (2 * np.pi) - np.pi  # unwrapped
        thetas.append(theta)
        omegas.append(state["angular_velocity"][:spheres, 1].mean())
        times.append(float(sim.step_index))
        if theta > end or sim.step_index > 3 * flip * flips:
            break
    return RigidFibreRun(np.array(thetas), np.array(omegas), np.array(times), rate, time.perf_counter() - start,
                         tuple(box))


def doublet_in_shear(rod_ratio: float, radius: float, device: str, tolerance: float = 0.01,
                     box: tuple[int, int, int] | None = None, tau: float = 1.0, reynolds: float = 0.05,
                     samples: int = 60, tight: bool = False) -> CaseResult:
    """A rigid (welded) sphere doublet on the mid-plane of simple shear rotates at
    Omega_y = (rate/2)(1 + C cos 2 theta); C is fitted over one flip (theta from 95 to 265 degrees) and compared
    with Arp & Mason (paper Table 1).

    The run and its box: rigid_fibre_in_shear (tight: the CPU quick version, with its looser tolerance).
    Returns two CaseResults of the one run: C with the mean rate held at rate/2 (with the samples theta,
    2 Omega_y / rate behind the fit) and C with the mean fitted too (fit_doublet_with_mean); the first's note compares
    the flip time measured (from 100 to 260 degrees, scaled to a flip) with what each fit's orbit predicts.
    """
    c_ref = ARP_MASON[rod_ratio]
    run = rigid_fibre_in_shear(2, rod_ratio, radius, device, c_ref, box, tau, reynolds, samples, tight)
    theta, omega, times, rate, seconds, box = run.theta, run.omega, run.steps, run.rate, run.seconds, run.box
    c = fit_doublet_coefficient(theta, omega, rate)
    c_free, mean = fit_doublet_with_mean(theta, omega, rate)
    # the period: the time from 100 to 260 degrees, measured and as each fit's orbit predicts it, scaled to a flip
    window = np.radians([100.0, 260.0])
    measured = float(np.diff(np.interp(window, theta, times))[0]) if theta[-1] > window[1] else float("nan")
    to_flip = jeffery_time(0.0, np.pi, rate, c_ref) / jeffery_time(*window, rate, c_ref)
    fixed_period, free_period = (jeffery_time(*window, rate, c), jeffery_time(*window, rate, c_free, mean))
    period = (f"flip {measured * to_flip * rate:.4g} / rate measured; the fits' orbits "
              f"{fixed_period * to_flip * rate:.4g} ({fixed_period / measured - 1:+.2%}, mean held) and "
              f"{free_period * to_flip * rate:.4g} ({free_period / measured - 1:+.2%}, mean fitted); Arp & Mason "
              f"{2 * np.pi / np.sqrt(1 - c_ref ** 2):.4g}")
    where = f"box {box[0]}x{box[1]}x{box[2]}, Re = {reynolds}, tau {tau}, {len(theta)} samples"
    common = (radius, c_ref, tolerance, int(times[-1]), int(np.prod(box)), seconds, device)
    held = CaseResult(f"doublet in shear, C (j/a = {rod_ratio})", common[0], c, c_ref, c / c_ref - 1.0, *common[2:],
                      f"{where}; mean rate held at rate/2; {period}")
    held.samples = {"theta": [float(t) for t in theta], "omega_over_half_rate": [2.0 * w / rate for w in omega],
                    "step": [float(t) for t in times], "rate": rate}
    free = CaseResult(f"doublet in shear, C with the mean fitted (j/a = {rod_ratio})", common[0], c_free, c_ref,
                      c_free / c_ref - 1.0, *common[2:], f"{where}; mean rate {mean:.4f} of rate/2")
    free.samples = {"mean_rate_over_half_rate": mean, "flip_measured": measured * to_flip,
                    "flip_mean_held": fixed_period * to_flip, "flip_mean_fitted": free_period * to_flip}
    return [held, free]


def doublet_suite(device: str, quick: bool) -> list:
    """The paper's Table 1 (Arp & Mason C for j/a = 1.2, 1.5, 2.0) and the touching doublet (j/a = 1): a = 6 and 8 at
    1 % on the GPU, a = 6 at tau = 0.7 and 1.5 too, with a = 3, 4 for the error against the run time; each run gives
    C with the mean rate held and fitted; --quick: a = 3 (three nodes per radius) in a tight box on the CPU at a looser
    8 % (measured: +6.7 % at j/a = 1.0, +5.8 % at 1.2, +3.7 % at 2.0, mostly the walls' confinement)."""
    if quick:
        return [(doublet_in_shear, dict(rod_ratio=r, radius=3.0, tolerance=0.08, tau=1.5, tight=True))
                for r in ARP_MASON]
    cases = []
    for a in (3.0, 4.0, 6.0, 8.0):
        for r in ARP_MASON:
            cases.append((doublet_in_shear, dict(rod_ratio=r, radius=a, tolerance=0.01 if a >= 6 else 0.05)))
    for tau in (0.7, 1.5):  # the error against tau at a = 6 (tau = 1 above)
        for r in ARP_MASON:
            cases.append((doublet_in_shear, dict(rod_ratio=r, radius=6.0, tau=tau, tolerance=0.01)))
    return cases


def plot_doublet_samples(results: list[CaseResult], path) -> bool:
    """The paper's Figure 2: 2 Omega_y / rate against theta for each case, with its fit and Arp & Mason's curve."""
    from ..io.output import pyplot

    plt = pyplot()
    if plt is None:
        return False
    fig, ax = plt.subplots(figsize=(6, 4))
    theta = np.linspace(np.radians(90), np.radians(270), 200)
    for i, r in enumerate(results):
        if not r.samples or "theta" not in r.samples:  # the mean-fitted row of a run carries no samples of its own
            continue
        colour = f"C{i}"
        t = np.array(r.samples["theta"])
        ax.plot(np.degrees(t), r.samples["omega_over_half_rate"], "o", ms=3, color=colour,
                label=f"a = {r.radius:g}, {r.case.split('(')[1].rstrip(')')}: C = {r.value:.3f}")
        ax.plot(np.degrees(theta), 1 + r.value * np.cos(2 * theta), "-", color=colour, lw=1)
        ax.plot(np.degrees(theta), 1 + r.reference * np.cos(2 * theta), ":", color=colour, lw=1)
    ax.set_xlabel("theta (degrees from the velocity-gradient axis)")
    ax.set_ylabel("Omega_y / (shear rate / 2)")
    ax.set_title("rigid doublet in shear: fit (solid), Arp & Mason (dotted)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return True
