"""Validation cases of the sphere contacts without fluid (METHOD.md §5), through warpfibre.core.particles: head-on
restitution, a dense cloud's energy, the squeeze-film law, and approaches against the pair ODE."""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from .validation import CaseResult

#: a = 6, rho_p = 3: the paper's spheres.
CONTACT_RADIUS, CONTACT_DENSITY = 6.0, 3.0


def _contact_params(**keys):
    """Contact parameters for the paper's spheres; viscosity (default 1/6) and v_max (default 0.01) as keys."""
    from ..setup.derive import contact_parameters
    from ..setup.scene import Contacts

    viscosity, v_max = keys.pop("viscosity", 1.0 / 6.0), keys.pop("v_max", 0.01)
    mass = CONTACT_DENSITY * 4.0 / 3.0 * math.pi * CONTACT_RADIUS ** 3
    return contact_parameters(Contacts(**keys), CONTACT_RADIUS, mass, viscosity, v_max), mass


def pair_run(device: str, params, mass: float, gap: float, speed: float, steps: int, substeps: int,
             force: float = 0.0, every_substep: bool = False, quiet_substeps: int | None = None) -> dict:
    """Two spheres of radius 6 on the x axis, gap apart, approaching at relative speed `speed` and pushed together
    by +-force, without fluid. Returns times, gaps, approach speeds (at every step, or every sub-step) and the
    final velocities. quiet_substeps: the adaptive sub-steps' count for a step without an engaged pair (steps
    only)."""
    from ..core.particles import granular_update

    a = CONTACT_RADIUS
    x = np.array([[20.0, 20.0, 20.0], [20.0 + 2 * a + gap, 20.0, 20.0]])
    v = np.array([[0.5 * speed, 0.0, 0.0], [-0.5 * speed, 0.0, 0.0]])
    calls, per_call = (steps * substeps, 1) if every_substep else (steps, substeps)
    update, arrays = granular_update(x, np.full(2, a), np.full(2, mass), (64.0, 40.0, 40.0), params, device,
                                     per_call, velocity=v, quiet_substeps=quiet_substeps)
    arrays["load_force"].assign(np.array([[force, 0.0, 0.0], [-force, 0.0, 0.0]]))
    return _record(update, arrays, calls, 1.0 / substeps if every_substep else 1.0,
                   lambda x, u: (x[1, 0] - x[0, 0] - 2 * a, u[0, 0] - u[1, 0]))


def _record(update, arrays: dict, calls: int, dt: float, gap_and_speed) -> dict:
    """Advance `calls` times by dt, recording gap_and_speed(positions, velocities) -> (gap, approach speed) after
    each: the times, gaps, approach speeds and the final velocities."""
    from ..core.particles import ADVANCE_ARGUMENTS

    args = [arrays[k] for k in ADVANCE_ARGUMENTS]
    gaps, speeds = np.empty(calls), np.empty(calls)
    for k in range(calls):
        update.advance(*args, dt=dt)
        gaps[k], speeds[k] = gap_and_speed(arrays["position"].numpy(), arrays["velocity"].numpy())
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
    from ..core.contacts import contact_forces, pair_gaps
    from ..core.particles import ADVANCE_ARGUMENTS, granular_update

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
        f = contact_forces(x, u, np.zeros_like(x), mass, radius, pairs, params, np.full(3, box), 0, dts)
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


def wall_run(device: str, params, mass: float, gap: float, speed: float, steps: int, substeps: int,
             force: float = 0.0, every_substep: bool = False, solver: str = "device") -> dict:
    """One sphere of radius 6 above the lower face of a z wall (the half-way plane z = -1/2 of a 40^3 box with walls
    normal to z), gap away, approaching it at `speed` and pushed towards it by `force`, without fluid. Returns times,
    gaps, approach speeds (every step, or every sub-step) and the final velocity."""
    from ..core.particles import granular_update

    a = CONTACT_RADIUS
    x = np.array([[20.0, 20.0, -0.5 + a + gap]])
    calls, per_call = (steps * substeps, 1) if every_substep else (steps, substeps)
    update, arrays = granular_update(x, np.full(1, a), np.full(1, mass), (40.0, 40.0, 40.0), params, device,
                                     per_call, velocity=np.array([[0.0, 0.0, -speed]]), solver=solver, walls=0b100)
    arrays["load_force"].assign(np.array([[0.0, 0.0, -force]]))
    return _record(update, arrays, calls, 1.0 / substeps if every_substep else 1.0,
                   lambda x, u: (x[0, 2] + 0.5 - a, -u[0, 2]))


def wall_squeeze_film(device: str, tolerance: float = 0.01, solver: str = "device") -> CaseResult:
    """Lubrication alone, a light sphere (M = 1: inertia negligible, zeta dt_s / M up to 1e4) pushed onto a wall by
    F = 0.2: the sphere-plane squeeze-film law F = 6 pi mu a^2 (1/h - 1/h_c) dh/dt integrates to
    t(h) = (6 pi mu a^2 / F) [ln(h0/h) - (h0 - h)/h_c] (Nguyen & Ladd 2002's sphere-plane form; the a*^2 of a pair
    becomes a^2). Value: the time to reach h = 0.02 against the law; error: the largest relative deviation at
    h = 0.5, 0.1, 0.02, 0.005."""
    params, _ = _contact_params(repulsion=False)
    force, h0 = 0.2, 0.9
    start = time.perf_counter()
    run = wall_run(device, params, 1.0, h0, 0.0, 4000, 4, force=force, solver=solver)
    seconds = time.perf_counter() - start
    prefactor = 6 * math.pi * params.viscosity * CONTACT_RADIUS ** 2
    errors, values = [], {}
    for h in (0.5, 0.1, 0.02, 0.005):
        measured = float(np.interp(-h, -run["gap"], run["time"]))
        law = prefactor / force * (math.log(h0 / h) - (h0 - h) / params.cutoff)
        errors.append(measured / law - 1.0)
        values[h] = (measured, law)
    worst = max(errors, key=abs)
    return CaseResult("sphere-wall squeeze film, t(h = 0.02)", CONTACT_RADIUS, values[0.02][0], values[0.02][1],
                      worst, tolerance, 4000 * 4, 0, seconds, device, "largest deviation over h = 0.5, 0.1, 0.02, "
                      f"0.005; h_c = {params.cutoff:g}, mu = {params.viscosity:.4g}, F = {force:g}")


def wall_bounce(device: str, tolerance: float = 3e-3, solver: str = "device") -> CaseResult:
    """Repulsion alone, a sphere of the paper's (a = 6, rho_p = 3) hitting a wall at v_max = 0.01: restitution 1
    (symplectic sub-steps, no dashpot), and the smallest gap of the spring law h_r - v sqrt(M / k_r) (the wall's
    infinite mass: M where a pair has M / 2), observed every sub-step. Reaching the wall fails the case."""
    params, mass = _contact_params(lubrication=False)
    substeps = params.substeps
    start = time.perf_counter()
    run = wall_run(device, params, mass, 0.05, 0.01, 16, substeps, every_substep=True, solver=solver)
    seconds = time.perf_counter() - start
    restitution = float(run["velocity"][0, 2]) / 0.01
    smallest = float(run["gap"].min())
    predicted = params.repulsion_range - 0.01 * math.sqrt(mass / params.stiffness)
    error = restitution - 1.0 if smallest > 0.0 else math.inf
    result = CaseResult("sphere-wall bounce, restitution", CONTACT_RADIUS, restitution, 1.0, error, tolerance,
                        16 * substeps, 0, seconds, device, f"smallest gap {smallest:.4g} (spring law {predicted:.4g}), "
                        f"{substeps} sub-steps")
    result.samples = {"smallest_gap": smallest, "predicted_gap": predicted}
    return result


def inelastic_collision(device: str, restitution: float, wall: bool = False, tolerance: float = 0.01,
                        solver: str = "device") -> CaseResult:
    """Repulsion with a dashpot for the restitution e (contacts.restitution), no lubrication: a head-on pair (or a
    sphere against a wall) at v_max = 0.01 leaves at e times its approach speed (the linear spring-dashpot's
    e = exp(-pi zeta / sqrt(1 - zeta^2)); Chung & Ooi 2011's normal-impact benchmark), observed every sub-step."""
    params, mass = _contact_params(lubrication=False, restitution=restitution)
    substeps = params.substeps
    start = time.perf_counter()
    if wall:
        run = wall_run(device, params, mass, 0.05, 0.01, 24, substeps, every_substep=True, solver=solver)
        value = float(run["velocity"][0, 2]) / 0.01
    else:
        run = pair_run(device, params, mass, 0.05, 0.01, 24, substeps, every_substep=True)
        value = float(run["velocity"][1, 0] - run["velocity"][0, 0]) / 0.01
    seconds = time.perf_counter() - start
    smallest = float(run["gap"].min())
    error = value / restitution - 1.0 if smallest > 0.0 else math.inf
    what = "sphere-wall" if wall else "head-on"
    return CaseResult(f"{what} collision at e = {restitution:g}", CONTACT_RADIUS, value, restitution, error, tolerance,
                      24 * substeps, 0, seconds, device, f"damping ratio {params.damping_ratio:.4f}, smallest gap "
                      f"{smallest:.4g}, {substeps} sub-steps")


def cohesive_pair_under_load(device: str, law: str, load_fraction: float, hold: int = 10_000, ramp: int = 2000,
                             cohesion_force: float = 1.0, cohesion_range: float = 0.5) -> CaseResult:
    """A resting cohesive pair (contacts.cohesion = law, pull-off force F_p, range h_a, repulsion, no lubrication,
    no fluid) pulled apart by a load ramped from 0 to load_fraction F_p over `ramp` steps and held for `hold` steps.
    Below the pull-off force (fraction < 1) it stays together, at the static gap h_r - (F_p - L) / k_r where the
    repulsion balances the net attraction; value: the mean gap over the hold, against that gap, within 1e-3 of h_r
    (the ramp's residual oscillation), and no step may reach h_a. Above it (fraction > 1) it must separate: value,
    the gap when the hold ends or once it is past 2 h_a (the pair is then free; a periodic box would bring its
    images round), against h_a; the case fails if it is not past h_a."""
    from ..core.particles import ADVANCE_ARGUMENTS, granular_update
    from ..setup.derive import COHESION_LAWS

    params, mass = _contact_params(lubrication=False)
    params = replace(params, cohesion=COHESION_LAWS[law], cohesion_force=cohesion_force,
                     cohesion_range=cohesion_range)
    a, h_r, k_r = CONTACT_RADIUS, params.repulsion_range, params.stiffness
    rest = h_r - cohesion_force / k_r  # the rest gap with the cohesion alone
    x = np.array([[20.0, 20.0, 20.0], [20.0 + 2 * a + rest, 20.0, 20.0]])
    update, arrays = granular_update(x, np.full(2, a), np.full(2, mass), (64.0, 40.0, 40.0), params, device,
                                     params.substeps)
    args = [arrays[k] for k in ADVANCE_ARGUMENTS]
    load = load_fraction * cohesion_force
    start = time.perf_counter()
    gaps = []
    steps = 0
    for step in range(ramp + hold):
        pull = load * min(1.0, (step + 1) / ramp)
        arrays["load_force"].assign(np.array([[-pull, 0.0, 0.0], [pull, 0.0, 0.0]]))
        update.advance(*args, dt=1.0)
        steps += 1
        position = arrays["position"].numpy()
        gap = float(position[1, 0] - position[0, 0] - 2 * a)
        if step >= ramp:
            gaps.append(gap)
        if gap > 2 * cohesion_range:
            break
    seconds = time.perf_counter() - start
    gaps = np.array(gaps) if gaps else np.array([gap])
    name = f"cohesive pair ({law.replace('_', ' ')}) under {load_fraction:g} of its pull-off force"
    if load_fraction < 1.0:
        static = h_r - (cohesion_force - load) / k_r
        value, reference = float(gaps.mean()), static
        error = (value - static) / h_r if gaps.max() < cohesion_range else math.inf
        note = (f"stays together: mean gap {value:.5g} (static {static:.5g}, h_r {h_r:.4g}), largest "
                f"{gaps.max():.5g} < h_a {cohesion_range:g}")
        tolerance = 1e-3
    else:
        value, reference = gap, cohesion_range
        error = 0.0 if gap > cohesion_range else math.inf
        note = f"separates: gap {gap:.4g} > h_a {cohesion_range:g} after {steps} steps"
        tolerance = 0.0
    return CaseResult(name, a, value, reference, error, tolerance, steps * params.substeps, 0, seconds, device,
                      f"{note}; F_p {cohesion_force:g}, k_r {k_r:.4g}, {params.substeps} sub-steps")


def oblique_run(device: str, params, mass: float, normal_speed: float, tangential_speed: float,
                solver: str = "device") -> dict:
    """Two equal spheres of radius 6 without fluid, centres on the x axis, meeting at normal speed v_n and with a
    tangential (y) contact velocity v_t, no spin: stepped until they part. Returns the normal restitution (v_n' / v_n)
    and the tangential contact velocity after the impact, (U_0 - U_1)_y + a (Omega_0 + Omega_1)_z."""
    from ..core.particles import ADVANCE_ARGUMENTS, granular_update

    a = CONTACT_RADIUS
    # entering the repulsion range at the start: the impact begins with the line of centres on x, and the velocities
    # after it are taken along x and y (the line turns by v_t t_c / 2a while the contact slides, which the
    # instantaneous impulse law leaves out; contacts sized for ten times the speed keep that below 1e-3 rad)
    x = np.array([[20.0, 20.0, 20.0], [20.0 + 2 * a + params.repulsion_range, 20.0, 20.0]])
    v = np.array([[0.5 * normal_speed, 0.5 * tangential_speed, 0.0], [-0.5 * normal_speed, -0.5 * tangential_speed,
                                                                          0.0]])
    update, arrays = granular_update(x, np.full(2, a), np.full(2, mass), (64.0, 40.0, 40.0), params, device,
                                     params.substeps, velocity=v, solver=solver)
    args = [arrays[k] for k in ADVANCE_ARGUMENTS]
    steps = 0
    while steps < 1000:  # until the pair separates out of the repulsion range (the impact may last under a step)
        update.advance(*args, dt=1.0)
        steps += 1
        position, u = arrays["position"].numpy(), arrays["velocity"].numpy()
        d = position[1] - position[0]
        if np.linalg.norm(d) - 2 * a > params.repulsion_range and (u[1] - u[0]) @ d > 0.0:
            break
    u, omega, position = arrays["velocity"].numpy(), arrays["angular_velocity"].numpy(), arrays["position"].numpy()
    return {"restitution": (u[1, 0] - u[0, 0]) / normal_speed,
            "slip": (u[0, 1] - u[1, 1]) + a * (omega[0, 2] + omega[1, 2]), "steps": steps,
            "momentum": mass * u.sum(axis=0),
            "angular_momentum": float(mass * np.cross(position, u).sum(axis=0)[2] + 0.4 * mass * a * a
                                      * omega[:, 2].sum())}


def oblique_impact(device: str, ratio: float, friction: float = 0.3, restitution: float = 0.5,
                   tolerance: float = 0.01) -> CaseResult:
    """Chung & Ooi's (2011) oblique impact of two equal spheres (their test 6, the rigid-body impulse law): at a
    tangential-to-normal ratio of contact velocities v_t / v_n = ratio (7/2) mu_f (1 + e), no spin. In gross sliding
    (ratio >= 1: the contact slides throughout) the slip velocity drops by (7/2) mu_f (1 + e) v_n, e the normal
    restitution the collision leaves (measured in the run); below the transition the contact sticks for part of it
    and the drop is smaller (a tangential spring also reverses the slip). Value: the drop over (7/2) mu_f (1 + e) v_n,
    against 1 for ratio >= 1; for ratio < 1 the case states the drop is below the sliding law's by more than the
    tolerance (reference: its bound, min(ratio, 1))."""
    # contacts sized for ten times the impact speed: the line of centres turns by v_t t_c / 2a while the contact
    # slides, which the instantaneous impulse law leaves out
    params, mass = _contact_params(lubrication=False, restitution=restitution, v_max=0.1)
    params = replace(params, friction=friction, tangential_stiffness=2.0 / 7.0 * params.stiffness)
    v_n = 0.01
    law = 3.5 * friction * (1.0 + restitution) * v_n
    start = time.perf_counter()
    run = oblique_run(device, params, mass, v_n, ratio * law)
    e = run["restitution"]
    sliding = 3.5 * friction * (1.0 + e) * v_n
    drop = (ratio * law - run["slip"]) / sliding
    seconds = time.perf_counter() - start
    name = f"oblique impact, v_t / v_n at {ratio:g} x (7/2) mu (1 + e)"
    note = (f"slip {ratio * law:.4g} -> {run['slip']:.4g}, e {e:.4f}, mu_f {friction:g}, {run['steps']} steps of "
            f"{params.substeps} sub-steps")
    if ratio >= 1.0:
        return CaseResult(name + ": gross sliding", CONTACT_RADIUS, drop, 1.0, drop - 1.0, tolerance,
                          run["steps"] * params.substeps, 0, seconds, device, note)
    error = 0.0 if drop < 1.0 - tolerance else math.inf
    return CaseResult(name + ": sticks, less than the sliding drop", CONTACT_RADIUS, drop, 1.0, error, 0.0,
                      run["steps"] * params.substeps, 0, seconds, device, note)


def sphere_on_incline(device: str, angle: float, friction: float = 0.3, steps: int = 1500,
                      tolerance: float = 0.01, solver: str = "device") -> CaseResult:
    """A sphere resting on the lower face of a z wall (no fluid) under gravity g at `angle` degrees to the face's
    normal, so that g sin(angle) pulls it along x (Chung & Ooi 2011's sphere on an inclined plane): it rolls without
    slipping at (5/7) g sin(angle) where tan(angle) <= (7/2) mu_f, and slides at g (sin(angle) - mu_f cos(angle))
    beyond. Value: the acceleration along the face (a line fitted to the velocity over the second half of the run)
    against that law; the note gives the slip speed at the contact, ~0 when rolling."""
    from ..core.particles import ADVANCE_ARGUMENTS, granular_update

    params, mass = _contact_params(lubrication=False)
    params = replace(params, friction=friction, tangential_stiffness=2.0 / 7.0 * params.stiffness)
    a, g = CONTACT_RADIUS, 1e-6
    theta = math.radians(angle)
    weight = mass * g
    rest = params.repulsion_range - weight * math.cos(theta) / params.stiffness
    x = np.array([[20.0, 20.0, -0.5 + a + rest]])
    update, arrays = granular_update(x, np.full(1, a), np.full(1, mass), (40.0, 40.0, 40.0), params, device,
                                     params.substeps, solver=solver, walls=0b100)
    arrays["load_force"].assign(np.array([[weight * math.sin(theta), 0.0, -weight * math.cos(theta)]]))
    args = [arrays[k] for k in ADVANCE_ARGUMENTS]
    start = time.perf_counter()
    speeds, slips = [], []
    for _ in range(steps):
        update.advance(*args, dt=1.0)
        u, omega = arrays["velocity"].numpy()[0], arrays["angular_velocity"].numpy()[0]
        speeds.append(u[0])
        slips.append(u[0] - a * omega[1])  # the contact point's speed along x (Omega_y > 0 rolls it forward)
    seconds = time.perf_counter() - start
    half = steps // 2
    acceleration = float(np.polyfit(np.arange(half, steps), speeds[half:], 1)[0])
    rolls = math.tan(theta) <= 3.5 * friction
    law = (5.0 / 7.0) * g * math.sin(theta) if rolls else g * (math.sin(theta) - friction * math.cos(theta))
    how = "rolls" if rolls else "slides"
    return CaseResult(f"sphere on a wall inclined at {angle:g} degrees, mu_f {friction:g}: {how}", a,
                      acceleration / g, law / g, acceleration / law - 1.0, tolerance, steps * params.substeps, 0,
                      seconds, device, f"acceleration over g {acceleration / g:.5f} (law {law / g:.5f}); the "
                      f"contact's slip speed at the end {slips[-1]:.3g} against the centre's {speeds[-1]:.3g}")


def contacts_suite(device: str, quick: bool) -> list:
    """Granular contact cases without fluid: head-on restitution, cloud energy, squeeze-film law, approach speeds
    1e-4 .. 0.05 (quick: shorter slow approaches). The steps column counts particle sub-steps. Tolerances:
    restitution 3e-3 at the derived dt_s = t_c / 22.6 (O(dt_s^2): measured 0.8e-3 .. 1.7e-3 depending on the
    phase of entry), 3e-4 at 32 sub-steps, energy 1e-3, squeeze law 1 %, smallest gaps 1 % (measured < 0.1 %), also
    with the adaptive sub-steps; a sphere against a wall: the squeeze law 1 %, restitution 3e-3; a set restitution
    e < 1 (pair and wall): 1 % (measured within 0.13 % at e = 0.5 and 0.9), 2 % at e = 0.2 (+1.0 %: the dashpot's
    entry impulse, relative to a small e); a cohesive pair under 0.98 and 1.02 of its pull-off force, both laws: stays
    at its static gap to 1e-3 h_r, separates (quick: a hold of 2000 steps, full 10^4); oblique impacts with friction
    (Chung & Ooi): in gross sliding the slip drops by (7/2) mu_f (1 + e) v_n to 1 % at e = 1 and 0.9, to 5 % at e =
    0.5 (+3.3 %: the dashpot's pull at the end of the contact is part of e but pushes no friction), and sticking
    below the transition drops less; a sphere on an inclined wall rolls at (5/7) g sin(theta) or slides at g (sin -
    mu cos), 1 %."""
    slow = 600 if quick else 1500
    return [(head_on_collision, {}),
            (head_on_collision, dict(substeps=32, tolerance=3e-4)),
            (cloud_collisions, dict(steps=2800 if quick else 8000)),
            (squeeze_film_time, {}),
            (contact_approach, dict(speed=1e-4, steps=slow)),
            (contact_approach, dict(speed=1e-3, steps=slow)),
            (contact_approach, dict(speed=1e-2, steps=60)),
            (contact_approach, dict(speed=5e-2, steps=20)),
            (contact_approach, dict(speed=1e-3, steps=slow, adaptive=True)),
            (wall_squeeze_film, {}),
            (wall_bounce, {}),
            (inelastic_collision, dict(restitution=0.5)),
            (inelastic_collision, dict(restitution=0.5, wall=True)),
            (inelastic_collision, dict(restitution=0.9, wall=True)),
            (inelastic_collision, dict(restitution=0.2, tolerance=0.02)),
            *((cohesive_pair_under_load, dict(law=law, load_fraction=fraction, hold=2000 if quick else 10_000))
              for law in ("constant", "van_der_waals") for fraction in (0.98, 1.02)),
            (oblique_impact, dict(ratio=2.0, restitution=1.0)),
            (oblique_impact, dict(ratio=1.5, restitution=0.9)),
            (oblique_impact, dict(ratio=4.0, restitution=0.9)),
            (oblique_impact, dict(ratio=0.5, restitution=0.9)),
            (oblique_impact, dict(ratio=2.0, restitution=0.5, tolerance=0.05)),
            (sphere_on_incline, dict(angle=20.0)),
            (sphere_on_incline, dict(angle=60.0))]
