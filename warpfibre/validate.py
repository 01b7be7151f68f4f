"""`warpfibre validate`: physics cases against analytical or published values, with the error against the run time.

Each case is a function returning a CaseResult (value, reference, error, tolerance, steps, wall time).
Tests call the same functions at small sizes; `warpfibre validate NAME [--quick]` runs the table of a
suite, prints it, writes it as JSON, and exits non-zero when a case misses its stated tolerance.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, replace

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
    samples: dict | None = None  # measured curves behind the value (e.g. theta, Omega of a doublet), for figures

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
                      tolerance: float = 0.02, retraction: float | None = None,
                      reynolds: float = 0.1) -> CaseResult:
    """Drag on a fixed sphere in a periodic box under a body force, against Hasimoto's dilute array (METHOD.md §7.2).

    The body force is chosen for the particle Reynolds number 2 a U_s / nu = reynolds (Stokes conditions; a fixed
    force would put a = 8 at Re = 2.7 and tau = 0.7 at Re = 8.6, where inertia adds drag). The fluid starts at the
    superficial velocity Hasimoto predicts for a_h = a, so only the local flow has to develop (~L^2 / (4 pi^2 nu));
    the drag is read against the superficial velocity of the same step, which holds quasi-statically while U_s
    still adjusts. Reported value: the drag radius a_h against a.
    """
    nu = (tau - 0.5) / 3.0
    phi = 4.0 / 3.0 * math.pi * radius ** 3 / box ** 3
    guess = reynolds * nu / (2.0 * radius)
    force = guess * 6.0 * math.pi * nu * radius * hasimoto_drag_factor(phi) / box ** 3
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
                      box ** 3, seconds, device,
                      f"F = {drag:.5g}, U_s = {superficial:.5g}, Re = {2 * radius * superficial / nu:.3g}, "
                      f"box {box}^3, tau {tau}")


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
        out = case(device=device, **kwargs)
        for r in out if isinstance(out, list) else [out]:  # a case may report several values of one run
            results.append(r)
            say(f"{r.case:<46} {r.radius:>4g} {r.value:>10.5g} {r.reference:>10.5g} {100 * r.error:>7.2f}% "
                f"{100 * r.tolerance:>5.2g}% {r.steps:>7} {r.nodes:>9} {r.wall_seconds:>8.1f}  "
                f"{'yes' if r.passed else 'NO'}" + (f"\n    {r.note}" if r.note else ""))
    return results


#: Arp & Mason (1977) C of a rigid sphere doublet in simple shear, by rod ratio j/a (METHOD.md §7.1; paper Table 1).
ARP_MASON = {1.2: 0.654, 1.5: 0.724, 2.0: 0.805}


def fit_doublet_coefficient(theta: np.ndarray, omega: np.ndarray, rate: float) -> float:
    """Least-squares C of Omega_y = (rate/2)(1 + C cos 2 theta), theta from the velocity-gradient axis."""
    c2 = np.cos(2.0 * theta)
    return float(np.sum((2.0 * omega / rate - 1.0) * c2) / np.sum(c2 * c2))


def doublet_in_shear(rod_ratio: float, radius: float, device: str, tolerance: float = 0.01,
                     box: tuple[int, int, int] | None = None, tau: float = 1.0, reynolds: float = 0.05,
                     samples: int = 60, tight: bool = False) -> CaseResult:
    """A rigid (welded) sphere doublet on the mid-plane of simple shear rotates at
    Omega_y = (rate/2)(1 + C cos 2 theta); C is fitted over one flip (theta from 95 to 265 degrees) and compared
    with Arp & Mason (paper Table 1).

    The fluid starts from the steady Couette profile, the doublet's axis in the x-z plane at 95 degrees from z.
    The walls stand 15 a + L/2 from the doublet's centre (L its length), the periodic width across the shear plane is
    14 a + 4: closer walls slow the flip and raise C (measured on an H200 at a = 4, j/a = 1.5: +4.6 % with the walls at
    3 a + L/2, +1.3 % at 15 a + L/2, +1.1 % with the width doubled as well). tight: the walls at 3 a + L/2 and a width
    of 6 a + 8 (the CPU quick version, with its looser tolerance).
    Returns the CaseResult with the samples (theta, 2 Omega_y / rate) behind the fit.
    """
    from .simulation import Simulation

    length = 2.0 * rod_ratio * radius + 2.0 * radius
    if box is None:
        box = ((int(2 * length + 8 * radius), int(6 * radius + 8), int(6 * radius + length)) if tight else
               (int(2 * length + 8 * radius), int(14 * radius + 4), int(30 * radius + length)))
    angle = np.radians(95.0)
    data = {"domain": {"shape": list(box), "walls": "z"}, "fluid": {"tau": tau},
            "shear": {"reynolds": reynolds, "length": radius}, "initial": {"kind": "couette"},
            "spheres": {"radius": radius},
            "fibres": {"count": 1, "spheres": 2, "joints": "stiff", "rod_ratio": rod_ratio,
                       "positions": [[n / 2 - 0.5 for n in box]], "directions": [[np.sin(angle), 0.0, np.cos(angle)]]}}
    start = time.perf_counter()
    sim = Simulation(scene_from_dict(data, "validate doublet"), device)
    rate = sim.derived.fluid.shear_rate
    c_ref = ARP_MASON[rod_ratio]
    flip = 2.0 * np.pi / np.sqrt(1.0 - c_ref ** 2) / rate  # time for theta to advance by pi
    chunk = max(1, int(flip * (170.0 / 180.0) / samples))
    thetas, omegas = [], []
    while True:
        sim.advance(chunk)
        state = sim.spheres.state()
        axis = state["position"][1] - state["position"][0]
        theta = np.arctan2(axis[0], axis[2]) % (2 * np.pi)  # from +z toward +x
        thetas.append(theta)
        omegas.append(state["angular_velocity"][:2, 1].mean())
        if theta > np.radians(265.0) or sim.step_index > 3 * flip:
            break
    seconds = time.perf_counter() - start
    c = fit_doublet_coefficient(np.array(thetas), np.array(omegas), rate)
    result = CaseResult(f"doublet in shear, C (j/a = {rod_ratio})", radius, c, c_ref, c / c_ref - 1.0, tolerance,
                        sim.step_index, int(np.prod(box)), seconds, device,
                        f"box {box[0]}x{box[1]}x{box[2]}, Re = {reynolds}, tau {tau}, {len(thetas)} samples")
    result.samples = {"theta": [float(t) for t in thetas], "omega_over_half_rate": [2.0 * w / rate for w in omegas]}
    return result


def doublet_suite(device: str, quick: bool) -> list:
    """The paper's Table 1 (Arp & Mason C for j/a = 1.2, 1.5, 2.0): a = 6 and 8 at 1 % on the GPU, with a = 3, 4 for
    the error against the run time; --quick: a = 3 (three nodes per radius) in a tight box on the CPU at a looser 8 %
    (measured: +5 % at j/a = 1.2, +3 % at 2.0, mostly the walls' confinement)."""
    if quick:
        return [(doublet_in_shear, dict(rod_ratio=r, radius=3.0, tolerance=0.08, tau=1.5, tight=True))
                for r in ARP_MASON]
    cases = []
    for a in (3.0, 4.0, 6.0, 8.0):
        for r in ARP_MASON:
            cases.append((doublet_in_shear, dict(rod_ratio=r, radius=a, tolerance=0.01 if a >= 6 else 0.05)))
    return cases


SUITES["doublet"] = doublet_suite


def _turbulence_suite(device: str, quick: bool) -> list:
    from .validate_turbulence import turbulence_suite  # its own module: it imports CaseResult from here

    return turbulence_suite(device, quick)


SUITES["turbulence"] = _turbulence_suite


def _stability_suite(device: str, quick: bool) -> list:
    from .validate_stability import stability_suite  # its own module: it imports CaseResult from here

    return stability_suite(device, quick)


SUITES["stability"] = _stability_suite


def plot_doublet_samples(results: list[CaseResult], path) -> bool:
    """The paper's Figure 2: 2 Omega_y / rate against theta for each case, with its fit and Arp & Mason's curve."""
    from .output import pyplot

    plt = pyplot()
    if plt is None:
        return False
    fig, ax = plt.subplots(figsize=(6, 4))
    theta = np.linspace(np.radians(90), np.radians(270), 200)
    for i, r in enumerate(results):
        if not r.samples:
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


# --- contacts (METHOD.md §5): granular runs without fluid, through warpfibre.particles ----------------------------

#: a = 6, rho_p = 3: the paper's spheres.
CONTACT_RADIUS, CONTACT_DENSITY = 6.0, 3.0


def _contact_params(**keys):
    """Contact parameters for the paper's spheres; viscosity (default 1/6) and v_max (default 0.01) as keys."""
    from .derive import contact_parameters
    from .scene import Contacts

    viscosity, v_max = keys.pop("viscosity", 1.0 / 6.0), keys.pop("v_max", 0.01)
    mass = CONTACT_DENSITY * 4.0 / 3.0 * math.pi * CONTACT_RADIUS ** 3
    return contact_parameters(Contacts(**keys), CONTACT_RADIUS, mass, viscosity, v_max), mass


def pair_run(device: str, params, mass: float, gap: float, speed: float, steps: int, substeps: int,
             force: float = 0.0, every_substep: bool = False, quiet_substeps: int | None = None) -> dict:
    """Two spheres of radius 6 on the x axis, gap apart, approaching at relative speed `speed` and pushed together
    by +-force, without fluid. Returns times, gaps, approach speeds (at every step, or every sub-step) and the
    final velocities. quiet_substeps: the adaptive sub-steps' count for a step without an engaged pair (steps
    only)."""
    from .particles import ADVANCE_ARGUMENTS, granular_update

    a = CONTACT_RADIUS
    x = np.array([[20.0, 20.0, 20.0], [20.0 + 2 * a + gap, 20.0, 20.0]])
    v = np.array([[0.5 * speed, 0.0, 0.0], [-0.5 * speed, 0.0, 0.0]])
    calls, per_call = (steps * substeps, 1) if every_substep else (steps, substeps)
    update, arrays = granular_update(x, np.full(2, a), np.full(2, mass), (64.0, 40.0, 40.0), params, device,
                                     per_call, velocity=v, quiet_substeps=quiet_substeps)
    arrays["load_force"].assign(np.array([[force, 0.0, 0.0], [-force, 0.0, 0.0]]))
    dt = 1.0 / substeps if every_substep else 1.0
    args = [arrays[k] for k in ADVANCE_ARGUMENTS]
    gaps, speeds = np.empty(calls), np.empty(calls)
    for k in range(calls):
        update.advance(*args, dt=dt)
        x, u = arrays["position"].numpy(), arrays["velocity"].numpy()
        gaps[k], speeds[k] = x[1, 0] - x[0, 0] - 2 * a, u[0, 0] - u[1, 0]
    return {"time": dt * np.arange(1, calls + 1), "gap": gaps, "speed": speeds, "velocity": arrays["velocity"].numpy()}


def head_on_collision(device: str, substeps: int | None = None, tolerance: float = 3e-3) -> CaseResult:
    """Repulsion alone, head-on at v_n = v_max = 0.01: restitution 1 (symplectic sub-steps, no dashpot) and the
    smallest gap h_r - v_n sqrt(m*/k_r) = h_r / 2 (METHOD.md §5.3), observed every sub-step. An overlap fails."""
    params, mass = _contact_params(lubrication=False)
    substeps = substeps or params.substeps
    start = time.perf_counter()
    run = pair_run(device, params, mass, 0.05, 0.01, 16, substeps, every_substep=True)
    seconds = time.perf_counter() - start
    restitution = (run["velocity"][1, 0] - run["velocity"][0, 0]) / 0.01  # separation over approach speed
    smallest = float(run["gap"].min())
    predicted = params.repulsion_range - 0.01 * math.sqrt(params.reduced_mass / params.stiffness)
    error = restitution - 1.0 if smallest > 0.0 else math.inf
    result = CaseResult("head-on collision, restitution", CONTACT_RADIUS, restitution, 1.0, error, tolerance,
                        16 * substeps, 0, seconds, device, f"{substeps} sub-steps (t_c / dt_s = "
                        f"{params.contact_time * substeps:.3g}), smallest gap {smallest:.4g} (spring law "
                        f"{predicted:.4g})")
    result.samples = {"smallest_gap": smallest, "predicted_gap": predicted, "repulsion_range": params.repulsion_range,
                      "momentum": float(mass * run["velocity"][:, 0].sum())}
    return result


def cloud_collisions(device: str, steps: int = 2800, tolerance: float = 1e-3, solver: str = "device") -> CaseResult:
    """27 spheres at volume fraction 0.33 in a periodic box with random velocities, repulsion only: the energy
    (kinetic at the positions' time, v + dt_s F / 2M, plus the spring potential) over 100+ collisions. Value: the
    energy ratio farthest from 1. Contacts are softer than the default (h_r = 0.025 a, v_max = 0.03: t_c = 7.9)
    so that many collisions fit in a CPU run; dt_s = t_c / 60. An overlap fails the case."""
    from .contacts import contact_forces, pair_gaps
    from .particles import ADVANCE_ARGUMENTS, granular_update

    params, mass1 = _contact_params(lubrication=False, repulsion_range=0.025, v_max=0.03)
    rng = np.random.default_rng(3)
    count, box = 27, 42.0
    grid = (np.arange(3) + 0.5) * box / 3
    x = np.array(np.meshgrid(grid, grid, grid)).reshape(3, -1).T + rng.uniform(-0.4, 0.4, (count, 3))
    v = rng.normal(0.0, 0.004, (count, 3))
    v -= v.mean(axis=0)
    mass, radius = np.full(count, mass1), np.full(count, CONTACT_RADIUS)
    dts, substeps = params.contact_time / 60, 10
    update, arrays = granular_update(x, radius, mass, (box,) * 3, params, device, substeps, solver=solver, velocity=v)
    args = [arrays[k] for k in ADVANCE_ARGUMENTS]
    pairs = np.array([(i, j) for i in range(count) for j in range(i + 1, count)])

    def energy():
        x, u = arrays["position"].numpy(), arrays["velocity"].numpy()
        f = contact_forces(x, u, np.zeros_like(x), mass, radius, pairs, params, np.full(3, box), -1, dts)
        _, h = pair_gaps(x, radius, pairs, np.full(3, box))
        potential = 0.5 * params.stiffness * (np.clip(params.repulsion_range - h, 0.0, None) ** 2).sum()
        return 0.5 * (mass[:, None] * (u + 0.5 * dts * f / mass[:, None]) ** 2).sum() + potential, h

    start = time.perf_counter()
    e0, h = energy()
    touching, collisions, smallest, worst = h < params.repulsion_range, 0, math.inf, 1.0
    for _ in range(steps):
        update.advance(*args, dt=substeps * dts)
        e, h = energy()
        now = h < params.repulsion_range
        collisions += int((now & ~touching).sum())
        touching = now
        smallest = min(smallest, float(h.min()))
        worst = e / e0 if abs(e / e0 - 1.0) > abs(worst - 1.0) else worst
    seconds = time.perf_counter() - start
    drift = float(np.abs((mass[:, None] * (arrays["velocity"].numpy() - v)).sum(axis=0)).max())
    result = CaseResult("dense cloud, energy over collisions", CONTACT_RADIUS, worst, 1.0,
                        worst - 1.0 if smallest > 0.0 else math.inf, tolerance, steps * substeps, 0, seconds, device,
                        f"{count} spheres, {collisions} collisions, smallest gap {smallest:.3g} (h_r = "
                        f"{params.repulsion_range:.3g}), momentum drift {drift:.2g}")
    result.samples = {"collisions": collisions, "smallest_gap": smallest, "momentum_drift": drift}
    return result


def squeeze_film_time(device: str, tolerance: float = 0.01, gap: float = 0.01) -> CaseResult:
    """Lubrication alone, a light pair (M = 1: inertia negligible, zeta dt_s / m* up to 1e4) pushed together by
    F = 0.2 from h0 = 0.9: the time to reach `gap` against t(h) = (6 pi mu a*^2 / F) [ln(h0/h) - (h0 - h)/h_c]."""
    params, _ = _contact_params(repulsion=False)
    force, h0 = 0.2, 0.9
    prefactor = 6 * math.pi * params.viscosity * (CONTACT_RADIUS / 2) ** 2
    law = prefactor / force * (math.log(h0 / gap) - (h0 - gap) / params.cutoff)
    start = time.perf_counter()
    run = pair_run(device, params, 1.0, h0, 0.0, int(law) + 20, 4, force=force)
    seconds = time.perf_counter() - start
    value = float(np.interp(-gap, -run["gap"], run["time"]))
    return CaseResult(f"squeeze film under F, t(h = {gap:g})", CONTACT_RADIUS, value, law, value / law - 1.0,
                      tolerance, 4 * len(run["time"]), 0, seconds, device,
                      f"F = {force}, h0 = {h0}, nu = 1/6, 4 sub-steps")


def pair_ode_smallest_gap(params, mass: float, gap: float, speed: float, duration: float) -> float:
    """Smallest gap over [0, duration] of the pair law m* dw/dt = -zeta(h) w - k_r (h_r - h)_+, dh/dt = -w
    (w: approach speed), integrated by RK4 with steps small against every time scale: the reference of
    contact_approach."""
    m, a_star = 0.5 * mass, CONTACT_RADIUS / 2

    def rate(h, w):
        force = 0.0
        if params.lubrication and h < params.cutoff:
            he = max(h, params.saturation_gap)
            force -= 6 * math.pi * params.viscosity * a_star ** 2 * (1 / he - 1 / params.cutoff) * w
        if params.repulsion and h < params.repulsion_range:
            force -= params.stiffness * (params.repulsion_range - h)
        return -w, force / m

    omega = math.sqrt(params.stiffness / m)
    h, w, t, smallest = gap, speed, 0.0, gap
    while t < duration:
        zeta = 6 * math.pi * params.viscosity * a_star ** 2 / max(h, params.saturation_gap)
        dt = min(0.05, 0.01 * m / zeta, duration - t)
        if h < 2 * params.repulsion_range:
            dt = min(dt, 0.005 / omega)
        k1 = rate(h, w)
        k2 = rate(h + 0.5 * dt * k1[0], w + 0.5 * dt * k1[1])
        k3 = rate(h + 0.5 * dt * k2[0], w + 0.5 * dt * k2[1])
        k4 = rate(h + dt * k3[0], w + dt * k3[1])
        h += dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        w += dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        t += dt
        smallest = min(smallest, h)
    return smallest


def contact_approach(device: str, speed: float, steps: int, tolerance: float = 0.01,
                     adaptive: bool = False) -> CaseResult:
    """Lubrication + repulsion, nu = 0.0048 (the paper's), k_r for v_max = 0.05: a pair approaching from h0 = 0.3 at
    `speed` (no load) is stopped by lubrication (slow) or by the repulsion (fast); its smallest gap, observed
    every sub-step, against the pair ODE integrated accurately. An overlap fails the case.

    adaptive: with the adaptive sub-steps (3 sub-steps in a quiet step, the repulsion's count once the gap is below
    the engage gap), observed every lattice step."""
    params, mass = _contact_params(viscosity=0.0048, v_max=0.05)
    if adaptive:
        params = replace(params, adaptive=True, rebuild_every=8)
    start = time.perf_counter()
    run = pair_run(device, params, mass, 0.3, speed, steps, params.substeps, every_substep=not adaptive,
                   quiet_substeps=3 if adaptive else None)
    seconds = time.perf_counter() - start
    smallest = float(run["gap"].min())
    reference = pair_ode_smallest_gap(params, mass, 0.3, speed, float(run["time"][-1]))
    error = smallest / reference - 1.0 if smallest > 0.0 else math.inf
    if adaptive:
        return CaseResult(f"approach at {speed:g}, adaptive sub-steps", CONTACT_RADIUS, smallest, reference, error,
                          tolerance, steps, 0, seconds, device, f"quiet steps 3 sub-steps, engaged "
                          f"{params.substeps} (gap < {params.engage_gap:.3g}); the steps column counts lattice steps")
    stopped = "lubrication" if reference > params.repulsion_range else "repulsion"
    return CaseResult(f"approach at {speed:g}, smallest gap", CONTACT_RADIUS, smallest, reference, error, tolerance,
                      steps * params.substeps, 0, seconds, device, f"stopped by {stopped}; k_r = "
                      f"{params.stiffness:.3g}, {params.substeps} sub-steps, h_r = {params.repulsion_range:.3g}")


def contacts_suite(device: str, quick: bool) -> list:
    """Granular contact cases without fluid: head-on restitution, cloud energy, squeeze-film law, approach speeds
    1e-4 .. 0.05 (quick: shorter slow approaches). The steps column counts particle sub-steps. Tolerances:
    restitution 3e-3 at the derived dt_s = t_c / 22.6 (O(dt_s^2): measured 0.8e-3 .. 1.7e-3 depending on the
    phase of entry), 3e-4 at 32 sub-steps, energy 1e-3, squeeze law 1 %, smallest gaps 1 % (measured < 0.1 %), also
    with the adaptive sub-steps."""
    slow = 600 if quick else 1500
    return [(head_on_collision, {}),
            (head_on_collision, dict(substeps=32, tolerance=3e-4)),
            (cloud_collisions, dict(steps=2800 if quick else 8000)),
            (squeeze_film_time, {}),
            (contact_approach, dict(speed=1e-4, steps=slow)),
            (contact_approach, dict(speed=1e-3, steps=slow)),
            (contact_approach, dict(speed=1e-2, steps=60)),
            (contact_approach, dict(speed=5e-2, steps=20)),
            (contact_approach, dict(speed=1e-3, steps=slow, adaptive=True))]


SUITES["contacts"] = contacts_suite
