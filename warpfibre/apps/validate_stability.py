"""`warpfibre validate stability`: the stability map (issue #9) — stiff, extreme and past-the-limit cases.

Every case states its expected outcome before it runs:
- "stable": the run must finish healthy and its value must match a reference (analytic, a sub-step-converged run
  or the stiff-joint run) within a tolerance;
- "caught": the scene must be refused before the run (SceneError) or stopped by the health check
  (UnstableRunError), with a message that names the cause (keywords checked).
A NaN that passes the health check, a stable case that is stopped or inaccurate, and an unstable case that is not
caught all fail the case, so `validate stability` exits non-zero.

--quick runs reduced sizes on the CPU (a = 3, boxes of 20-40 nodes, hundreds of steps); the full version (GPU)
uses longer runs and the paper's radius where affordable.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..core.execution import Execution
from ..setup.analytic import hasimoto_drag_factor
from ..setup.scene import SceneError
from .validation import CaseResult, case_scene


@dataclass
class StabilityResult(CaseResult):
    """A CaseResult with its expected outcome; `passed` follows the expectation."""

    expected: str = "stable"  # stable | caught
    outcome: str = ""  # finished | refused | stopped | nan
    message: str = ""
    keywords: tuple[str, ...] = field(default_factory=tuple)

    @property
    def passed(self) -> bool:
        if self.expected == "caught":
            text = self.message.lower()
            return self.outcome in ("refused", "stopped") and all(k.lower() in text for k in self.keywords)
        return self.outcome == "finished" and bool(np.isfinite(self.error) and abs(self.error) <= self.tolerance)

    def to_dict(self) -> dict:
        out = super().to_dict()
        out["keywords"] = list(self.keywords)
        return out


class _Run:
    """One attempt at a scene: refused, stopped by the health check, or finished (sim kept for measuring)."""

    def __init__(self, data: dict, device, steps: int, every: int = 20, setup=None, probe=None):
        """device: a device alias or a warpfibre.execution.Execution."""
        from ..core.simulation import Simulation, UnstableRunError
        from ..setup.derive import derive

        self.sim, self.outcome, self.message, self.warnings, self.samples = None, "finished", "", (), []
        start = time.perf_counter()
        try:
            scene = case_scene(data, data.get("scene", {}).get("name", "stability"))
            derived = derive(scene)
            self.warnings = derived.warnings
            self.sim = Simulation(scene, device, derived)
            if setup is not None:
                setup(self.sim)
            if probe is not None:
                self.samples.append(probe(self.sim))
            while self.sim.step_index < steps:
                self.sim.advance(min(every, steps - self.sim.step_index))
                if probe is not None:
                    self.samples.append(probe(self.sim))
                self.sim.check_health(self.sim.diagnostics())
        except SceneError as error:
            self.outcome, self.message = "refused", str(error)
        except UnstableRunError as error:
            self.outcome, self.message = "stopped", str(error)
        self.seconds = time.perf_counter() - start
        self.steps = self.sim.step_index if self.sim is not None else 0


def _result(case: str, radius: float, run: _Run, nodes: int, device: str, expected: str, value: float = math.nan,
            reference: float = math.nan, error: float = math.nan, tolerance: float = 0.0, note: str = "",
            keywords: tuple[str, ...] = (), seconds: float | None = None) -> StabilityResult:
    if run.outcome == "finished" and not math.isfinite(value):
        run.outcome, run.message = "nan", "the run finished but its value is not finite: a silent NaN"
    text = run.message if run.outcome != "finished" else note
    if run.warnings and run.outcome == "finished":
        text += ("; " if text else "") + "warned: " + " | ".join(run.warnings)
    return StabilityResult(case=case, radius=radius, value=value, reference=reference, error=error,
                           tolerance=tolerance, steps=run.steps, nodes=nodes, wall_seconds=seconds or run.seconds,
                           device=device, note=f"[expected {expected}, {run.outcome}] {text}", expected=expected,
                           outcome=run.outcome, message=run.message, keywords=keywords)


def _relative(value: float, reference: float) -> float:
    return value / reference - 1.0 if reference else value


# --- bending stiffness --------------------------------------------------------------------------------------------

#: gamma* of the sweeps (None: stiff joints).
STIFFNESS_STARS = (0.0, 1.0, 10.0, 1e2, 1e3, 1e4, 1e6, None)


def _doublet_data(gamma_star: float | None, box: int, bend: float, substeps: int = 0) -> dict:
    joints = {"joints": "stiff"} if gamma_star is None else {"joints": "bending", "stiffness_star": gamma_star,
                                                             "reference_velocity": 0.01}
    c = box / 2 - 0.5
    return {"scene": {"name": "stability bent doublet"}, "domain": {"shape": [box] * 3}, "fluid": {"tau": 1.0},
            "spheres": {"radius": 3.0},
            "fibres": {"count": 1, "spheres": 2, "bend_angle": bend, "positions": [[c, c, c]], "substeps": substeps,
                       **joints}}


def _angle(sim) -> float:
    from ..core.fibres import joint_angles

    return float(np.degrees(np.nanmax(joint_angles(sim.fibres, sim.spheres.state()["orientation"]))))


def bent_doublet(gamma_star: float | None, device: str, box: int = 28, bend: float = 30.0,
                 tolerance: float = 0.02) -> StabilityResult:
    """A doublet bent by 30 degrees relaxes in quiescent fluid (u_ref = 0.01, tau = 1, a = 3).

    gamma* = 0 and stiff joints: nothing drives it, the bend must stay (reference: 30 degrees). gamma* = 1 .. 100:
    the relaxation curve (the bend every 2 steps over about three relaxation times) against the same run at four
    times the automatic sub-steps; error: the largest difference over the initial bend (2 %). Past the coupling
    limit (gamma* >= 1e3 here) the released bend would diverge: it must be refused before the run.
    """
    name = f"bent doublet relaxing, gamma* = {gamma_star:g}" if gamma_star is not None else \
        "bent doublet relaxing, stiff joints"
    nodes = box ** 3
    if gamma_star is not None and gamma_star >= 1e3:
        run = _Run(_doublet_data(gamma_star, box, bend), device, 50)
        return _result(name, 3.0, run, nodes, device, "caught", keywords=("bending mode", "coupling"))
    steps = {0.0: 200, 1.0: 300, 10.0: 30, 100.0: 10}.get(gamma_star, 200)
    every = max(2, steps // 20)
    run = _Run(_doublet_data(gamma_star, box, bend), device, steps, every=every, probe=_angle)
    value = run.samples[-1] if run.outcome == "finished" else math.nan
    if gamma_star is None or gamma_star == 0.0:
        return _result(name, 3.0, run, nodes, device, "stable", value, bend, _relative(value, bend), tolerance,
                       "no torque: the bend must stay")
    auto = run.sim.derived.substeps if run.sim is not None else 1
    ref = _Run(_doublet_data(gamma_star, box, bend, substeps=4 * auto), device, steps, every=every, probe=_angle)
    reference = ref.samples[-1] if ref.outcome == "finished" else math.nan
    error = math.nan
    if run.outcome == ref.outcome == "finished":
        error = float(np.max(np.abs(np.array(run.samples) - np.array(ref.samples)))) / bend
    note = (f"{auto} automatic sub-steps against {4 * auto}: bend {bend:g} -> {value:.3g} degrees after {steps} "
            "steps; error: the largest difference of the curves over the initial bend")
    return _result(name, 3.0, run, nodes, device, "stable", value, reference, error, tolerance, note,
                   seconds=run.seconds + ref.seconds)


def _fibre_shear_data(gamma_star: float | None, substeps: int = 0) -> dict:
    joints = {"joints": "stiff"} if gamma_star is None else {"joints": "bending", "stiffness_star": gamma_star}
    return {"scene": {"name": "stability fibre in shear"}, "domain": {"shape": [36, 20, 24], "walls": "z"},
            "fluid": {"tau": 1.0}, "shear": {"rate": 2e-3}, "initial": {"kind": "couette"},
            "spheres": {"radius": 3.0},
            "fibres": {"count": 1, "spheres": 3, "positions": [[17.5, 9.5, 11.5]], "directions": [[1.0, 0.0, 1.0]],
                       "substeps": substeps, **joints}}


def _end_to_end_angle(sim) -> float:
    x = sim.spheres.state()["position"]
    d = x[2] - x[0]
    return float(np.degrees(np.arctan2(d[0], d[2])))


_STIFF_SHEAR: dict = {}


def fibre_in_shear(gamma_star: float | None, device: str, steps: int = 300) -> StabilityResult:
    """A 3-sphere fibre at 45 degrees on the mid-plane of simple shear (rate 2e-3, tau = 1, a = 3): the rotation of
    its end-to-end vector over the run. gamma* >= 10 against the stiff-joint run (bend ~ 1/gamma*: 2 % at 10, 1 %
    above); gamma* = 0 and 1 against the same run at four times the sub-steps (2 %). Past the coupling limit the
    joints are welded (warned): they must then agree with the stiff joints."""
    name = f"fibre in shear, gamma* = {gamma_star:g}" if gamma_star is not None else "fibre in shear, stiff joints"
    nodes = 36 * 20 * 24

    def rotate(run):
        return run.samples[-1] - run.samples[0] if run.outcome == "finished" else math.nan

    run = _Run(_fibre_shear_data(gamma_star), device, steps, every=50, probe=_end_to_end_angle)
    value = rotate(run)
    if gamma_star is None or gamma_star >= 10.0:
        if device not in _STIFF_SHEAR:
            _STIFF_SHEAR[device] = run if gamma_star is None else _Run(_fibre_shear_data(None), device, steps,
                                                                       every=50, probe=_end_to_end_angle)
        reference = rotate(_STIFF_SHEAR[device])
        tolerance = 0.02 if gamma_star == 10.0 else 0.01
        note = f"rotation {value:.4g} deg against the stiff joints' {reference:.4g}"
        if gamma_star is None:
            reference, note = value, "the stiff-joint reference of this sweep"
    else:
        auto = run.sim.derived.substeps if run.sim is not None else 1
        ref = _Run(_fibre_shear_data(gamma_star, substeps=4 * auto), device, steps, every=50,
                   probe=_end_to_end_angle)
        reference, tolerance = rotate(ref), 0.02
        note = f"rotation {value:.4g} deg, {auto} sub-steps against {4 * auto}; max bend {_angle(run.sim):.3g} deg" \
            if run.sim is not None else ""
        run.seconds += ref.seconds
    return _result(name, 3.0, run, nodes, device, "stable", value, reference, _relative(value, reference), tolerance,
                   note)


# --- density ratio ------------------------------------------------------------------------------------------------

def settling_sphere(ratio: float, device: str, internal: str = "integrate", box: int = 24, steps: int = 700,
                    gravity: float = 6e-5, tolerance: float = 0.06) -> StabilityResult:
    """A sphere (a = 3, tau = 1) settling under gravity in a periodic box (weight balanced by the counter force):
    its velocity relative to the mean fluid velocity against Hasimoto's drag with a_h = a (6 %: the quick drag
    radius at a = 3 is within 5 %). Neutrally buoyant (ratio 1): the velocity relative to the rho = 2 prediction."""
    c = box / 2 - 0.5
    data = {"scene": {"name": "stability settling sphere"}, "domain": {"shape": [box] * 3}, "fluid": {"tau": 1.0},
            "spheres": {"radius": 3.0, "density_ratio": ratio, "internal_fluid": internal, "positions": [[c, c, c]],
                        "gravity": [0.0, 0.0, -gravity]}}
    name = f"settling sphere, density ratio {ratio:g}" + ("" if internal == "integrate" else " (rigid interior)")
    nodes = box ** 3
    if internal == "rigid" and ratio <= 1.0:
        run = _Run(data, device, steps)
        return _result(name, 3.0, run, nodes, device, "caught", keywords=("density_ratio", "integrate"))
    run = _Run(data, device, steps, every=50)
    nu, a = 1.0 / 6.0, 3.0
    volume = 4.0 / 3.0 * math.pi * a ** 3
    drag = 6.0 * math.pi * nu * a * hasimoto_drag_factor(volume / box ** 3)
    predicted = -(ratio - 1.0) * volume * gravity / drag
    value = math.nan
    if run.outcome == "finished":
        d = run.sim.diagnostics()
        value = float(run.sim.spheres.state()["velocity"][0][2] - d.momentum[2] / d.mass)
    if ratio == 1.0:
        scale = volume * gravity / drag
        return _result(name, 3.0, run, nodes, device, "stable", value / scale, 0.0, value / scale, 0.01,
                       f"U_rel = {value:.3g} against the rho = 2 scale {scale:.3g}")
    return _result(name, 3.0, run, nodes, device, "stable", value, predicted, _relative(value, predicted), tolerance,
                   f"U_rel = {value:.4g}, Hasimoto {predicted:.4g}")


def spinning_sphere_in_shear(ratio: float, device: str, tau: float = 1.0, collision: str = "trt",
                             steps: int = 500, tolerance: float = 0.02, sweep: str = "density") -> StabilityResult:
    """A torque-free sphere (free rotation, a = 3) on the mid-plane of simple shear (couette start, Re = rate a^2 /
    nu = 0.1) spins at rate / 2 whatever its density (2 %)."""
    nu = (tau - 0.5) / 3.0
    rate = 0.1 * nu / 9.0
    data = {"scene": {"name": "stability spinning sphere"}, "domain": {"shape": [24, 24, 32], "walls": "z"},
            "fluid": {"tau": tau, "collision": collision}, "shear": {"rate": rate}, "initial": {"kind": "couette"},
            "spheres": {"radius": 3.0, "density_ratio": ratio, "positions": [[11.5, 11.5, 15.5]],
                        "translation": "fixed", "rotation": "free"}}
    run = _Run(data, device, steps, every=50)
    value = float(run.sim.spheres.state()["angular_velocity"][0][1] / (0.5 * rate)) if run.outcome == "finished" \
        else math.nan
    name = f"spinning sphere in shear, density ratio {ratio:g}" if sweep == "density" else \
        f"sphere in shear, {collision.upper()} tau = {tau:g}"
    return _result(name, 3.0, run, 24 * 24 * 32, device, "stable", value, 1.0, value - 1.0, tolerance,
                   f"Omega / (rate/2) = {value:.4g}, rate {rate:.3g}")


# --- tau and collision model: decaying turbulence -----------------------------------------------------------------

def _dissipation(sim) -> tuple[float, float]:
    """(kinetic energy k, dissipation 2 nu <S:S>) per unit mass of the current field, from the device statistics
    pass (Fluid.turbulence_sums: fourth-order central differences of the velocity)."""
    sums = sim.fluid.turbulence_sums()
    nu = sim.derived.fluid.viscosity
    return float(0.5 * sums["component_variance"][0].sum()), float(2.0 * nu * sums["strain_square_gradient"][0])


def decaying_turbulence(tau: float, collision: str, device: str, box: int = 32, rms: float = 0.02,
                        tolerance: float = 0.05) -> StabilityResult:
    """A random solenoidal field (u' = 0.02, k_p = 1) decaying in a periodic box over about one e-fold of its energy
    (at most 200 steps): the energy lost against the integral of the dissipation 2 nu <S:S> sampled every step
    (the energy budget of the Navier-Stokes equations; 5 %), after the 3 tau steps in which the stress of an
    equilibrium start builds up (sampling every step averages the start's step-to-step oscillation of k). The
    spectral peak sits at the box scale so that the fourth-order gradients resolve the field. Closer to tau = 1/2
    than 0.005 the lattice cannot dissipate the small scales: refused before the run."""
    data = {"scene": {"name": "stability decaying turbulence"}, "domain": {"shape": [box] * 3},
            "fluid": {"tau": tau, "collision": collision},
            "initial": {"kind": "random", "rms": rms, "wavenumber": 1}}
    name = f"decaying turbulence, {collision.upper()} tau = {tau:g}"
    expected = "caught" if tau - 0.5 < 0.005 else "stable"
    nu = (tau - 0.5) / 3.0
    k_peak = 2 * math.pi / box
    degraded = collision == "trt" and tau - 0.5 < 0.01
    if degraded:
        # where the method degrades: TRT at Lambda = 3/16 relaxes its odd moments at tau- = 1/2 + Lambda/(tau - 1/2)
        # (38 at tau = 0.505) and dissipates about 8 % more than 2 nu <S:S> here (BGK: 1 %); stated, not hidden
        tolerance = max(tolerance, 0.10)
    skip = int(math.ceil(3 * tau))  # an equilibrium start has no stress yet: it builds up over a few tau
    steps = skip + int(min(200, max(10, 1.0 / (2 * nu * k_peak ** 2))))
    run = _Run(data, device, steps, every=1, probe=_dissipation)
    if expected == "caught" or run.outcome != "finished":
        return _result(name, 0.0, run, box ** 3, device, expected, keywords=("tau",) if expected == "caught" else ())
    energy = np.array([s[0] for s in run.samples[skip:]])
    eps = np.array([s[1] for s in run.samples[skip:]])
    # end points averaged over two steps (at steps 1/2 and N - 1/2): an equilibrium start leaves a
    # step-to-step oscillation of k (decaying as (1 - omega+)^n, slow near tau = 1/2) that single samples would see
    lost = 0.5 * (energy[0] + energy[1]) - 0.5 * (energy[-2] + energy[-1])
    budget = float(np.sum(eps[1:-1]))  # midpoint rule from step 1/2 to step N - 1/2
    return _result(name, 0.0, run, box ** 3, device, expected, lost / energy[0], budget / energy[0],
                   _relative(lost, budget), tolerance,
                   f"energy lost {lost / energy[0]:.4g} from step {skip} to {steps}, dissipation integral "
                   f"{budget / energy[0]:.4g}" + ("; degraded: TRT near tau = 1/2 adds numerical dissipation (10 %)"
                                                  if degraded else ""))


# --- Mach -----------------------------------------------------------------------------------------------------------

def shear_wave(amplitude: float, device: str, n: int = 32, steps: int = 400, tau: float = 0.8) -> StabilityResult:
    """A shear wave u_x = A sin(k y) decays as exp(-nu k^2 t): the fitted viscosity against (tau - 1/2)/3, with a
    tolerance that grows as Ma^2 (1 % + 3 Ma^2); past the Mach limit (A > 0.17) refused before the run."""
    data = {"scene": {"name": "stability shear wave"}, "domain": {"shape": [4, n, 1]}, "fluid": {"tau": tau},
            "initial": {"kind": "shear_wave", "amplitude": amplitude}}
    name = f"shear wave, amplitude {amplitude:g} (Mach {math.sqrt(3) * amplitude:.2f})"
    if amplitude > 0.17:
        return _result(name, 0.0, _Run(data, device, steps), 4 * n, device, "caught", keywords=("Mach",))
    run = _Run(data, device, steps, every=50, probe=lambda sim: sim.diagnostics().kinetic_energy)
    nu = (tau - 0.5) / 3.0
    value = math.nan
    if run.outcome == "finished":
        k = 2 * math.pi / n
        value = math.log(run.samples[0] / run.samples[-1]) / (2 * k * k * steps)
    tolerance = 0.01 + 3.0 * amplitude ** 2
    return _result(name, 0.0, run, 4 * n, device, "stable", value, nu, _relative(value, nu), tolerance,
                   f"nu fitted {value:.5g}, exact {nu:.5g}")


def runaway_flow(device: str) -> StabilityResult:
    """A fully periodic fluid accelerated without bound by a body force (warned before the run): the health check
    must stop it at the Mach ceiling, naming the speed."""
    data = {"scene": {"name": "stability runaway"}, "domain": {"shape": [8, 8, 8]},
            "fluid": {"tau": 0.8, "body_force": [1e-3, 0, 0]}, "run": {"steps": 400}}
    run = _Run(data, device, 400, every=20)
    return _result("runaway flow past the Mach limit", 0.0, run, 512, device, "caught",
                   keywords=("largest lattice speed", "Mach"))


# --- contacts -----------------------------------------------------------------------------------------------------

def collision_case(speed: float, device: str, quick: bool) -> StabilityResult:
    """Head-on approach (lubrication + repulsion, a = 6, no fluid) at `speed`: the smallest gap against the pair ODE
    (validate contacts' case); an overlap fails it."""
    from .validate_contacts import contact_approach

    steps = {1e-4: 600 if quick else 1500, 1e-3: 600 if quick else 1500, 1e-2: 60, 5e-2: 20}[speed]
    r = contact_approach(device, speed, steps)
    return StabilityResult(case=f"head-on collision at {speed:g}, smallest gap", radius=r.radius, value=r.value,
                           reference=r.reference, error=r.error, tolerance=r.tolerance, steps=r.steps, nodes=0,
                           wall_seconds=r.wall_seconds, device=device, note="[expected stable, finished] " + r.note,
                           expected="stable", outcome="finished" if math.isfinite(r.error) else "nan",
                           message="" if math.isfinite(r.error) else "overlap")


def collision_too_fast(device: str) -> StabilityResult:
    """Two heavy spheres in fluid approach at 0.04 with a repulsion chosen for 0.004: they overlap, and the health
    check must stop the run naming the pair and contacts.max_approach_speed."""
    a = 3.0
    data = {"scene": {"name": "stability collision too fast"}, "domain": {"shape": [32, 20, 20]},
            "fluid": {"tau": 0.8}, "spheres": {"radius": a, "density_ratio": 50.0,
                                               "positions": [[12.0, 9.5, 9.5], [12.0 + 2 * a + 0.4, 9.5, 9.5]]},
            "contacts": {"max_approach_speed": 0.004}}

    def push(sim):
        sim.spheres.velocity.assign(np.array([[0.02, 0.0, 0.0], [-0.02, 0.0, 0.0]]))

    run = _Run(data, device, 60, every=2, setup=push)
    return _result("collision faster than the repulsion allows", a, run, 32 * 400, device, "caught",
                   keywords=("overlap", "max_approach_speed"))


def folding_fibre(device: str, steps: int = 600) -> StabilityResult:
    """A fully flexible 3-sphere fibre bent by 60 degrees in strong shear (rate 4e-3, contacts on): the joint may
    fold up to psi_max (67 degrees at j/a = 1.2) where its own spheres touch, never past it (1 % of psi_max), and no
    two spheres may overlap (health check)."""
    data = {"scene": {"name": "stability folding fibre"}, "domain": {"shape": [32, 24, 28], "walls": "z"},
            "fluid": {"tau": 1.0}, "shear": {"rate": 4e-3}, "initial": {"kind": "couette"},
            "spheres": {"radius": 3.0},
            "fibres": {"count": 1, "spheres": 3, "joints": "flexible", "bend_angle": 60.0,
                       "bend_axis": [0.0, 1.0, 0.0], "positions": [[15.5, 11.5, 13.5]], "directions": [[1, 0, 0]]},
            "contacts": {}}
    run = _Run(data, device, steps, every=20, probe=lambda sim: _angle(sim))
    psi_max = math.degrees(2 * math.acos(1 / 1.2))
    value = max(run.samples) if run.outcome == "finished" else math.nan
    error = max(0.0, value - psi_max) / psi_max if math.isfinite(value) else math.nan
    return _result("flexible fibre folding onto itself, largest bend", 3.0, run, 32 * 24 * 28, device, "stable",
                   value, psi_max, error, 0.01, f"largest joint angle {value:.3g} deg of psi_max {psi_max:.3g} (a "
                   "bound: the case passes at or below it)")


def dense_suspension(device: str, count: int = 50, box: int = 40, steps: int = 60,
                     joint_solve: str = "auto") -> StabilityResult:
    """count fibres of 2 spheres (a = 3, contacts on) at random in a periodic box, moving at 0.003 along x: fluid +
    particle momentum conserved (1e-4 relative) and every health check passed. joint_solve: the Execution's
    ('device': the one-block particle kernel coupled to the fluid, on the CPU too)."""
    fibres = {"count": count, "spheres": 2, "arrangement": "random"}
    data = {"scene": {"name": "stability dense suspension"}, "domain": {"shape": [box] * 3}, "fluid": {"tau": 0.8},
            "spheres": {"radius": 3.0, "velocity": [0.003, 0.0, 0.0]}, "fibres": fibres, "contacts": {}}

    def total(sim):
        return float(sim.diagnostics().momentum[0] + sim.spheres.momentum()[0])

    run = _Run(data, Execution(device=device, joint_solve=joint_solve), steps, every=20, probe=total)
    value = run.samples[-1] / run.samples[0] if run.outcome == "finished" else math.nan
    solve = f", {joint_solve} joint solve" if joint_solve != "auto" else ""
    return _result(f"dense suspension, {count} fibres in {box}^3{solve}", 3.0, run, box ** 3, device, "stable",
                   value, 1.0, value - 1.0, 1e-4, f"momentum ratio {value:.7g}, {2 * count} spheres")


def stiff_lubricated_cloud(device: str, steps: int = 60) -> StabilityResult:
    """27 light spheres (M = 1, zeta dt / m* ~ 10^2) 0.2 apart on a periodic lattice, random velocities, lubrication
    alone with the adaptive sub-steps (no fluid): the implicit lubrication must never add kinetic energy (the largest
    step-to-step energy ratio at most 1). samples: the kinetic energy after each step (the start first) and the
    sub-steps each step ran (quiet 3, engaged 8)."""
    from dataclasses import replace

    from ..core.particles import ADVANCE_ARGUMENTS, granular_update
    from .validate_contacts import CONTACT_RADIUS, _contact_params

    a = CONTACT_RADIUS
    pitch = 2 * a + 0.2  # close enough that some steps engage the repulsion's count (8) and others are quiet (3)
    g = np.arange(3) * pitch + pitch / 2
    x = np.array([[i, j, k] for i in g for j in g for k in g])
    v = np.random.default_rng(3).normal(0.0, 0.01, x.shape)
    params, _ = _contact_params(repulsion=False)
    params = replace(params, adaptive=True, rebuild_every=8)
    start = time.perf_counter()
    update, arrays = granular_update(x, np.full(27, a), np.ones(27), (3 * pitch,) * 3, params, device, 8,
                                     velocity=v, quiet_substeps=3)
    energy, planned = [0.5 * float((v ** 2).sum())], []
    state = [arrays[k] for k in ADVANCE_ARGUMENTS]
    for _ in range(steps):
        update.advance(*state)
        energy.append(0.5 * float((arrays["velocity"].numpy() ** 2).sum()))
        planned.append(int(update.contacts.schedule.numpy()[0]))
    seconds = time.perf_counter() - start
    ratio = max(e1 / e0 for e0, e1 in zip(energy[:-1], energy[1:], strict=True))
    finite = math.isfinite(ratio)
    return StabilityResult(case="stiff lubricated cloud, largest energy ratio per step", radius=a,
                           value=ratio, reference=1.0, error=max(0.0, ratio - 1.0) if finite else math.nan,
                           tolerance=1e-12, steps=steps, nodes=0, wall_seconds=seconds, device=device,
                           note=f"[expected stable, finished] energy {energy[0]:.3g} -> {energy[-1]:.3g} over "
                           f"{steps} steps (a bound: the case passes at or below 1)", expected="stable",
                           outcome="finished" if finite else "nan", message="" if finite else "non-finite energy",
                           samples={"energy": energy, "substeps_ran": planned})


def _cohesive_pair_data(contacts: dict, gap: float = 0.3) -> dict:
    a = 3.0
    return {"scene": {"name": "stability cohesive pair"}, "domain": {"shape": [32, 24, 24]}, "fluid": {"tau": 0.8},
            "spheres": {"radius": a, "positions": [[12.0, 11.5, 11.5], [12.0 + 2 * a + gap, 11.5, 11.5]]},
            "contacts": {"cohesion": "constant", "cohesion_range": 0.5, **contacts}}


def cohesive_pair_in_fluid(device: str, force: float = 0.05, steps: int = 600) -> StabilityResult:
    """Two free spheres of a = 3 in quiescent fluid, 0.3 apart, pulled together by a constant cohesion of F_p =
    force through the lubrication: stable, and resting at the gap where the repulsion balances the attraction,
    h_r - F_p / k_r, to 1 % of h_r (the lubrication saturates below h_min, so the pair arrives in a few hundred
    steps)."""
    data = _cohesive_pair_data({"cohesion_force": force})

    def gap(sim):
        x = sim.spheres.state()["position"]
        return float(np.linalg.norm(x[1] - x[0]) - 6.0)

    run = _Run(data, device, steps, every=20, probe=gap)
    if run.outcome != "finished":
        return _result("cohesive pair pulled together in fluid", 3.0, run, 32 * 24 * 24, device, "stable")
    p = run.sim.derived.contacts
    static = p.repulsion_range - force / p.stiffness
    value = run.samples[-1]
    return _result("cohesive pair pulled together in fluid", 3.0, run, 32 * 24 * 24, device, "stable", value, static,
                   (value - static) / p.repulsion_range, 0.01,
                   note=f"gap {run.samples[0]:.3g} -> {value:.5g}, static {static:.5g} (h_r {p.repulsion_range:.3g}, "
                   f"F_p {force:g}, k_r {p.stiffness:.4g})")


def cohesion_too_strong(device: str) -> StabilityResult:
    """A pull-off force past half of what the repulsion holds (k_r h_r / 2): refused before the run, naming
    contacts.cohesion_force."""
    run = _Run(_cohesive_pair_data({"cohesion_force": 100.0}), device, 10)
    return _result("cohesion stronger than the repulsion holds", 3.0, run, 32 * 24 * 24, device, "caught",
                   keywords=("contacts.cohesion_force", "k_r h_r / 2"))


def tangential_spring_too_stiff(device: str) -> StabilityResult:
    """A friction spring with k_t = k_r (3.5 times the default 2/7): its contact time is not resolved by the
    contacts' sub-steps, refused before the run with the sub-steps it would need."""
    data = _cohesive_pair_data({"friction": 0.3, "tangential_stiffness": 1.0})
    data["contacts"].pop("cohesion")
    run = _Run(data, device, 10)
    return _result("friction spring stiffer than the sub-steps resolve", 3.0, run, 32 * 24 * 24, device, "caught",
                   keywords=("contacts.tangential_stiffness", "sub-steps"))


def stability_suite(device: str, quick: bool) -> list:
    """The stability map (docs/STABILITY.md). --quick: a = 3, small boxes, few steps, on the CPU in minutes."""
    cases = [(bent_doublet, dict(gamma_star=g)) for g in STIFFNESS_STARS]
    cases += [(fibre_in_shear, dict(gamma_star=g)) for g in (None,) + STIFFNESS_STARS[:-1]]
    cases += [(settling_sphere, dict(ratio=r)) for r in (0.5, 1.0, 1.2, 3.0, 10.0)]
    cases += [(settling_sphere, dict(ratio=1.0, internal="rigid"))]
    cases += [(spinning_sphere_in_shear, dict(ratio=r)) for r in (0.5, 1.0, 1.2, 3.0, 10.0)]
    taus = (0.5005, 0.505, 0.51, 0.6, 1.0, 2.0)
    cases += [(decaying_turbulence, dict(tau=t, collision=c)) for c in ("trt", "bgk") for t in taus]
    shear_taus = (0.6, 1.0, 2.0) if quick else (0.51, 0.6, 1.0, 2.0)
    # ten rotational response times rho_p a^2 / (15 nu) of the a = 3 sphere, at least 500 steps (5400 at tau 0.51)
    cases += [(spinning_sphere_in_shear, dict(ratio=3.0, tau=t, collision=c, sweep="tau",
                                              steps=max(500, math.ceil(10 * 3.0 * 9.0 / (15 * (t - 0.5) / 3.0)))))
              for c in ("trt", "bgk") for t in shear_taus]
    cases += [(shear_wave, dict(amplitude=u)) for u in (0.01, 0.05, 0.1, 0.15, 0.2, 0.3)]
    cases += [(runaway_flow, {})]
    cases += [(collision_case, dict(speed=v, quick=quick)) for v in (1e-4, 1e-3, 1e-2, 5e-2)]
    cases += [(collision_too_fast, {}), (folding_fibre, {})]
    cases += [(dense_suspension, dict(box=48, steps=40, joint_solve=solve) if quick
               else dict(box=64, steps=400, joint_solve=solve)) for solve in ("host", "device")]
    cases += [(stiff_lubricated_cloud, {})]
    cases += [(cohesive_pair_in_fluid, {}), (cohesion_too_strong, {}), (tangential_spring_too_stiff, {})]
    return cases
