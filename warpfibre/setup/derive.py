"""From a validated scene to the lattice numbers the kernels run with, and the run's dimensionless numbers.

This is the only place where dimensionless targets (a Reynolds number, a shear rate in units of the
viscous time) become lattice values. Everything it derives is checked against the known limits
(METHOD.md §1.4): what cannot work is refused with a SceneError before anything runs, what works with
a known cost is returned as a warning.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from .scene import MACH_WARN_SPEED, Scene, SceneError, check_speed, face_velocities, wall_axes, wall_mask

AXES = "xyz"
#: BGK loses robustness below this tau once gradients are under-resolved (METHOD.md §1.4).
BGK_FRAGILE_TAU = 0.51
#: Smallest tau - 1/2 of a turbulent (random) field: as for forced turbulence (derive_turbulence).
RANDOM_FIELD_TAU_MARGIN = 0.005
#: Fastest bending mode omega_max = 2 sqrt(gamma / I) (radians per lattice step) the immersed-boundary coupling
#: follows. The hydrodynamic load is computed once per lattice step and held over the particle sub-steps, so a
#: bending mode that turns by about a radian within one step is driven by a lagging load: measured (validate
#: stability, a = 3, rho_s = 3, tau = 1) a bent doublet relaxes at 0.61 and 0.86 rad per step and diverges at 1.05
#: and 1.36 whatever the sub-steps. Past the limit a straight fibre is welded (the gamma -> infinity limit).
BENDING_COUPLING_LIMIT = 0.9
#: Bending mode above which the lag of the load costs accuracy (warned).
BENDING_COUPLING_WARN = 0.6


@dataclass(frozen=True)
class FluidParameters:
    """Lattice parameters of the fluid of one scene (lattice units).

    Attributes:
        tau: even relaxation time, nu = (tau - 1/2)/3.
        viscosity: kinematic viscosity nu.
        omega_plus, omega_minus: even / odd relaxation rates (equal for BGK).
        collision: 'trt' or 'bgk'.
        magic: the TRT parameter Lambda = (1/omega_plus - 1/2)(1/omega_minus - 1/2) in force.
        body_force: uniform force density (3,).
        wall_axes: the axes (0, 1, 2) with half-way walls normal to them, in order; () when fully periodic.
        wall_velocities: [axis][0 lower, 1 upper] -> (3,) velocity of each wall face (zero on periodic axes).
        shear_rate: the imposed shear rate, or None.
        expected_max_speed: the largest lattice speed the set-up implies (walls, initial field, Poiseuille peak).
        turbulence: the linear forcing of a turbulence scene, or None.
        storage: how the populations are stored, 'fp32', 'fp16s' or 'fp16c' (warpfibre.kernels.storage).
    """

    tau: float
    viscosity: float
    omega_plus: float
    omega_minus: float
    collision: str
    magic: float
    body_force: tuple[float, float, float]
    wall_axes: tuple[int, ...]
    wall_velocities: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...]
    shear_rate: float | None
    expected_max_speed: float
    turbulence: TurbulenceParameters | None = None
    storage: str = "fp32"

    @property
    def wall_mask(self) -> int:
        """The wall axes as the bit mask the kernels compile for (bit k: walls normal to axis k; 0: periodic)."""
        return wall_mask(self.wall_axes)


@dataclass(frozen=True)
class TurbulenceParameters:
    """Lattice parameters of linear forcing (METHOD.md §6; lattice units).

    Attributes:
        scheme: 'cb' or 'rm'; hold: 'both', 'energy' or 'dissipation'.
        rms_velocity: target u' (one component); target_energy: k0 = 3/2 u'^2.
        dissipation: target eps; forcing_coefficient: A = eps / (3 u'^2) = eps / (2 k0).
        integral_scale: l = u'^3 / eps; eddy_turnover_time: T_L = l / u'.
        kolmogorov_length: eta = (nu^3 / eps)^(1/4); length: a of the targets.
        control_rate: 1 / (controller_time T_L) per step when a controller runs (hold 'energy' or 'both'), else 0.
        statistics_every: steps between turbulence statistics.
        projection_interval: steps between acoustic projections (0: none).
        update_every: steps between the device-side forcing updates (kernels.forcing.update_forcing).
    """

    scheme: str
    hold: str
    rms_velocity: float
    target_energy: float
    dissipation: float
    forcing_coefficient: float
    integral_scale: float
    eddy_turnover_time: float
    kolmogorov_length: float
    length: float
    control_rate: float
    statistics_every: int
    projection_interval: int = 0
    update_every: int = 1


@dataclass(frozen=True)
class Derived:
    """Everything derived from a scene: the fluid parameters, dimensionless numbers, warnings."""

    fluid: FluidParameters
    numbers: dict[str, float] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    sphere_centres: tuple[tuple[float, float, float], ...] = ()
    fibres: tuple[FibreParameters, ...] = ()  # one per fibre table of the scene
    contacts: ContactParameters | None = None  # None: the scene has no [contacts]

    @property
    def substeps(self) -> int:
        """Particle sub-steps per lattice step: the largest the fibres and the contacts need (with adaptive contact
        sub-steps, the count of the steps in which a pair is engaged)."""
        return max([1] + [f.substeps for f in self.fibres] + ([self.contacts.substeps] if self.contacts else []))

    @property
    def quiet_substeps(self) -> int:
        """Particle sub-steps of a lattice step in which no pair can reach the repulsion range: the fibres' own
        count with adaptive contact sub-steps (ContactParameters.adaptive), else the same as substeps."""
        if self.contacts is not None and not self.contacts.adaptive:
            return self.substeps
        return max([1] + [f.substeps for f in self.fibres])

    def to_dict(self) -> dict:
        out = {"fluid": asdict(self.fluid), "numbers": dict(self.numbers), "warnings": list(self.warnings),
               "sphere_centres": [list(c) for c in self.sphere_centres],
               "fibres": [asdict(f) for f in self.fibres]}
        if self.contacts is not None:
            out["contacts"] = asdict(self.contacts)
        return out


@dataclass(frozen=True)
class FibreParameters:
    """Lattice parameters of the fibres (all fibres of a scene share them).

    Attributes:
        bending_stiffness: gamma (lattice units), 0 for flexible and stiff joints.
        stiffness_star: gamma / (12 pi nu rho a^2 u_ref), or None without a reference velocity.
        rod_length: j; psi_max: the bend at which neighbouring spheres touch, cos(psi_max / 2) = a / j.
        substeps: particle sub-steps per lattice step.
        joints: the joints the run uses: the table's fibres.joints, or 'stiff' where a bending stiffness is past
            the coupling limit (BENDING_COUPLING_LIMIT) and the fibre starts straight.
        bending_rate: omega_max = 2 sqrt(gamma / I) of the spring (radians per lattice step; 0 without one).
    """

    bending_stiffness: float
    stiffness_star: float | None
    reference_velocity: float | None
    rod_length: float
    psi_max: float
    substeps: int
    joints: str = ""
    bending_rate: float = 0.0


#: contacts.cohesion as the kernels read it (ContactParameters.cohesion).
COHESION_NONE, COHESION_CONSTANT, COHESION_VAN_DER_WAALS = 0, 1, 2
COHESION_LAWS = {"none": COHESION_NONE, "constant": COHESION_CONSTANT, "van_der_waals": COHESION_VAN_DER_WAALS}


@dataclass(frozen=True)
class ContactParameters:
    """Lattice parameters of the sphere contacts (METHOD.md §5; warpfibre.contacts).

    Attributes:
        lubrication, repulsion: which forces act.
        viscosity: dynamic viscosity mu = rho_f nu of the lubrication law.
        cutoff: h_c; saturation_gap: h_min (lattice spacings, absolute); repulsion_range: h_r (absolute).
        stiffness: k_r; max_approach_speed: the v_max it was chosen for; reduced_mass: m* of two spheres.
        damping_ratio: zeta of the repulsion's dashpot, c = 2 zeta sqrt(k_r m*) with m* the pair's reduced mass (the
            sphere's mass against a wall), zeta = -ln e / sqrt(pi^2 + ln^2 e) for the restitution e (0: elastic).
        contact_time: t_c = pi sqrt(m* / k_r) (lattice steps); substeps: sub-steps per step with dt_s <= t_c / 20.
        skin: extra gap of the pair list.
        rebuild_every: lattice steps between pair-list rebuilds (pair_list_interval).
        adaptive: the `substeps` run only in lattice steps where a listed pair's gap is below engage_gap (any other
            step takes Derived.quiet_substeps).
        cohesion: the attraction's law (COHESION_*); cohesion_force: its pull-off force F_p (lattice units);
            cohesion_range: h_a (absolute), the gap below which it acts (cohesion_at).
        friction: mu_f of the tangential contact force (0: none); tangential_stiffness: its spring's k_t.
    """

    lubrication: bool
    repulsion: bool
    viscosity: float
    cutoff: float
    saturation_gap: float
    repulsion_range: float
    stiffness: float
    max_approach_speed: float
    reduced_mass: float
    contact_time: float
    substeps: int
    skin: float
    rebuild_every: int = 1
    adaptive: bool = False
    damping_ratio: float = 0.0
    cohesion: int = COHESION_NONE
    cohesion_force: float = 0.0
    cohesion_range: float = 0.0
    friction: float = 0.0
    tangential_stiffness: float = 0.0

    def cohesion_at(self, gap):
        """The attraction of a pair (not joined neighbours) at surface gap h (array or float): 0 at or above h_a;
        constant law: F_p; van der Waals: F_p (1/h_e^2 - 1/h_a^2) / (1/h_r^2 - 1/h_a^2), h_e = max(h, h_r), which is
        A a* / 6 (1/h_e^2 - 1/h_a^2) (Derjaguin's sphere-sphere force A a* / 6 h^2, a* = a_1 a_2 / (a_1 + a_2),
        shifted to zero at the cut-off and saturating inside the repulsion range). Its pull-off force, the largest
        net attraction against the repulsion, is F_p in both: the attraction is largest at h_r, and inside h_r the
        repulsion grows while it stays."""
        h = np.asarray(gap, float)
        if self.cohesion == COHESION_NONE:
            return np.zeros_like(h)
        if self.cohesion == COHESION_CONSTANT:
            shape = np.ones_like(h)
        else:
            h_a, h_r = self.cohesion_range, self.repulsion_range
            shape = (1.0 / np.maximum(h, h_r) ** 2 - 1.0 / h_a ** 2) / (1.0 / h_r ** 2 - 1.0 / h_a ** 2)
        return np.where(h < self.cohesion_range, self.cohesion_force * shape, 0.0)

    @property
    def engage_gap(self) -> float:
        """Gap below which a pair engages the repulsion's sub-steps for the coming lattice step: h_r plus the most a
        gap can shrink in one step, skin / rebuild_every (the health check keeps 2 max|U| rebuild_every below the
        skin, Simulation._check_contacts), so a pair above it cannot reach the repulsion before the step ends."""
        return self.repulsion_range + self.skin / self.rebuild_every

    @property
    def search_range(self) -> float:
        """Gap below which pairs are listed: the largest force range plus the skin."""
        ranges = ([self.cutoff] if self.lubrication else []) + ([self.repulsion_range] if self.repulsion else []) + (
            [self.cohesion_range] if self.cohesion != COHESION_NONE else [])
        return max(ranges or [0.0]) + self.skin


#: Most lattice steps between pair-list rebuilds (a power of two: captured step cycles are powers of two).
MAX_REBUILD_INTERVAL = 8


def pair_list_interval(skin: float, expected_speed: float) -> int:
    """Steps K between pair-list rebuilds: the largest power of two up to MAX_REBUILD_INTERVAL with
    2 v K < skin (v: the scene's largest expected speed, a bound with margin: turbulence counts five u_rms). In K
    steps a gap shrinks by at most 2 max|U| K, so a pair outside the list cannot reach the force range before the
    next rebuild; the health check measures the speeds (Simulation._check_contacts)."""
    k = 1
    while 2 * k <= MAX_REBUILD_INTERVAL and 2.0 * expected_speed * (2 * k) < skin:
        k *= 2
    return k


#: Contact-time resolution: particle sub-steps per contact duration t_c (DEM practice, METHOD.md §5.3).
STEPS_PER_CONTACT = 20
#: Sub-steps per contact time with a dashpot (restitution e < 1): its force jumps from 0 to c w when a pair enters the
#: repulsion range, and the part of the entry sub-step spent outside it makes an O(dt_s) error in the impulse that
#: depends on the phase of entry (measured, e = 0.5 at v_max, a = 6, trapezoidal dashpot: +2.3 % against a wall at
#: t_c / dt_s = 22.6, +0.7 % at 45, within 0.2 % at 90 and 180; e = 0.2: +2.2 % (pair) at 90, +1.0 % at 180). The
#: damped steps are engaged ones only (the adaptive sub-steps), so the cost falls where a pair is in contact.
STEPS_PER_DAMPED_CONTACT = 160


def contact_stiffness(reduced_mass: float, max_approach_speed: float, repulsion_range: float) -> float:
    """k_r = m* (v_max / delta_allow)^2 with delta_allow = h_r / 2: a pair approaching at v_max penetrates the
    repulsion zone by at most half its width, so the gap stays > 0 (METHOD.md §5.3)."""
    return reduced_mass * (max_approach_speed / (0.5 * repulsion_range)) ** 2


def contact_substeps(reduced_mass: float, stiffness: float, dt: float = 1.0,
                     per_contact: int = STEPS_PER_CONTACT) -> tuple[float, int]:
    """(t_c, sub-steps) with t_c = pi sqrt(m* / k_r) and dt / substeps <= t_c / per_contact."""
    contact_time = math.pi * math.sqrt(reduced_mass / stiffness)
    return contact_time, max(1, math.ceil(per_contact * dt / contact_time))


def contact_parameters(spec, radius: float, mass: float, viscosity: float, max_approach_speed: float,
                       source: str = "<contacts>") -> ContactParameters:
    """Contact parameters of a [contacts] section for equal spheres of radius a and (translational) mass M."""
    saturation_gap, repulsion_range = spec.saturation * radius, spec.repulsion_range * radius
    if spec.lubrication and saturation_gap >= spec.cutoff:
        raise SceneError(source, "contacts.saturation", spec.saturation, f"must give h_min = saturation * a below "
                         f"contacts.cutoff = {spec.cutoff:g} (now {saturation_gap:.4g})")
    reduced_mass = 0.5 * mass
    stiffness = spec.stiffness or contact_stiffness(reduced_mass, max_approach_speed, repulsion_range)
    contact_time, substeps = contact_substeps(reduced_mass, stiffness, per_contact=STEPS_PER_CONTACT if
                                              spec.restitution >= 1.0 else STEPS_PER_DAMPED_CONTACT)
    return ContactParameters(lubrication=spec.lubrication, repulsion=spec.repulsion, viscosity=viscosity,
                             cutoff=spec.cutoff, saturation_gap=saturation_gap, repulsion_range=repulsion_range,
                             stiffness=stiffness, max_approach_speed=max_approach_speed, reduced_mass=reduced_mass,
                             contact_time=contact_time, substeps=substeps if spec.repulsion else 1, skin=spec.skin,
                             damping_ratio=damping_ratio(spec.restitution))


def damping_ratio(restitution: float) -> float:
    """zeta of a linear spring-dashpot whose collision (the force acting while the gap is below h_r, the dashpot's pull
    at the end included) leaves the approach speed times e: e = exp(-pi zeta / sqrt(1 - zeta^2))."""
    if restitution >= 1.0:
        return 0.0
    log = math.log(restitution)
    return -log / math.sqrt(math.pi ** 2 + log ** 2)


def derive_contacts(scene: Scene, nu: float, expected_speed: float, numbers: dict, warnings: list[str],
                    shear_rate: float | None = None):
    """The [contacts] parameters of a scene: k_r from v_max, sub-steps from t_c, the cohesion, with their checks."""
    from .scene import Spheres

    src, spec = scene.source, scene.contacts
    if scene.spheres is None and not scene.fibres:
        raise SceneError(src, "contacts", "given", "needs spheres: add a [spheres] or [fibres] section")
    spheres = scene.spheres or Spheres()
    if spheres.translation != "free" or spheres.rotation != "free":
        key = "spheres.translation" if spheres.translation != "free" else "spheres.rotation"
        raise SceneError(src, key, getattr(spheres, key.split(".")[1]), "must be 'free' in a scene with [contacts] "
                         "(contacts move the spheres through the particle sub-steps)")
    volume = 4.0 / 3.0 * math.pi * spheres.radius ** 3
    mass = spheres.density_ratio * volume
    if spheres.internal_fluid == "rigid":
        mass -= volume  # the effective mass the update divides by (METHOD.md §2.6 (a))
    v_max = spec.max_approach_speed or max(0.01, expected_speed)
    p = contact_parameters(spec, spheres.radius, mass, nu, v_max, src)
    if spec.repulsion:
        penetration = v_max * math.sqrt(p.reduced_mass / p.stiffness)
        if penetration >= p.repulsion_range:
            raise SceneError(src, "contacts.stiffness", spec.stiffness, f"must be >= "
                             f"{contact_stiffness(p.reduced_mass, v_max, 2.0 * p.repulsion_range):.4g}: at "
                             f"v_max = {v_max:g} a pair would penetrate {penetration:.3g} > h_r = "
                             f"{p.repulsion_range:.3g} and overlap")
        wall_penetration = v_max * math.sqrt(mass / p.stiffness)  # a wall is a partner of infinite mass
        if wall_axes(scene.domain.walls) and wall_penetration >= p.repulsion_range:
            raise SceneError(src, "contacts.stiffness", spec.stiffness, f"must be >= "
                             f"{contact_stiffness(mass, v_max, 2.0 * p.repulsion_range):.4g}: at v_max = {v_max:g} a "
                             f"sphere would penetrate {wall_penetration:.3g} > h_r = {p.repulsion_range:.3g} into a "
                             "wall's repulsion and reach the wall")
        if p.substeps > 256:
            warnings.append(f"contacts need {p.substeps} particle sub-steps per lattice step (t_c = "
                            f"{p.contact_time:.3g}); lower contacts.max_approach_speed if approaches are slower")
    if 2.0 * expected_speed >= spec.skin:
        raise SceneError(src, "contacts.skin", spec.skin, f"must exceed twice the largest expected speed "
                         f"({2.0 * expected_speed:.3g}): a gap may shrink by that much in one step")
    p = replace(p, rebuild_every=pair_list_interval(spec.skin, expected_speed),
                adaptive=bool(spec.adaptive_substeps and spec.repulsion))
    for f in scene.fibres:
        # joined neighbours sit 2 a (j/a - 1) apart: inside h_r the repulsion pushes on every joint, all the time
        if spec.repulsion and f.spheres > 1 and 2.0 * spheres.radius * (f.rod_ratio - 1.0) < p.repulsion_range:
            warnings.append(f"fibres.rod_ratio = {f.rod_ratio:g} puts a fibre's joined neighbours "
                            f"{2.0 * spheres.radius * (f.rod_ratio - 1.0):.3g} apart, inside the repulsion range h_r = "
                            f"{p.repulsion_range:.3g}: the repulsion pushes on every joint (k_r h_r = "
                            f"{p.stiffness * p.repulsion_range:.3g}) and can drive the run unstable; use a rod ratio "
                            f"above {1.0 + p.repulsion_range / (2.0 * spheres.radius):.4g}")
            break
    if spec.cohesion != "none":
        p = derive_cohesion(scene, p, spheres.radius, nu, shear_rate, numbers)
        if spheres.density_ratio < LIGHT_COHESIVE_DENSITY_RATIO:
            warnings.append(f"contacts.cohesion on spheres of density ratio {spheres.density_ratio:g}: near neutral "
                            "buoyancy the immersed boundary's coupling carries strong contact forces poorly (the "
                            "reduced flocculation scene at a pull-off force of 5 viscous forces went unstable at step "
                            "120 at density ratio 1 and ran at 3; docs/STABILITY.md): watch the run's health, or "
                            "lower contacts.cohesion_force")
    if spec.friction > 0.0:
        p = derive_friction(scene, p, numbers)
    numbers.update({"contact_stiffness": p.stiffness, "contact_time": p.contact_time,
                    "contact_substeps": p.substeps, "contact_max_approach_speed": v_max,
                    "contact_rebuild_every": p.rebuild_every,
                    "lubrication_prefactor": 6.0 * math.pi * nu * (0.5 * spheres.radius) ** 2})
    return p


#: Below this density ratio a cohesive scene is warned (derive_contacts): measured unstable at 1, stable at 3.
LIGHT_COHESIVE_DENSITY_RATIO = 1.5


def derive_cohesion(scene: Scene, p: ContactParameters, radius: float, nu: float, shear_rate: float | None,
                    numbers: dict) -> ContactParameters:
    """The cohesion of a [contacts] section (ContactParameters.cohesion_at), with its checks: a pull-off force the
    repulsion holds (the pair's rest gap stays above h_r / 2), a range between h_r and the skin, and a law no stiffer
    than the repulsion its sub-steps resolve."""
    src, spec = scene.source, scene.contacts
    if spec.cohesion_force is None:
        raise SceneError(src, "contacts.cohesion_force", None, f"must be given with contacts.cohesion = "
                         f"'{spec.cohesion}': the pull-off force (> 0, in contacts.cohesion_units)")
    if not spec.repulsion:
        raise SceneError(src, "contacts.repulsion", False, "must be true with contacts.cohesion: without the "
                         "repulsion nothing keeps an attracted pair from overlapping")
    if spec.cohesion_range <= p.repulsion_range:
        raise SceneError(src, "contacts.cohesion_range", spec.cohesion_range, f"must exceed the repulsion range h_r "
                         f"= {p.repulsion_range:.4g} (contacts.repulsion_range times a)")
    if spec.cohesion_range > spec.skin:
        raise SceneError(src, "contacts.cohesion_range", spec.cohesion_range, f"must be at most contacts.skin = "
                         f"{spec.skin:g}: the pair list holds pairs up to the force range plus the skin, and a range "
                         "past the skin would be missed between rebuilds")
    viscous = 6.0 * math.pi * nu * radius ** 2 * (shear_rate or 0.0)  # the Stokes force unit, mu = nu (rho = 1)
    if spec.cohesion_units == "stokes":
        if shear_rate is None:
            raise SceneError(src, "contacts.cohesion_units", "stokes", "needs a shear scene (the unit is 6 pi mu a^2 "
                             "rate): give cohesion_force in lattice units")
        force = spec.cohesion_force * viscous
    else:
        force = spec.cohesion_force
    p = replace(p, cohesion=COHESION_LAWS[spec.cohesion], cohesion_force=force,
                cohesion_range=spec.cohesion_range)
    # at rest the attraction compresses the repulsion by F_p / k_r: past h_r / 2 a pair that is also approaching
    # could reach contact (k_r was chosen for a penetration of h_r / 2 at v_max)
    if force > 0.5 * p.stiffness * p.repulsion_range:
        raise SceneError(src, "contacts.cohesion_force", spec.cohesion_force, f"must give F_p <= k_r h_r / 2 = "
                         f"{0.5 * p.stiffness * p.repulsion_range:.4g} (now {force:.4g}): the attraction would "
                         "press the pair through half the repulsion range; raise contacts.stiffness or "
                         "contacts.max_approach_speed")
    # the speeds the cohesion gives: a resting pair's peak must stay within the speeds the scene was sized for
    # (v_max: the repulsion's k_r, and the fluid around the spheres), and a pair that meets at v_max must still be
    # stopped by the repulsion on top of the attraction's own push
    peak, _ = cohesive_approach(p, 0.0, radius)
    _, entry = cohesive_approach(p, p.max_approach_speed, radius)
    numbers["cohesion_peak_speed"], numbers["cohesion_entry_speed"] = peak, entry
    lubricated = " and the lubrication" if p.lubrication else ""
    if peak > p.max_approach_speed:
        raise SceneError(src, "contacts.cohesion_force", spec.cohesion_force, f"pulls a resting pair together at up "
                         f"to {peak:.3g} (the pair's equation of motion under the cohesion{lubricated}), faster than "
                         f"the largest approach speed v_max = {p.max_approach_speed:.3g} the contacts and the fluid "
                         "were sized for: lower contacts.cohesion_force or contacts.cohesion_range, or raise "
                         f"contacts.max_approach_speed to {peak:.3g} or more")
    if entry * math.sqrt(p.reduced_mass / p.stiffness) + force / p.stiffness >= p.repulsion_range:
        raise SceneError(src, "contacts.cohesion_force", spec.cohesion_force, f"pulls a pair that meets at v_max = "
                         f"{p.max_approach_speed:.3g} into the repulsion at {entry:.3g} (the pair's equation of "
                         f"motion under the cohesion{lubricated}), faster than the repulsion (k_r = "
                         f"{p.stiffness:.4g}) stops it within h_r = {p.repulsion_range:.3g} on top of the attraction: "
                         "lower contacts.cohesion_force or contacts.cohesion_range, or raise contacts.stiffness")
    if p.cohesion == COHESION_VAN_DER_WAALS:
        # the law's stiffness at h_r, 2 C / h_r^3, against the repulsion's k_r that fixed the sub-steps
        stiffness = 2.0 * force / p.repulsion_range ** 3 / (1.0 / p.repulsion_range ** 2 - 1.0 / p.cohesion_range ** 2)
        if stiffness > p.stiffness:
            raise SceneError(src, "contacts.cohesion_force", spec.cohesion_force, f"gives a van der Waals stiffness "
                             f"{stiffness:.4g} at h_r, above the repulsion's k_r = {p.stiffness:.4g} that the "
                             "sub-steps resolve: lower it, widen contacts.cohesion_range or raise contacts.stiffness")
        a_star = 0.5 * radius
        numbers["cohesion_hamaker"] = 6.0 * force / a_star / (1.0 / p.repulsion_range ** 2
                                                              - 1.0 / p.cohesion_range ** 2)
    h_r, h_a = p.repulsion_range, p.cohesion_range
    if p.cohesion == COHESION_CONSTANT:
        energy = force * (h_a - h_r)
    else:  # C (1/h_r - 1/h_a - (h_a - h_r) / h_a^2), C = F_p / (1/h_r^2 - 1/h_a^2)
        energy = force * (1.0 / h_r - 1.0 / h_a - (h_a - h_r) / h_a ** 2) / (1.0 / h_r ** 2 - 1.0 / h_a ** 2)
    numbers["cohesion_force"] = force
    numbers["cohesion_energy"] = energy  # the work to pull a pair from h_r out of range (lattice units)
    if viscous > 0.0:
        numbers["cohesion_over_viscous"] = force / viscous
    return p


def derive_friction(scene: Scene, p: ContactParameters, numbers: dict) -> ContactParameters:
    """The friction of a [contacts] section: k_t = (k_t / k_r) k_r, with the check that its contact time (pi sqrt(m_t
    / k_t), m_t = (2/7) m* for solid spheres) is resolved by the contacts' sub-steps as the normal one is."""
    src, spec = scene.source, scene.contacts
    if not spec.repulsion:
        raise SceneError(src, "contacts.repulsion", False, "must be true with contacts.friction: the Coulomb limit is "
                         "a multiple of the repulsion's push")
    k_t = spec.tangential_stiffness * p.stiffness
    per_contact = STEPS_PER_CONTACT if p.damping_ratio == 0.0 else STEPS_PER_DAMPED_CONTACT
    tangential_time, needed = contact_substeps(2.0 / 7.0 * p.reduced_mass, k_t, per_contact=per_contact)
    if needed > p.substeps:
        raise SceneError(src, "contacts.tangential_stiffness", spec.tangential_stiffness, f"gives a tangential "
                         f"contact time {tangential_time:.3g} that needs {needed} particle sub-steps per step, where "
                         f"the contacts run {p.substeps}: at most about "
                         f"{spec.tangential_stiffness * (p.substeps / needed) ** 2:.3g} here "
                         "(2/7 matches the normal spring)")
    numbers["friction_tangential_stiffness"] = k_t
    return replace(p, friction=spec.friction, tangential_stiffness=k_t)


def cohesive_approach(p: ContactParameters, start_speed: float, radius: float) -> tuple[float, float]:
    """(peak, entry): the largest approach speed of a pair of equal spheres (radius a, reduced mass m*) pulled in by
    the cohesion from the gap h_a, where it enters at start_speed, and its speed on reaching the repulsion range h_r:
    m* dw/dt = F(h) - zeta(h) w, dh/dt = -w, with the cohesion F (ContactParameters.cohesion_at) and, where it is
    on, the lubrication zeta = 6 pi mu a*^2 (1/h_e - 1/h_c) below h_c (a* = a / 2). Implicit in the drag (stable at
    any zeta dt / m*, and at the terminal speed F / zeta for dt >> m* / zeta), in steps that move the gap by at most
    about 0.3 % of itself: a few thousand steps whatever the speeds (against steps of 0.005: the entry speed within
    0.2 %, the peak within 1 %)."""
    h, w, peak = p.cohesion_range * (1.0 - 1e-9), start_speed, start_speed  # (just inside: F(h_a) = 0)
    a_star = 0.5 * radius
    for _ in range(100_000):
        if h <= p.repulsion_range:
            break
        force = float(p.cohesion_at(h))
        zeta = 0.0
        if p.lubrication and h < p.cutoff:
            zeta = 6.0 * math.pi * p.viscosity * a_star ** 2 * (1.0 / max(h, p.saturation_gap) - 1.0 / p.cutoff)
        # the gap moves by w dt + F dt^2 / m* at most: each term held to 0.3 % of h
        dt = min(0.003 * h / max(w, 1e-300), math.sqrt(0.003 * h * p.reduced_mass / max(force, 1e-300)))
        w = (w + dt * force / p.reduced_mass) / (1.0 + dt * zeta / p.reduced_mass)
        peak = max(peak, w)
        h -= dt * w
    return peak, w


def relaxation_rates(tau: float, collision: str, magic: float) -> tuple[float, float]:
    """(omega_plus, omega_minus) for TRT at fixed magic parameter, or BGK (both 1/tau)."""
    omega_plus = 1.0 / tau
    if collision == "bgk":
        return omega_plus, omega_plus
    tau_minus = 0.5 + magic / (tau - 0.5)
    return omega_plus, 1.0 / tau_minus


def turbulence_length(scene: Scene) -> float:
    """The length a of the turbulence targets: turbulence.length, else the sphere radius, else 6."""
    if scene.turbulence is not None and scene.turbulence.length is not None:
        return scene.turbulence.length
    return scene.spheres.radius if scene.spheres is not None else 6.0


def initial_rms(scene: Scene) -> float:
    """u' of a random initial field: initial.rms, else the turbulence target."""
    return scene.initial.rms if scene.initial.rms is not None else scene.turbulence.rms_velocity


def viscosity_of(scene: Scene) -> tuple[float, str]:
    """The kinematic viscosity and the key it came from."""
    t = scene.turbulence
    if t is not None and t.reynolds_rms is not None:
        return t.rms_velocity * turbulence_length(scene) / t.reynolds_rms, "turbulence.reynolds_rms"
    if scene.fluid.tau is not None:
        return (scene.fluid.tau - 0.5) / 3.0, "fluid.tau"
    if scene.fluid.viscosity is not None:
        return scene.fluid.viscosity, "fluid.viscosity"
    if scene.flow is not None:
        return scene.flow.velocity * scene.flow.length / scene.flow.reynolds, "flow.reynolds"
    return 0.5 / 3.0, "default tau = 1"


def derive(scene: Scene) -> Derived:
    """Derive the lattice parameters of a scene; raise SceneError when they are past a hard limit."""
    src = scene.source
    warnings: list[str] = []
    nu, nu_key = viscosity_of(scene)
    tau = 3.0 * nu + 0.5
    if tau > 20.0:
        raise SceneError(src, nu_key, nu, f"must give tau <= 20 (it gives tau = {tau:.4g}); lower the viscosity")
    collision = scene.fluid.collision
    if scene.initial.kind == "random" and scene.turbulence is None and tau - 0.5 < RANDOM_FIELD_TAU_MARGIN:
        raise SceneError(src, nu_key, nu, f"gives tau = {tau:.5f}, closer to 1/2 than {RANDOM_FIELD_TAU_MARGIN} "
                         "with a random (turbulent) initial field: the lattice cannot dissipate its small scales "
                         "stably; raise tau or lower the field's rms")
    omega_plus, omega_minus = relaxation_rates(tau, collision, scene.fluid.magic)
    if collision == "bgk" and tau < BGK_FRAGILE_TAU:
        warnings.append(f"tau = {tau:.5g} with BGK: BGK turns fragile below {BGK_FRAGILE_TAU} where gradients are "
                        "steep; use fluid.collision = 'trt'")
    if collision == "bgk" and scene.domain.walls != "none":
        warnings.append("BGK puts a bounce-back wall at a tau-dependent distance from half-way (exact only at "
                        "tau = 0.5 + sqrt(3/16)); TRT with magic = 3/16 keeps it half-way")

    axes = wall_axes(scene.domain.walls)
    faces = [list(pair) for pair in face_velocities(scene)]
    numbers: dict[str, float] = {"tau": tau, "viscosity": nu}
    if collision == "trt":
        numbers["tau_minus"] = 1.0 / omega_minus
    shear_rate = None
    if scene.shear is not None:
        shear = scene.shear
        shear_rate = shear.rate if shear.rate is not None else shear.reynolds * nu / shear.length ** 2
        height = scene.domain.shape[axes[0]]
        wall_speed = 0.5 * shear_rate * height
        flow = AXES.index(shear.flow_axis)
        check_speed(src, "shear.rate" if shear.rate is not None else "shear.reynolds",
                    shear.rate if shear.rate is not None else shear.reynolds, wall_speed)
        faces[axes[0]] = [tuple(-wall_speed if i == flow else 0.0 for i in range(3)),
                          tuple(wall_speed if i == flow else 0.0 for i in range(3))]
        numbers["shear_rate"] = shear_rate
        numbers["shear_reynolds"] = shear_rate * shear.length ** 2 / nu
        numbers["wall_speed"] = wall_speed

    face_speeds = [math.hypot(*v) for pair in faces for v in pair]
    speeds = [*face_speeds, math.hypot(*scene.initial.velocity)]
    if scene.initial.kind in ("taylor_green", "shear_wave"):
        speeds.append(scene.initial.amplitude)
    if scene.initial.kind == "random":
        speeds.append(5.0 * initial_rms(scene))
    body = scene.fluid.body_force
    if scene.spheres is not None and any(scene.spheres.gravity):  # fibres take gravity from [spheres] as well
        body = tuple(b + c for b, c in zip(body, counter_force(scene), strict=True))
    g = math.hypot(*body)
    if g > 0.0:
        if axes:
            normal = [f"{AXES[k]}: {body[k]:g}" for k in axes if body[k] != 0.0]
            if normal:
                closed = " (a closed box: the pressure gradient balances it, no mean flow)" if len(axes) == 3 else ""
                warnings.append(f"fluid.body_force has a component normal to the walls ({', '.join(normal)}): it "
                                f"builds a hydrostatic density gradient{closed}")
            # the Poiseuille centre-line speed between the closest walls bounds a duct's peak too
            height = min(scene.domain.shape[k] for k in axes)
            peak = g * height ** 2 / (8.0 * nu)
            check_speed(src, "fluid.body_force", list(body), peak)
            speeds.append(peak)
            numbers["poiseuille_peak_speed"] = peak
        else:
            final = g * scene.run.steps
            speeds.append(final)
            if final > MACH_WARN_SPEED:
                warnings.append(f"fluid.body_force accelerates a fully periodic fluid without bound: after "
                                f"{scene.run.steps} steps |u| = {final:.3g} (Mach {math.sqrt(3) * final:.2f})")
    expected = max(speeds)
    numbers["mach"] = math.sqrt(3.0) * expected
    if expected > MACH_WARN_SPEED:
        warnings.append(f"the largest expected speed {expected:.3g} (Mach {math.sqrt(3) * expected:.2f}) is above "
                        f"{MACH_WARN_SPEED}: compressibility errors of a few percent")
    if scene.flow is not None:
        numbers["reynolds"] = scene.flow.reynolds
    wall_reynolds = [math.hypot(*faces[k][side]) * scene.domain.shape[k] / nu for k in axes for side in (0, 1)]
    if wall_reynolds and max(wall_reynolds) > 0.0:
        numbers["wall_reynolds"] = max(wall_reynolds)

    # before the particles: the contacts size their repulsion by the largest expected speed, turbulence included
    # (whatever the initial field: a random start and a spin-up's checkpoint must give the same contact parameters)
    turbulence = derive_turbulence(scene, nu, tau, numbers, warnings, speeds) if scene.turbulence else None
    expected = max(speeds)
    numbers["mach"] = math.sqrt(3.0) * expected

    centres: tuple = ()
    fibre_parameters: tuple = ()
    if scene.spheres is not None or scene.fibres:
        centres = derive_spheres(scene, nu, numbers, warnings, speeds)
        expected = max(speeds)
        numbers["mach"] = math.sqrt(3.0) * expected
    if scene.fibres:
        if len({(f.baumgarte, f.projection) for f in scene.fibres}) > 1:
            raise SceneError(scene.source, "fibres.baumgarte", [f.baumgarte for f in scene.fibres],
                             "must agree across the [[fibres]] tables, with fibres.projection")
        fibre_parameters = tuple(derive_fibres(scene, spec, i, nu, shear_rate, numbers, warnings)
                                 for i, spec in enumerate(scene.fibres))
        substeps = max(p.substeps for p in fibre_parameters)
        fibre_parameters = tuple(replace(p, substeps=substeps) for p in fibre_parameters)
        numbers["substeps"] = substeps
    contacts = None
    if scene.contacts is not None:
        contacts = derive_contacts(scene, nu, expected, numbers, warnings, shear_rate)
        numbers["substeps"] = max(int(numbers.get("substeps", 1)), contacts.substeps)
        if contacts.adaptive:  # the fibres keep their own count for the steps without an engaged pair
            numbers["quiet_substeps"] = max([1] + [p.substeps for p in fibre_parameters])
            numbers["contact_engage_gap"] = contacts.engage_gap
        else:  # the fibres and the contacts share the particle sub-steps: the larger count serves both
            fibre_parameters = tuple(replace(p, substeps=numbers["substeps"]) for p in fibre_parameters)

    _warn_storage(scene.fluid.storage, expected, warnings)
    fluid = FluidParameters(tau=tau, viscosity=nu, omega_plus=omega_plus, omega_minus=omega_minus,
                            collision=collision, magic=(1.0 / omega_plus - 0.5) * (1.0 / omega_minus - 0.5),
                            body_force=tuple(float(b) for b in body), wall_axes=axes,
                            wall_velocities=tuple((tuple(map(float, lo)), tuple(map(float, hi))) for lo, hi in faces),
                            shear_rate=shear_rate,
                            expected_max_speed=expected, turbulence=turbulence, storage=scene.fluid.storage)
    return Derived(fluid=fluid, numbers=numbers, warnings=tuple(warnings), sphere_centres=centres,
                   fibres=fibre_parameters, contacts=contacts)


#: The largest expected speed below which a 16-bit storage's velocity signal falls into its fixed steps: fp16c's
#: below 2^-16 (the velocity part of a diagonal population is about u/12), fp16s's binary16 subnormals far lower. A
#: 64^2 Taylor-Green vortex's viscosity, fp16c: +0.04 % at u0 = 1e-5, -0.3 % at 1e-6, -30 % at 1e-7; fp16s within
#: 0.013 % down to 1e-7 (docs/VALIDATION.md).
LOW_SPEED_FOR_STORAGE = {"fp16c": 1e-4, "fp16s": 1e-7}


def _warn_storage(storage: str, expected_speed: float, warnings: list[str]) -> None:
    """Warn where a 16-bit storage is used below the speeds it resolves (a scene whose speed the set-up does not say,
    0: one driven by its particles, is not judged)."""
    low = LOW_SPEED_FOR_STORAGE.get(storage)
    if low is not None and 0.0 < expected_speed < low:
        warnings.append(f"fluid.storage = '{storage}' with a largest expected speed of {expected_speed:.3g}, below "
                        f"{low:g}: the populations' velocity part falls into the format's fixed steps and the flow "
                        "loses precision (docs/VALIDATION.md, the precision axis); use fp32"
                        + (" or fp16s" if storage == "fp16c" else ""))


def derive_turbulence(scene: Scene, nu: float, tau: float, numbers: dict, warnings: list[str],
                      speeds: list[float]) -> TurbulenceParameters:
    """Forcing coefficient, targets and time scales of a turbulence scene, with their checks (METHOD.md §6.3)."""
    src, t = scene.source, scene.turbulence
    a = turbulence_length(scene)
    u = t.rms_velocity
    if t.radius_over_eta is not None:
        eta = a / t.radius_over_eta
        eps = nu ** 3 / eta ** 4
    else:
        eps = t.dissipation
        eta = (nu ** 3 / eps) ** 0.25
    k0 = 1.5 * u * u
    coefficient = eps / (2.0 * k0)  # stationary: the injected 2 A k0 balances eps
    integral = u ** 3 / eps
    turnover = integral / u
    n = min(scene.domain.shape)
    if tau - 0.5 < 0.005:
        raise SceneError(src, "turbulence.reynolds_rms" if t.reynolds_rms else "fluid.tau", t.reynolds_rms or tau,
                         f"gives tau = {tau:.5f}, closer to 1/2 than 0.005, where the lattice cannot dissipate the "
                         "small scales stably; lower reynolds_rms or raise rms_velocity")
    if scene.fluid.collision == "bgk" and tau < BGK_FRAGILE_TAU:
        warnings.append(f"turbulence at tau = {tau:.4f} with BGK: expect instability at the small scales; use TRT")
    if math.pi * eta < 1.0:
        warnings.append(f"k_max eta = {math.pi * eta:.2f} < 1: the Kolmogorov scale is under-resolved; eps measured "
                        "on the lattice will fall short of the target")
    if integral > 0.35 * n:
        warnings.append(f"the integral scale l = u'^3/eps = {integral:.1f} is {integral / n:.2f} of the box: linear "
                        "forcing settles near l = 0.2 L, so k or eps will miss its target")
    speeds.append(5.0 * u)  # component peaks of about 5 u' (METHOD.md §6.3)
    rate = 1.0 / (t.controller_time * turnover) if t.hold in ("energy", "both") else 0.0
    if t.hold == "dissipation" and t.scheme == "rm":
        warnings.append("turbulence.scheme = 'rm' with hold = 'dissipation' holds nothing: k and eps drift with the "
                        "box's own balance (use cb)")
    numbers.update({"turbulence_rms_velocity": u, "turbulence_dissipation": eps, "forcing_coefficient": coefficient,
                    "integral_scale": integral, "integral_scale_over_box": integral / n,
                    "eddy_turnover_time": turnover, "kolmogorov_length": eta, "kolmogorov_time": math.sqrt(nu / eps),
                    "radius_over_eta": a / eta, "reynolds_rms": u * a / nu,
                    "reynolds_lambda": u * math.sqrt(15.0 * nu * u * u / eps) / nu,
                    "resolution_kmax_eta": math.pi * eta})
    return TurbulenceParameters(scheme=t.scheme, hold=t.hold, rms_velocity=u, target_energy=k0, dissipation=eps,
                                forcing_coefficient=coefficient, integral_scale=integral, eddy_turnover_time=turnover,
                                kolmogorov_length=eta, length=a, control_rate=rate,
                                statistics_every=t.statistics_every or scene.run.diagnostics_every,
                                projection_interval=int(round(t.projection_every * turnover)),
                                update_every=t.update_every)


def derive_fibres(scene: Scene, spec, index: int, nu: float, shear_rate: float | None, numbers: dict,
                  warnings: list[str]):
    """Bending stiffness from gamma or gamma*, the sub-step count, psi_max, and the checks on fibre length, for the
    fibre table `spec` (number `index` of the scene's tables)."""
    from .scene import Spheres

    src = scene.source
    name = "fibres" if len(scene.fibres) == 1 else f"fibres[{index}]"
    if scene.spheres is not None and (scene.spheres.translation != "free" or scene.spheres.rotation != "free"):
        key = "spheres.translation" if scene.spheres.translation != "free" else "spheres.rotation"
        raise SceneError(src, key, getattr(scene.spheres, key.split(".")[1]), "must be 'free' in a scene with fibres "
                         "(fibre spheres, and free spheres beside them, move with their loads)")
    radius = (scene.spheres or Spheres()).radius
    density = (scene.spheres or Spheres()).density_ratio
    rod = spec.rod_ratio * radius
    u_ref = spec.reference_velocity or (shear_rate * radius if shear_rate else None)
    if u_ref is None and scene.turbulence is not None:
        u_ref = scene.turbulence.rms_velocity  # the paper's gamma* uses u_rms
    scale = 12.0 * math.pi * nu * radius ** 2 * u_ref if u_ref else None
    if spec.bending_stiffness is not None and spec.stiffness_star is not None:
        raise SceneError(src, f"{name}.stiffness_star", spec.stiffness_star,
                         "give only one of fibres.bending_stiffness and fibres.stiffness_star")
    if spec.stiffness_star is not None and scale is None:
        raise SceneError(src, f"{name}.stiffness_star", spec.stiffness_star,
                         "needs fibres.reference_velocity (or a [shear] to take shear rate * a from)")
    gamma = spec.bending_stiffness if spec.bending_stiffness is not None else (
        spec.stiffness_star * scale if spec.stiffness_star is not None else 0.0)
    if spec.joints != "bending":
        if gamma:
            warnings.append(f"fibres.joints = {spec.joints!r} ignores the bending stiffness")
        gamma = 0.0
    elif spec.bending_stiffness is None and spec.stiffness_star is None:
        raise SceneError(src, f"{name}.joints", spec.joints, "needs fibres.bending_stiffness or fibres.stiffness_star")
    inertia = 0.4 * density * 4.0 / 3.0 * math.pi * radius ** 5
    if (scene.spheres or Spheres()).internal_fluid == "rigid":
        inertia *= 1.0 - 1.0 / density  # the effective inertia the update divides by (METHOD.md §2.6 (a))
    # highest bending mode of a chain, omega_max ~ 2 sqrt(gamma / I) (METHOD.md §8); resolve it with >= 25
    # sub-steps per radian so the symplectic update is stable and accurate
    omega_max = 2.0 * math.sqrt(gamma / inertia)
    if spec.substeps and omega_max / spec.substeps > 2.0:
        raise SceneError(src, f"{name}.substeps", spec.substeps, f"must be >= {math.ceil(omega_max / 2.0)}: the "
                         f"bending mode omega = {omega_max:.3g} per step is unstable at fewer sub-steps")
    joints = spec.joints
    if omega_max > BENDING_COUPLING_LIMIT and spec.spheres > 1:
        key_name = f"{name}.stiffness_star" if spec.stiffness_star is not None else f"{name}.bending_stiffness"
        key_value = spec.stiffness_star if spec.stiffness_star is not None else spec.bending_stiffness
        limit = (0.5 * BENDING_COUPLING_LIMIT) ** 2 * inertia
        if spec.bend_angle > 0.0:
            raise SceneError(src, key_name, key_value, f"gives gamma = {gamma:.4g}, whose bending mode (omega = "
                             f"{omega_max:.3g} rad per lattice step) is faster than the immersed-boundary coupling "
                             f"follows ({BENDING_COUPLING_LIMIT} rad per step, gamma <= {limit:.4g}): released from "
                             f"fibres.bend_angle = {spec.bend_angle:g} it would diverge; lower gamma, or start "
                             "straight (it is then welded) or use fibres.joints = 'stiff'")
        warnings.append(f"{name}: gamma = {gamma:.4g} is past the coupling limit gamma <= {limit:.4g} (bending mode "
                        f"{omega_max:.3g} > {BENDING_COUPLING_LIMIT} rad per lattice step): its joints are welded "
                        "(fibres.joints = 'stiff', the gamma -> infinity limit; the bend the spring would allow under "
                        f"a torque T is T / gamma < T / {limit:.3g} radians)")
        joints, gamma = "stiff", 0.0
        omega_max_spring, omega_max = omega_max, 0.0
    else:
        omega_max_spring = omega_max
        if omega_max > BENDING_COUPLING_WARN and spec.spheres > 1:
            warnings.append(f"{name}: the bending mode (omega = {omega_max:.3g} rad per lattice step) is close to the "
                            f"coupling limit {BENDING_COUPLING_LIMIT}: the hydrodynamic load lags the bending; expect "
                            "errors of order omega^2 in its damping")
    substeps = spec.substeps or max(1, math.ceil(omega_max / 0.04))
    if substeps > 256:
        warnings.append(f"gamma = {gamma:.4g} needs {substeps} particle sub-steps per lattice step; for a fibre this "
                        "stiff use fibres.joints = 'stiff'")
    span = 2.0 * rod * (spec.spheres - 1) + 2.0 * radius
    periodic = [(axis, n) for axis, n in zip(AXES, scene.domain.shape, strict=True) if axis not in scene.domain.walls
                and n > 1]  # no images across walls
    alone = sum(f.count for f in scene.fibres) == 1  # in a suspension the others are nearer than the images
    if periodic and alone:
        axis, n = min(periodic, key=lambda item: item[1])
        if span > 0.5 * n:
            warnings.append(f"a fibre spans {span:.1f} lattice spacings, more than half the periodic box along {axis} "
                            f"({n} nodes): it feels its periodic images, as one fibre of a row of fibres {n} apart "
                            f"would (METHOD.md §8); enlarge domain.shape along {axis} for an isolated fibre")
    psi_max = 2.0 * math.acos(min(radius / rod, 1.0))
    tag = "" if len(scene.fibres) == 1 else f"[{index}]"
    numbers.update({f"fibre_count{tag}": spec.count, f"spheres_per_fibre{tag}": spec.spheres,
                    f"rod_ratio{tag}": spec.rod_ratio, f"bending_stiffness{tag}": gamma,
                    f"psi_max_degrees{tag}": math.degrees(psi_max)})
    star = gamma / scale if scale else None
    if star is not None:
        numbers[f"stiffness_star{tag}"] = star
    return FibreParameters(bending_stiffness=gamma, stiffness_star=star, reference_velocity=u_ref, rod_length=rod,
                           psi_max=psi_max, substeps=substeps, joints=joints, bending_rate=omega_max_spring)


def counter_force(scene: Scene) -> tuple[float, float, float]:
    """Uniform force density on the fluid that balances the spheres' net weight along periodic directions.

    In a periodic box nothing else holds the suspension up: without it fluid and spheres accelerate together
    without bound. With it the mixture's momentum stays zero and a sphere settles at its terminal velocity
    relative to the fluid (a hydrostatic pressure gradient, as a wall-bounded container would build).
    """
    from .layout import all_sphere_centres
    from .scene import Spheres

    spec = scene.spheres or Spheres()
    count = len(all_sphere_centres(scene)[0])  # fibre spheres feel gravity too
    weight = (spec.density_ratio - 1.0) * 4.0 / 3.0 * math.pi * spec.radius ** 3 * count
    volume = float(np.prod(scene.domain.shape))
    walls = wall_axes(scene.domain.walls)
    return tuple(0.0 if i in walls else -weight * spec.gravity[i] / volume for i in range(3))


def derive_spheres(scene: Scene, nu: float, numbers: dict, warnings: list[str], speeds: list[float]) -> tuple:
    """Sphere layout (fibre spheres first), its checks, and the sphere numbers (radius, particle Reynolds numbers)."""
    from .layout import all_sphere_centres, check_sphere_layout
    from .markers import marker_count, marker_retraction
    from .scene import Spheres

    spec, src = scene.spheres or Spheres(), scene.source
    centres, chains = all_sphere_centres(scene)
    bonded, first = set(), 0
    for chain, _ in chains:
        bonded |= {(first + m, first + m + 1) for m in range(len(chain) - 1)}
        first += len(chain)
    warnings.extend(check_sphere_layout(scene, centres, bonded))
    if spec.internal_fluid == "rigid" and spec.density_ratio <= 1.0:
        raise SceneError(src, "spheres.density_ratio", spec.density_ratio, "must be > 1 with internal_fluid = "
                         "'rigid' (the effective mass (rho_s - rho_f) V vanishes); use internal_fluid = 'integrate'")
    if spec.internal_fluid == "rigid" and spec.density_ratio < 1.2:
        warnings.append(f"density ratio {spec.density_ratio} with the rigid-body approximation: unstable below about "
                        "1.2 (METHOD.md §8); use spheres.internal_fluid = 'integrate'")
    if spec.internal_fluid == "integrate" and spec.density_ratio < 0.3:
        warnings.append(f"density ratio {spec.density_ratio}: direct internal-fluid integration is reported stable "
                        "down to about 0.3 only")
    retraction = marker_retraction(spec, 0.5 + 3.0 * nu)
    if spec.radius - retraction <= 1.0:
        key, value = ("spheres.retraction", spec.retraction) if spec.retraction is not None else ("spheres.radius",
                                                                                                  spec.radius)
        raise SceneError(src, key, value, f"must leave a marker radius R_L = a - r_d above 1 (r_d = {retraction:.3g})")
    spin = math.hypot(*spec.angular_velocity) * spec.radius
    speed = math.hypot(*spec.velocity) + spin
    check_speed(src, "spheres.velocity" if spin == 0.0 else "spheres.angular_velocity",
                list(spec.velocity if spin == 0.0 else spec.angular_velocity), speed)
    speeds.append(speed)
    numbers["sphere_count"] = len(centres)
    numbers["sphere_radius"] = spec.radius
    numbers["markers_per_sphere"] = marker_count(spec)
    numbers["retraction"] = retraction
    numbers["density_ratio"] = spec.density_ratio
    if speed > 0.0:
        numbers["particle_reynolds"] = 2.0 * spec.radius * speed / nu
    return tuple(tuple(float(v) for v in c) for c in centres)
