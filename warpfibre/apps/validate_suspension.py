"""Validation cases of the rheology of suspensions: the relative viscosity read from the walls, the stresslet of a
torque-free sphere in shear against Batchelor (1970), and the two readings against each other."""

from __future__ import annotations

import math
import time

import numpy as np

from .validation import CaseResult, case_scene, case_storage


def _shear_run(data: dict, device: str, steps: int):
    from ..core.simulation import Simulation

    start = time.perf_counter()
    sim = Simulation(case_scene(data, "validate suspension"), device)
    sim.advance(steps)
    return sim, time.perf_counter() - start


#: Wall readings averaged over this many consecutive steps in 16-bit storage: its stochastic rounding leaves a noise
#: of 2.8e-4 in a snapshot's eta_r, uncorrelated from step to step (lag-one correlation 0.04), 1.8 % of one a = 3
#: sphere's excess (fp16s, CPU); 64 steps bring the mean within 0.2 %.
SIXTEEN_BIT_WALL_READINGS = 64


def steady_wall_viscosity(sim, viscosity: float, rate: float) -> float:
    """eta_r from the walls of a steady shear (core.rheology.relative_viscosity): one reading in float32, the mean
    of SIXTEEN_BIT_WALL_READINGS consecutive steps' in 16-bit storage (it advances the simulation by as many)."""
    from ..core.rheology import relative_viscosity

    lower, upper = sim.derived.fluid.wall_velocities[2]
    count = 1 if case_storage() == "fp32" else SIXTEEN_BIT_WALL_READINGS
    readings = []
    for k in range(count):
        if k:
            sim.advance(1)
        readings.append(relative_viscosity(sim.fluid.wall_populations(0, 2), 2, 0, lower, upper, viscosity, rate))
    return float(np.mean(readings))


def couette_viscosity(height: int, device: str, tau: float = 0.8, tolerance: float = 1e-4) -> CaseResult:
    """Simple shear of the fluid alone between walls height nodes apart, started from rest and run for twelve decay
    times of its slowest mode: the relative viscosity read from the walls' shear stress (core.rheology) is 1, to
    the float32 round-off and the e^-12 left of the start-up."""

    nu = (tau - 0.5) / 3.0
    steps = int(12.0 * height ** 2 / (math.pi ** 2 * nu))
    data = {"domain": {"shape": [4, 4, height], "walls": "z"}, "fluid": {"tau": tau}, "shear": {"rate": 2e-4}}
    sim, seconds = _shear_run(data, device, steps)
    f = sim.derived.fluid
    eta = steady_wall_viscosity(sim, f.viscosity, f.shear_rate)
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
                       tolerance: float = 0.01, rate: float = 2e-4) -> CaseResult:
    """One torque-free sphere on the mid-plane of a steady simple shear: the excess viscosity read from the walls,
    eta_r - 1, against the stresslet's share of the stress, S_xz / (V mu rate) (V the box), which a steady shear's
    momentum balance makes equal. Einstein's 2.5 phi is in the note (walls and a single sphere: not its setting)."""

    nu = (tau - 0.5) / 3.0
    steps = steps or int(1.2 * height ** 2 / nu)
    data = {"domain": {"shape": [box, box, height], "walls": "z"}, "fluid": {"tau": tau}, "shear": {"rate": rate},
            "initial": {"kind": "couette"},
            "spheres": {"radius": radius, "positions": [[box / 2 - 0.5, box / 2 - 0.5, height / 2 - 0.5]],
                        "translation": "fixed", "rotation": "free"}}
    sim, seconds = _shear_run(data, device, steps)
    f = sim.derived.fluid
    excess = steady_wall_viscosity(sim, f.viscosity, f.shear_rate) - 1.0
    volume = float(box * box * height)
    share = sim.spheres.stresslets()[0][0, 2] / (volume * f.viscosity * f.shear_rate)
    phi = 4.0 / 3.0 * math.pi * radius ** 3 / volume
    return CaseResult("one sphere in shear, eta_r - 1 (walls) / stresslet share", radius, excess, share,
                      excess / share - 1.0, tolerance, steps, int(volume), seconds, device,
                      f"eta_r - 1 = {excess:.5g} from the walls, {share:.5g} from the stresslet; Einstein 2.5 phi = "
                      f"{2.5 * phi:.5g} (phi {phi:.4g}); box {box}x{box}x{height}, tau {tau}")


def krieger_dougherty(volume_fraction: float, maximum: float = 0.63, intrinsic: float = 2.5) -> float:
    """eta_r = (1 - phi / phi_m)^(-[eta] phi_m), Krieger & Dougherty (1959): an empirical fit to experiments and
    Stokesian dynamics of hard-sphere suspensions (phi_m = 0.63, [eta] = 2.5: Einstein's limit at small phi)."""
    return (1.0 - volume_fraction / maximum) ** (-intrinsic * maximum)


def _sheared_spheres(radius: float, box: int, volume_fraction: float, device: str, tau: float, reynolds: float,
                     samples: int, gap: float):
    """Free, neutrally buoyant spheres placed at random (seeded) at volume fraction phi in a cube of side box with
    walls normal to z, in simple shear at the particle Reynolds number rate a^2 / nu = reynolds, with [contacts].
    The flow starts from the Couette profile and runs 1.2 H^2 / nu (twelve e-folds of the slowest channel mode).
    Returns (phi placed, eta_r - 1 from the walls and from the particle stress (apps.runner.particle_stress), each
    (mean, standard deviation) over the second half's samples, spheres, steps, seconds)."""
    from ..core.rheology import relative_viscosity
    from ..core.simulation import SceneView, Simulation
    from .runner import particle_stress

    steps = int(1.2 * box ** 2 / ((tau - 0.5) / 3.0))
    data = {"domain": {"shape": [box, box, box], "walls": "z"}, "fluid": {"tau": tau},
            "shear": {"reynolds": reynolds, "length": radius}, "initial": {"kind": "couette"},
            "spheres": {"radius": radius, "density_ratio": 1.0, "arrangement": "random",
                        "volume_fraction": volume_fraction, "gap": gap},
            "contacts": {}}
    start = time.perf_counter()
    sim = Simulation(case_scene(data, "validate suspension"), device)
    f = sim.derived.fluid
    lower, upper = f.wall_velocities[2]
    chunk = max(1, steps // samples)
    walls, particles = [], []
    for k in range(samples):
        sim.advance(chunk)
        if k >= samples // 2:
            walls.append(relative_viscosity(sim.fluid.wall_populations(0, 2), 2, 0, lower, upper, f.viscosity,
                                            f.shear_rate) - 1.0)
            particles.append(particle_stress(SceneView(sim, 0))[0, 2] / (f.viscosity * f.shear_rate))
    phi = sim.spheres.count * 4.0 / 3.0 * math.pi * radius ** 3 / box ** 3
    return (phi, (float(np.mean(walls)), float(np.std(walls))), (float(np.mean(particles)), float(np.std(particles))),
            sim.spheres.count, chunk * samples, time.perf_counter() - start)


def dilute_spheres(radius: float, box: int, volume_fractions: tuple[float, ...], device: str, tau: float = 1.0,
                   reynolds: float = 0.05, tolerance: float = 0.1, samples: int = 20) -> CaseResult:
    """Einstein's dilute limit, eta_r = 1 + [eta] phi with [eta] = 2.5 (Einstein 1906, 1911): one run per phi
    (_sheared_spheres), and (eta_r - 1) / phi from the walls fitted by a line in phi, whose intercept is [eta]
    (the slope is the O(phi^2) coefficient of the pair interactions: 5.2 to 7.6 after Batchelor & Green 1972, which a
    single phi would put into [eta]). Reported value: that intercept, against 2.5. At Re_p = 0.05 inertia adds
    1.34 Re_p^(3/2) = 0.015 to [eta] (Lin, Peery & Schowalter 1970): 0.6 %."""
    runs = [_sheared_spheres(radius, box, phi, device, tau, reynolds, samples, gap=1.0) for phi in volume_fractions]
    phis = np.array([r[0] for r in runs])
    ratios = np.array([r[1][0] for r in runs]) / phis
    slope, intercept = np.polyfit(phis, ratios, 1)
    each = ", ".join(f"{r[0]:.3g}: {ratio:.3f} (particle stress {r[2][0] / r[0]:.3f}, {r[3]} spheres)"
                     for r, ratio in zip(runs, ratios, strict=True))
    return CaseResult("dilute spheres, intrinsic viscosity [eta] (Einstein)", radius, float(intercept), 2.5,
                      float(intercept) / 2.5 - 1.0, tolerance, sum(r[4] for r in runs), box ** 3,
                      sum(r[5] for r in runs), device,
                      f"(eta_r - 1) / phi from the walls at phi {each}; the line's slope {slope:.3g} (the phi^2 "
                      f"coefficient); Re_p = rate a^2 / nu = {reynolds:g}, box {box}^3 (walls z), tau {tau}, the "
                      f"second half's {samples - samples // 2} samples of each run")


def dense_spheres(radius: float, box: int, volume_fraction: float, device: str, tau: float = 1.0,
                  reynolds: float = 0.05, tolerance: float = 0.15, samples: int = 20) -> CaseResult:
    """eta_r of a denser sphere suspension (_sheared_spheres, gap 0.2 at placement) against Krieger-Dougherty with
    phi_m = 0.63 and [eta] = 2.5 (krieger_dougherty). Reported value: eta_r from the walls."""
    phi, walls, particles, count, steps, seconds = _sheared_spheres(radius, box, volume_fraction, device, tau,
                                                                    reynolds, samples, gap=0.2)
    value, reference = 1.0 + walls[0], krieger_dougherty(phi)
    return CaseResult(f"spheres, relative viscosity (Krieger-Dougherty), phi {phi:.3g}", radius, value, reference,
                      value / reference - 1.0, tolerance, steps, box ** 3, seconds, device,
                      f"eta_r from the walls {value:.4g} (+- {walls[1]:.2g}), from the particle stress "
                      f"{1 + particles[0]:.4g}; {count} spheres, Re_p = rate a^2 / nu = {reynolds:g}, box {box}^3 "
                      f"(walls z), tau {tau}")


def jeffery_orbit(radius: float, device: str, spheres: int = 3, rod_ratio: float = 1.2, flips: int = 2,
                  tight: bool = False, tau: float = 1.0, tolerance: float = 0.01) -> CaseResult:
    """One rigid (welded) fibre of `spheres` spheres in simple shear against Jeffery's orbit (1922) of the ellipsoid
    with its equivalent axis ratio r_e: C and the mean rate m fitted to Omega_y = m (rate/2)(1 + C cos 2 theta), r_e
    = sqrt((1 + C) / (1 - C)), and the orientation that orbit gives from the first sample, theta_J(t) (by
    quadrature), against theta(t) over `flips` half-turns (2: a Jeffery period). Reported value: the largest
    |theta - theta_J| in degrees; error: that over 180 degrees (a flip). Run: validate_spheres.rigid_fibre_in_shear
    (tight: the CPU's box)."""
    from .validate_spheres import fit_doublet_with_mean, jeffery_time, rigid_fibre_in_shear

    run = rigid_fibre_in_shear(spheres, rod_ratio, radius, device, 0.85, tau=tau, tight=tight, flips=flips)
    theta, steps, rate = run.theta, run.steps, run.rate
    c, mean = fit_doublet_with_mean(theta, run.omega, rate)
    grid = np.linspace(theta[0], theta[-1] + 0.2, 2001)
    orbit_time = steps[0] + np.array([jeffery_time(theta[0], g, rate, c, mean) for g in grid])
    deviation = np.degrees(np.abs(theta - np.interp(steps, orbit_time, grid)))
    r_e = math.sqrt((1.0 + c) / (1.0 - c))
    period = 2.0 * math.pi / (mean * 0.5 * rate * math.sqrt(1.0 - c * c))
    box = run.box
    return CaseResult(f"rigid fibre of {spheres} in shear, orientation against Jeffery's orbit", radius,
                      float(deviation.max()), 0.0, float(deviation.max() / 180.0), tolerance, int(steps[-1]),
                      int(np.prod(box)), run.seconds, device,
                      f"largest |theta - theta_J| in degrees, over {np.degrees(theta[-1] - theta[0]):.0f} degrees of "
                      f"turn; C = {c:.4f}, r_e = {r_e:.3f}, mean rate {mean:.4f} of rate/2, period {period * rate:.4g}"
                      f" / rate (Jeffery: 2 pi (r_e + 1/r_e) / (m rate)); box {box[0]}x{box[1]}x{box[2]}, tau {tau}, "
                      f"j/a {rod_ratio}")


def cohesive_encounter(radius: float, device: str, spheres: int = 1, cohesion: bool = True, tau: float = 0.8,
                       strength: float = 5.0, strains: float = 10.0) -> CaseResult:
    """Two bodies (free spheres, or welded fibres of `spheres` spheres along the vorticity axis y) in simple shear
    (walls normal to z, flow along x), one a above the mid-plane and 3a behind the other, a below it: the shear
    brings them together. Without cohesion the pair meets and parts again (its trajectories are open: lubrication
    keeps the gap finite, and the pair separates symmetrically); with contacts.cohesion = constant at a pull-off
    force of `strength` viscous forces 6 pi mu a^2 rate (cohesion_units = stokes) it stays joined and turns as a
    doublet. Run for `strains` strain units, rate a^2 / nu = 0.18 (Re_p), h_a = 0.5.

    Reported value: the largest surface gap between the bodies after their closest approach (cohesion: it must stay
    below h_a, so error = 0 then, else inf), or the final gap (without: it must end past h_a). A pair that never
    comes within h_a fails either way: the encounter did not happen."""
    from ..core.simulation import Simulation

    a = radius
    box = [int(16 * a), int(8 * a) if spheres == 1 else int(2 * a * spheres + 6 * a), int(32 * a / 3)]
    rate = 0.18 * ((tau - 0.5) / 3.0) / a ** 2
    centre = np.array(box, float) / 2 - 0.5
    ahead, behind = centre + [1.5 * a, 0.0, -0.5 * a], centre + [-1.5 * a, 0.0, 0.5 * a]
    contacts = {"cohesion_range": 0.5}
    if cohesion:
        contacts.update(cohesion="constant", cohesion_force=strength, cohesion_units="stokes")
    data = {"domain": {"shape": box, "walls": "z"}, "fluid": {"tau": tau}, "shear": {"rate": rate},
            "initial": {"kind": "couette"}, "spheres": {"radius": a}, "contacts": contacts}
    if spheres == 1:
        data["spheres"]["positions"] = [ahead.tolist(), behind.tolist()]
    else:
        data["fibres"] = {"count": 2, "spheres": spheres, "joints": "stiff", "rod_ratio": 1.05,
                          "positions": [ahead.tolist(), behind.tolist()], "directions": [[0.0, 1.0, 0.0]]}
    start = time.perf_counter()
    sim = Simulation(case_scene(data, "validate suspension"), device)
    steps = int(strains / rate)
    chunk = max(1, steps // 400)
    first = spheres  # the second body's first sphere
    gaps = []
    for _ in range(steps // chunk):
        sim.advance(chunk)
        x = sim.spheres.state()["position"]
        d = x[first:, None, :] - x[None, :first, :]
        d[..., :2] -= np.array(box[:2], float) * np.round(d[..., :2] / np.array(box[:2], float))
        gaps.append(float(np.linalg.norm(d, axis=-1).min() - 2 * a))
    gaps = np.array(gaps)
    seconds = time.perf_counter() - start
    h_a = contacts["cohesion_range"]
    met = np.nonzero(gaps < h_a)[0]
    body = "spheres" if spheres == 1 else f"fibres of {spheres}"
    name = f"two {body} in shear, {'cohesive: stay joined' if cohesion else 'no cohesion: part again'}"
    if not len(met):
        value, error, note = float(gaps.min()), math.inf, f"never within h_a = {h_a:g} (smallest gap {gaps.min():.3g})"
    elif cohesion:
        closest = int(np.argmin(gaps))
        value = float(gaps[closest:].max())
        error = 0.0 if value < h_a else math.inf
        note = (f"smallest gap {gaps.min():.4g} at strain {(closest + 1) * chunk * rate:.2g}, then at most "
                f"{value:.4g}: " + (f"< h_a {h_a:g}, joined" if value < h_a else f">= h_a {h_a:g}, parted"))
    else:
        value = float(gaps[-1])
        error = 0.0 if value > h_a else math.inf
        note = f"smallest gap {gaps.min():.4g}, final {value:.4g} " + ("> h_a: parted" if value > h_a else
                                                                      "<= h_a: still together")
    return CaseResult(name, a, value, h_a, error, 0.0, steps, int(np.prod(box)), seconds, device,
                      f"{note}; pull-off force {strength:g} x 6 pi mu a^2 rate" if cohesion else note)


def suspension_suite(device: str, quick: bool) -> list:
    """The suspension validation table (so far): the fluid's relative viscosity from the walls (1 to 1e-4), the
    stresslet of one torque-free sphere in shear against Batchelor (quick: a = 3 and 4 on the CPU at 6 %; full: a = 4
    and 6 at 3 %), that sphere's excess viscosity from the walls against its stresslet's share (1 %), and a rigid
    fibre of three spheres against Jeffery's orbit (quick: a = 3, one flip in the tight box, 2 % of a flip; full:
    a = 6, a period, 1 %), Einstein's [eta] from phi = 0.02 to 0.05 (10 %) and Krieger-Dougherty (15 %; quick: a = 3
    in 36^3 at phi = 0.1; full: a = 6 in 96^3 at phi = 0.1, 0.2, 0.3), and two bodies brought together by the shear
    that stay joined with cohesion and part without (quick: spheres of a = 3; full: spheres and fibres of three,
    a = 6)."""
    if quick:
        return [(couette_viscosity, {"height": 24}),
                (sphere_stresslet, {"radius": 3.0, "box": 24, "height": 32, "steps": 2100, "tolerance": 0.06}),
                (sphere_stresslet, {"radius": 4.0, "box": 32, "height": 48, "steps": 4000, "tolerance": 0.06}),
                (viscosity_two_ways, {"radius": 3.0, "box": 24, "height": 32, "steps": 2400}),
                (jeffery_orbit, {"radius": 3.0, "flips": 1, "tight": True, "tau": 1.5, "tolerance": 0.02}),
                (dilute_spheres, {"radius": 3.0, "box": 36, "volume_fractions": (0.02, 0.035, 0.05), "tau": 1.5}),
                (dense_spheres, {"radius": 3.0, "box": 36, "volume_fraction": 0.1, "tau": 1.5}),
                (cohesive_encounter, {"radius": 3.0, "cohesion": True}),
                (cohesive_encounter, {"radius": 3.0, "cohesion": False})]
    return [(couette_viscosity, {"height": 48}),
            (sphere_stresslet, {"radius": 4.0, "box": 40, "height": 64}),
            (sphere_stresslet, {"radius": 6.0, "box": 64, "height": 96}),
            (viscosity_two_ways, {"radius": 6.0, "box": 64, "height": 96}),
            (jeffery_orbit, {"radius": 6.0, "flips": 2}),
            (dilute_spheres, {"radius": 6.0, "box": 96, "volume_fractions": (0.02, 0.035, 0.05)}),
            *((dense_spheres, {"radius": 6.0, "box": 96, "volume_fraction": phi}) for phi in (0.1, 0.2, 0.3)),
            *((cohesive_encounter, {"radius": 6.0, "spheres": n, "cohesion": c})
              for n in (1, 3) for c in (True, False))]
