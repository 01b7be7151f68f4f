"""Scenes: TOML files read into frozen dataclasses and validated before anything runs.

A scene file has one table per section below ([domain], [fluid], ...). Every key is declared once,
with its type, default, allowed range and meaning, in the section dataclasses of this module; the
reader and the validator are generic over those declarations, so adding a key is one line.
A section that a scene leaves out keeps its defaults, and an optional feature (shear, ...) is off
unless its section is present: a scene carries only what it needs.

Any key can be overridden from the command line: ``--set fluid.tau=0.8 --set domain.shape=[32,32,32]``
(values are TOML; bare words are taken as strings).

All values are in lattice units (spacing 1, time step 1, rest density 1) unless a key says otherwise.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: Largest lattice speed accepted anywhere in a scene: Ma = sqrt(3) |u| = 0.3 (METHOD.md §1.4).
MACH_LIMIT_SPEED = 0.17
#: Speed above which compressibility errors (~Ma^2) exceed about 3 %: warned.
MACH_WARN_SPEED = 0.1


#: The values of domain.walls: no walls, or the wall axes in x, y, z order.
WALL_CHOICES = ("none", "x", "y", "z", "xy", "xz", "yz", "xyz")
#: The values of fluid.storage (warpfibre.kernels.storage.STORAGES, which the kernels compile for).
STORAGE_CHOICES = ("fp32", "fp16s", "fp16c")


def wall_axes(walls: str) -> tuple[int, ...]:
    """The axes (0, 1, 2) with walls normal to them, for a domain.walls value; () when fully periodic."""
    return () if walls == "none" else tuple("xyz".index(c) for c in walls)


def wall_mask(axes: tuple[int, ...]) -> int:
    """The wall mask the kernels compile for (bit k: walls normal to axis k; 0: fully periodic) of wall axes."""
    return sum(1 << axis for axis in axes)


def face_velocities(scene: Scene) -> tuple[tuple[tuple[float, ...], tuple[float, ...]], ...]:
    """The velocity of each wall face, [axis][0 lower, 1 upper] -> (3,), zero on periodic axes and faces not given.

    [shear] is not applied here (setup.derive turns its rate into the faces' velocities).
    """
    walls, axes = scene.walls, wall_axes(scene.domain.walls)
    out = []
    for axis, name in enumerate("xyz"):
        lower, upper = getattr(walls, f"{name}_lower"), getattr(walls, f"{name}_upper")
        if axes == (axis,):
            lower = tuple(a + b for a, b in zip(lower, walls.lower_velocity, strict=True))
            upper = tuple(a + b for a, b in zip(upper, walls.upper_velocity, strict=True))
        out.append((tuple(float(v) for v in lower), tuple(float(v) for v in upper)))
    return tuple(out)


class SceneError(ValueError):
    """Bad scene input: one message naming the file, the key, the value and what is allowed."""

    def __init__(self, source: str, key: str, value: Any, allowed: str, message: str | None = None):
        self.source, self.key, self.value, self.allowed = source, key, value, allowed
        super().__init__(message or f"{source}: {key} = {_show(value)} is refused: {allowed}")


def _show(value: Any) -> str:
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_show(v) for v in value) + "]"
    return str(value)


def key(default: Any, doc: str, *, gt: float | None = None, ge: float | None = None, lt: float | None = None,
        le: float | None = None, choices: tuple | None = None, length: int | None = None,
        item_length: int | None = None, variable: bool = False) -> Any:
    """Declare a scene key: its default, meaning (with units) and allowed values.

    length: a fixed-length list (a vector); item_length: a list of any length of such vectors; variable: a list of
    any length of numbers.
    """
    meta = {"doc": doc, "gt": gt, "ge": ge, "lt": lt, "le": le, "choices": choices, "length": length,
            "item_length": item_length, "variable": variable}
    return field(default=default, metadata=meta)


# ----------------------------------------------------------------------------------------------------------------
# Sections


@dataclass(frozen=True)
class SceneInfo:
    """[scene]: what the scene is."""

    name: str = key("scene", "short name, used for the output folder")
    description: str = key("", "what the scene studies")


@dataclass(frozen=True)
class Domain:
    """[domain]: the lattice."""

    shape: tuple[int, ...] = key((32, 32, 32), "nodes along x, y, z", ge=1, length=3)
    walls: str = key("none", "the axes with a pair of flat half-way walls at -1/2 and n-1/2 normal to them (z: a "
                     "channel, xz: a duct, xyz: a closed box), or none (fully periodic)", choices=WALL_CHOICES)


@dataclass(frozen=True)
class Fluid:
    """[fluid]: the lattice-Boltzmann fluid. Give tau or viscosity (or [flow].reynolds), not two of them."""

    tau: float | None = key(None, "relaxation time of the even moments, nu = (tau - 1/2)/3; 1.0 unless viscosity or "
                            "[flow] is given", gt=0.5, le=20.0)
    viscosity: float | None = key(None, "kinematic viscosity nu (lattice units)", gt=0.0, le=6.5)
    collision: str = key("trt", "collision operator: two-relaxation-time (trt) or single-relaxation-time (bgk)",
                         choices=("trt", "bgk"))
    magic: float = key(3.0 / 16.0, "TRT magic parameter Lambda; 3/16 puts bounce-back walls exactly half-way", gt=0.0,
                       le=10.0)
    body_force: tuple[float, ...] = key((0.0, 0.0, 0.0), "uniform force density on the fluid (lattice units)",
                                        length=3)
    storage: str = key("fp32", "how the populations are stored: fp32 (float32), fp16s (IEEE half of the deviations "
                       "from the weights, scaled) or fp16c (a 16-bit code with one more mantissa bit and less range); "
                       "arithmetic is float32 in all three (docs/VALIDATION.md has the error of each)",
                       choices=STORAGE_CHOICES)


@dataclass(frozen=True)
class Walls:
    """[walls]: the velocities of the wall faces (tangential only; a face not given is at rest).

    With one wall axis, lower_velocity and upper_velocity give its two faces; with any walls, <axis>_lower and
    <axis>_upper give the faces at -1/2 and n-1/2 normal to that axis (z_upper = [0.1, 0, 0]: a lid moving in x).
    """

    lower_velocity: tuple[float, ...] = key((0.0, 0.0, 0.0), "velocity of the wall at -1/2 when domain.walls names "
                                            "one axis", length=3)
    upper_velocity: tuple[float, ...] = key((0.0, 0.0, 0.0), "velocity of the wall at n-1/2 when domain.walls names "
                                            "one axis", length=3)
    x_lower: tuple[float, ...] = key((0.0, 0.0, 0.0), "velocity of the face at x = -1/2", length=3)
    x_upper: tuple[float, ...] = key((0.0, 0.0, 0.0), "velocity of the face at x = nx - 1/2", length=3)
    y_lower: tuple[float, ...] = key((0.0, 0.0, 0.0), "velocity of the face at y = -1/2", length=3)
    y_upper: tuple[float, ...] = key((0.0, 0.0, 0.0), "velocity of the face at y = ny - 1/2", length=3)
    z_lower: tuple[float, ...] = key((0.0, 0.0, 0.0), "velocity of the face at z = -1/2", length=3)
    z_upper: tuple[float, ...] = key((0.0, 0.0, 0.0), "velocity of the face at z = nz - 1/2", length=3)


@dataclass(frozen=True)
class Flow:
    """[flow]: a dimensionless target that fixes the viscosity, nu = velocity * length / reynolds."""

    reynolds: float = key(1.0, "Reynolds number velocity * length / nu", gt=0.0)
    velocity: float = key(0.01, "lattice velocity scale of the Reynolds number", gt=0.0)
    length: float = key(1.0, "lattice length scale of the Reynolds number", gt=0.0)


@dataclass(frozen=True)
class Shear:
    """[shear]: simple shear driven by the walls, moving at -/+ rate * H / 2 (H = nodes across the walls).

    Give rate (lattice units) or reynolds, the shear rate in units of the viscous time length^2/nu.
    """

    rate: float | None = key(None, "shear rate (1/time step)", gt=0.0)
    reynolds: float | None = key(None, "shear Reynolds number rate * length^2 / nu", gt=0.0)
    length: float = key(1.0, "length scale of the shear Reynolds number (lattice units)", gt=0.0)
    flow_axis: str = key("x", "direction of the wall motion; must be tangential to the walls", choices=("x", "y", "z"))


@dataclass(frozen=True)
class Turbulence:
    """[turbulence]: homogeneous isotropic turbulence by linear forcing in a fully periodic box (METHOD.md §6).

    Give the targets as radius_over_eta and reynolds_rms (the paper: 8.1 and 25 with a = 6): they fix the viscosity
    and the dissipation; or give dissipation with the viscosity from [fluid]. rms_velocity sets the lattice speed.
    Both targets together fix the integral scale l = u'^3 / eps, which the box chooses by itself (about 0.2 L with
    linear forcing), so both are met only where the box agrees; hold says how the misfit is shared.
    """

    scheme: str = key("cb", "cb (Carroll & Blanquart: f = A (k0 / k) (u - <u>), constant injected power) or rm "
                      "(Rosales & Meneveau: f = A (u - <u>))", choices=("cb", "rm"))
    rms_velocity: float = key(0.02, "target u', the rms of ONE velocity component (lattice units)", gt=0.0, le=0.1)
    radius_over_eta: float | None = key(None, "target a / eta_K (with reynolds_rms; sets nu and eps)", gt=0.0)
    reynolds_rms: float | None = key(None, "target Re_rms = u' a / nu (with radius_over_eta)", gt=0.0)
    length: float | None = key(None, "the length a of radius_over_eta and reynolds_rms (default: spheres.radius, "
                               "else 6)", gt=0.0)
    dissipation: float | None = key(None, "target eps (lattice units) instead of radius_over_eta and reynolds_rms; "
                                    "nu then comes from [fluid]", gt=0.0)
    hold: str = key("both", "what the slow controller holds: both (the least misfit of u' and a/eta_K, weighed by "
                    "their 5 % and 3 % tolerances), energy (k = 3/2 u'^2; eps follows) or dissipation (no "
                    "controller: cb injects eps exactly, u' follows)", choices=("both", "energy", "dissipation"))
    controller_time: float = key(3.0, "relaxation time of the energy controller's integral part, in large-eddy "
                                 "times T_L = l / u' of the targets", gt=0.0)
    projection_every: float = key(5.0, "large-eddy times T_L between projections of the sound waves out of the "
                                  "fluid (linear forcing amplifies them; host FFT, a few seconds at 128^3); 0: never",
                                  ge=0.0)
    statistics_every: int = key(0, "steps between turbulence statistics (device sums: k, u_rms per component, eps); "
                                "0: run.diagnostics_every", ge=0)
    update_every: int = key(8, "steps between the device-side forcing updates: the fused kernel sums k and the mean "
                            "on those steps only, and the coefficient, mean and controller are updated from them "
                            "(k changes over a large-eddy time, ~10^3 steps); 1: every step", ge=1, le=64)


@dataclass(frozen=True)
class Spheres:
    """[spheres]: rigid spheres coupled to the fluid through an immersed boundary (METHOD.md §2-3)."""

    radius: float = key(6.0, "sphere radius a (lattice units)", ge=3.0, le=64.0)
    density_ratio: float = key(3.0, "solid over fluid density rho_s/rho_f", gt=0.0, le=1000.0)
    positions: tuple[tuple[float, ...], ...] = key((), "sphere centres [[x, y, z], ...] in node coordinates; empty: "
                                                   "use arrangement and count", item_length=3)
    arrangement: str = key("positions", "positions (as listed), lattice (count spheres on a cubic lattice filling "
                           "the box) or random (count spheres without overlap, seeded by run.seed)",
                           choices=("positions", "lattice", "random"))
    count: int = key(0, "number of spheres for the lattice and random arrangements", ge=0, le=100000)
    volume_fraction: float | None = key(None, "solid volume fraction phi of the free spheres, instead of count (the "
                                        "count is derived, round(phi V / (4/3 pi a^3)), and printed)", gt=0.0,
                                        lt=0.5236)
    gap: float = key(2.0, "smallest surface gap between spheres placed at random (lattice spacings); below 2 their "
                     "immersed-boundary stencils overlap, so denser suspensions want [contacts]", ge=0.0, le=20.0)
    velocity: tuple[float, ...] = key((0.0, 0.0, 0.0), "initial (or prescribed) velocity of every sphere", length=3)
    angular_velocity: tuple[float, ...] = key((0.0, 0.0, 0.0), "initial (or prescribed) angular velocity",
                                              length=3)
    translation: str = key("free", "free (moves with the loads), fixed (held at rest) or prescribed (moves at "
                           "velocity)", choices=("free", "fixed", "prescribed"))
    rotation: str = key("free", "free, fixed or prescribed (spins at angular_velocity)",
                        choices=("free", "fixed", "prescribed"))
    gravity: tuple[float, ...] = key((0.0, 0.0, 0.0), "gravitational acceleration; spheres feel (rho_s - rho_f) V g",
                                     length=3)
    markers: int = key(0, "markers per sphere; 0: about one per lattice spacing, pi/3 (12 R_L^2 + 1)", ge=0)
    retraction: float | None = key(None, "inward retraction r_d of the marker shell, R_L = a - r_d; default: "
                                   "calibrated, 1/3 + (5 - 2 tau) / (6 a), which holds the drag radius within 0.1 % "
                                   "of a over tau = 0.6 .. 1.5 at a = 4 and 6", ge=0.0, le=1.0)
    delta: str = key("roma", "regularised delta kernel: roma (3-point) or peskin (4-point)", choices=("roma", "peskin"))
    iterations: int = key(2, "multi-direct forcing iterations per step", ge=1, le=10)
    internal_fluid: str = key("integrate", "integrate (the fluid momentum inside each sphere, stable down to density "
                              "ratio ~0.3) or rigid (rigid-body approximation, unstable below ~1.2)",
                              choices=("integrate", "rigid"))


@dataclass(frozen=True)
class Fibres:
    """[fibres] or [[fibres]] (several kinds): chains of spheres (properties from [spheres]) joined by ball joints.

    One [fibres] table describes count fibres of one kind; repeat it as [[fibres]] for fibres of different
    sphere counts, joints or stiffness in one scene (METHOD.md §4). --set fibres.key=value sets the key in every
    table.
    """

    count: int = key(1, "number of fibres", ge=1, le=100000)
    volume_fraction: float | None = key(None, "solid volume fraction phi of these fibres' spheres, instead of count "
                                        "(the count is derived, round(phi V / (spheres 4/3 pi a^3)), and printed); "
                                        "arrangement = 'random'", gt=0.0, lt=0.5236)
    spheres: int = key(6, "spheres per fibre", ge=1, le=1000)
    lengths: tuple[int, ...] = key((), "a mixture of lengths instead of spheres: spheres per fibre of each, e.g. "
                                   "[2, 4, 8] (1: free spheres as fibres of one); the table becomes one kind per "
                                   "length, the longest placed first", ge=1, le=1000, variable=True)
    length_weights: tuple[float, ...] = key((), "number fractions of the lengths (default: equal); the count, or "
                                            "the count volume_fraction derives, is shared out in them", ge=0.0,
                                            variable=True)
    rod_ratio: float = key(1.2, "rod length j / a, sphere centre to joint (the paper's j)", ge=1.0, le=10.0)
    joints: str = key("flexible", "flexible (no torque), bending (torque -gamma (j_m x j_m+1)/j^2) or stiff (welded)",
                      choices=("flexible", "bending", "stiff"))
    bending_stiffness: float | None = key(None, "gamma (lattice units); or give stiffness_star", ge=0.0)
    stiffness_star: float | None = key(None, "gamma* = gamma / (12 pi nu rho a^2 u_ref), with reference_velocity",
                                       ge=0.0)
    reference_velocity: float | None = key(None, "u_ref of stiffness_star (u_rms in turbulence; default: the shear "
                                           "rate times a)", gt=0.0)
    positions: tuple[tuple[float, ...], ...] = key((), "fibre centres [[x, y, z], ...]; empty with arrangement "
                                                   "random", item_length=3)
    directions: tuple[tuple[float, ...], ...] = key(((1.0, 0.0, 0.0),), "fibre axes (one entry: all fibres)",
                                                    item_length=3)
    bend_angle: float = key(0.0, "initial bend of every joint (degrees), in the plane of the axis and bend_axis",
                            ge=0.0, lt=180.0)
    bend_axis: tuple[float, ...] = key((0.0, 0.0, 1.0), "axis the joints are bent about", length=3)
    arrangement: str = key("positions", "positions (as listed) or random (centres and axes, without overlap, seeded by "
                           "run.seed)", choices=("positions", "random"))
    substeps: int = key(0, "particle sub-steps per lattice step; 0: chosen from the bending stiffness", ge=0, le=4096)
    baumgarte: float = key(0.2, "drift-control factor beta of the velocity constraint", ge=0.0, le=1.0)
    projection: bool = key(True, "project positions back onto the joints after every particle sub-step "
                           "(post-stabilisation)")


@dataclass(frozen=True)
class Contacts:
    """[contacts]: lubrication and soft-sphere repulsion between all sphere pairs (METHOD.md §5); off without it."""

    lubrication: bool = key(True, "radial lubrication correction (Nguyen & Ladd) below the cut-off gap")
    repulsion: bool = key(True, "linear soft-sphere repulsion -k_r (h_r - h) below the repulsion range")
    cutoff: float = key(1.0, "lubrication cut-off gap h_c (lattice spacings): the lattice resolves the squeeze "
                        "flow above it", gt=0.0, le=10.0)
    saturation: float = key(2e-4, "lubrication saturation gap h_min / a (roughness)", gt=0.0, lt=1.0)
    repulsion_range: float = key(3e-3, "repulsion range h_r / a", gt=0.0, lt=1.0)
    restitution: float = key(1.0, "dry restitution coefficient e of a collision through the repulsion (a linear "
                             "spring-dashpot while h < h_r; 1: elastic, no dashpot), pairs and walls alike", gt=0.0,
                             le=1.0)
    max_approach_speed: float | None = key(None, "largest expected approach speed v_max (lattice units) that fixes "
                                           "k_r; default: the scene's largest expected speed, at least 0.01",
                                           gt=0.0, le=0.5)
    stiffness: float | None = key(None, "repulsion stiffness k_r (force per lattice spacing); default: "
                                  "m* (v_max / (h_r / 2))^2", gt=0.0)
    skin: float = key(1.0, "extra gap of the pair list, rebuilt every few steps (lattice spacings); must exceed "
                      "twice the largest sphere speed", gt=0.0, le=10.0)
    adaptive_substeps: bool = key(True, "run the repulsion's sub-steps only in lattice steps where some pair can "
                                  "come within the repulsion range; the other steps take the fibres' own count")
    friction: float = key(0.0, "Coulomb friction coefficient mu_f of the tangential contact force (a linear "
                          "spring-dashpot slipping at mu_f times the repulsion's push, Cundall-Strack) between spheres "
                          "within the repulsion range; 0: frictionless", ge=0.0, le=10.0)
    tangential_stiffness: float = key(2.0 / 7.0, "k_t / k_r of the friction's tangential spring; 2/7 (the default) "
                                      "gives it the normal spring's period for solid spheres", gt=0.0, le=1.0)
    cohesion: str = key("none", "a short-range attraction between spheres (stickiness; joined neighbours of a fibre "
                        "excluded): none; constant (the force cohesion_force at every gap below cohesion_range); or "
                        "van_der_waals (A a* / 6 (1/h^2 - 1/h_a^2), saturating at h_r, A set by its pull-off force "
                        "cohesion_force)", choices=("none", "constant", "van_der_waals"))
    cohesion_force: float | None = key(None, "the pull-off force F_p of the cohesion: the largest net attraction of a "
                                       "pair, in cohesion_units", gt=0.0)
    cohesion_units: str = key("lattice", "units of cohesion_force: lattice (mass times lattice spacing per step^2), or "
                              "stokes (times the viscous force 6 pi mu a^2 rate of a shear scene)",
                              choices=("lattice", "stokes"))
    cohesion_range: float = key(0.5, "surface gap h_a below which the cohesion acts (lattice spacings); above the "
                                "repulsion range, at most contacts.skin", gt=0.0, le=10.0)


@dataclass(frozen=True)
class Initial:
    """[initial]: the starting velocity field (density 1)."""

    kind: str = key("rest", "rest, uniform (velocity), taylor_green (2-D vortex in x-y), shear_wave (u_x = A sin ky), "
                    "couette (the steady linear profile between the walls), random (a divergence-free field with "
                    "the spectrum k^4 exp(-2 (k / k_p)^2), rms amplitude, seeded by run.seed) or checkpoint (the "
                    "fluid of another run's checkpoint.h5, e.g. a turbulence spin-up)",
                    choices=("rest", "uniform", "taylor_green", "shear_wave", "couette", "random", "checkpoint"))
    velocity: tuple[float, ...] = key((0.0, 0.0, 0.0), "the uniform velocity", length=3)
    amplitude: float = key(0.01, "peak velocity of taylor_green / shear_wave", ge=0.0)
    wavenumber: int = key(1, "periods of taylor_green / shear_wave across the box; the spectral peak k_p of random",
                          ge=1)
    rms: float | None = key(None, "rms of one component of the random field (default: turbulence.rms_velocity)",
                            gt=0.0)
    file: str = key("", "checkpoint.h5 (or the run folder holding it) whose fluid starts this run (kind = checkpoint)")


@dataclass(frozen=True)
class Run:
    """[run]: how long and how often to look."""

    steps: int = key(1000, "time steps to run", ge=0)
    diagnostics_every: int = key(100, "steps between diagnostics (mass, momentum, energy, max speed) and health checks",
                                 ge=1)
    seed: int = key(0, "random seed for anything random in the scene", ge=0)


@dataclass(frozen=True)
class Output:
    """[output]: what a run writes besides run.json and the time series."""

    snapshot_every: int = key(0, "steps between snapshots (HDF5 + XDMF under snapshots/); 0: the final state only",
                              ge=0)
    snapshot_fields: str = key("full", "full (every node), slices (the three mid-planes) or subsample",
                               choices=("full", "slices", "subsample"))
    subsample: int = key(2, "keep every k-th node with snapshot_fields = subsample", ge=1)
    render: bool = key(True, "render the final snapshot (PyVista, off-screen) where rendering works")
    checkpoint_every: int = key(5000, "steps between checkpoints (checkpoint.h5, for --resume); 0: only at the end",
                                ge=0)


@dataclass(frozen=True)
class Scene:
    """A whole scene. Optional sections are None when the scene leaves them out (the feature is off)."""

    scene: SceneInfo = SceneInfo()
    domain: Domain = Domain()
    fluid: Fluid = Fluid()
    walls: Walls = Walls()
    flow: Flow | None = None
    shear: Shear | None = None
    turbulence: Turbulence | None = None
    spheres: Spheres | None = None
    fibres: tuple[Fibres, ...] = ()
    contacts: Contacts | None = None
    initial: Initial = Initial()
    run: Run = Run()
    output: Output = Output()
    source: str = "<defaults>"

    @property
    def node_count(self) -> int:
        nx, ny, nz = self.domain.shape
        return nx * ny * nz

    def to_dict(self) -> dict:
        """The resolved scene as plain data (sections that are off are left out)."""
        out = {}
        def listed(v):
            return [listed(x) for x in v] if isinstance(v, tuple) else v

        def plain(section):
            return {k: listed(v) for k, v in dataclasses.asdict(section).items() if v is not None}

        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if dataclasses.is_dataclass(value):
                out[f.name] = plain(value)
            elif isinstance(value, tuple) and value and dataclasses.is_dataclass(value[0]):
                out[f.name] = [plain(v) for v in value]
        return out


def _section_type(annotation: Any) -> type | None:
    if typing.get_origin(annotation) is tuple:  # a repeatable section, [[name]]
        return _section_type(typing.get_args(annotation)[0])
    return next((a for a in typing.get_args(annotation) or (annotation,) if dataclasses.is_dataclass(a)), None)


#: Sections that may be repeated as arrays of tables ([[name]]).
REPEATABLE = {"fibres"}


_SCENE_HINTS = typing.get_type_hints(Scene)
#: Section name -> its dataclass, in file order.
SECTIONS: dict[str, type] = {f.name: _section_type(_SCENE_HINTS[f.name]) for f in dataclasses.fields(Scene)
                             if _section_type(_SCENE_HINTS[f.name]) is not None}


# ----------------------------------------------------------------------------------------------------------------
# Reading and validation


def _allowed_text(annotation: Any, meta: dict) -> str:
    """What a key accepts, as the second half of an error message."""
    base = _base_type(annotation)
    noun = {int: "an integer", float: "a number", str: "a string", bool: "true or false"}[base]
    if meta.get("length"):
        noun = f"a list of {meta['length']} {'integers' if base is int else 'numbers'}"
    if meta.get("item_length"):
        noun = f"a list of [{', '.join('x y z'.split()[:meta['item_length']])}] lists of numbers"
    if meta.get("variable"):
        noun = f"a list of {'integers' if base is int else 'numbers'}"
    if meta.get("choices"):
        noun = "one of " + ", ".join(repr(c) for c in meta["choices"])
    bounds = " and ".join(f"{op} {meta[k]}" for k, op in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<="))
                          if meta.get(k) is not None)
    if bounds:
        noun += (", each " if meta.get("length") else " ") + bounds
    return f"must be {noun}" + (f" ({meta['doc']})" if meta.get("doc") else "")


def _base_type(annotation: Any) -> type:
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        return _base_type(args[0])
    if typing.get_origin(annotation) is tuple:
        return _base_type(args[0])
    return annotation


def _coerce_scalar(value: Any, base: type) -> Any:
    """Return value as base, or raise TypeError. Integers pass as floats; booleans never pass as numbers."""
    if isinstance(value, bool) and base is not bool:
        raise TypeError
    if base is float and isinstance(value, (int, float)):
        if not math.isfinite(value):
            raise TypeError
        return float(value)
    if base is int and isinstance(value, int):
        return value
    if base in (str, bool) and isinstance(value, base):
        return value
    raise TypeError


def _check_bounds(value: float, meta: dict) -> bool:
    tests = {"gt": lambda lim: value > lim, "ge": lambda lim: value >= lim, "lt": lambda lim: value < lim,
             "le": lambda lim: value <= lim}
    return all(test(meta[name]) for name, test in tests.items() if meta[name] is not None)


#: Keys scenes once gave that are not physics: how a run executes is warpfibre.core.execution.Execution, given on
#: the command line or in Python, never in a scene file. A scene that still gives one is refused, saying where it went.
RETIRED_KEYS = {
    ("fibres", "solver"): "where the joint solve runs is an execution choice, not a scene key: give --joint-solve "
                          "device|host on the command line (Execution(joint_solve=...) in Python) and remove the key",
    ("fibres", "kernel"): "the device particle step has one kernel now (kernels.particle_block): remove the key",
    ("fibres", "project_after"): "the joint projection runs after every particle sub-step (fibres.projection turns it "
                                 "off): remove the key",
    ("contacts", "quiet_forces"): "the contact forces are computed in every particle sub-step: remove the key",
}


def _read_section(cls: type, table: Any, section: str, source: str):
    if not isinstance(table, dict):
        raise SceneError(source, section, table, f"a table [{section}]")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    values = {}
    for name, raw in table.items():
        where = f"{section}.{name}"
        retired = RETIRED_KEYS.get((section.split("[")[0], name))
        if retired:
            raise SceneError(source, where, raw, retired)
        if name not in fields:
            raise SceneError(source, where, raw, f"unknown key; [{section}] takes {', '.join(fields)}")
        meta, annotation = fields[name].metadata, hints[name]
        base = _base_type(annotation)
        try:
            if meta.get("item_length"):
                if not isinstance(raw, list) or not all(isinstance(v, list) and len(v) == meta["item_length"]
                                                        for v in raw):
                    raise TypeError
                value = tuple(tuple(_coerce_scalar(c, base) for c in v) for v in raw)
            elif meta.get("length") or meta.get("variable"):
                if not isinstance(raw, list) or len(raw) != (meta["length"] or len(raw)):
                    raise TypeError
                value = tuple(_coerce_scalar(v, base) for v in raw)
            else:
                value = _coerce_scalar(raw, base)
        except TypeError:
            raise SceneError(source, where, raw, _allowed_text(annotation, meta)) from None
        scalars = tuple(c for v in value for c in v) if meta.get("item_length") else (
            value if isinstance(value, tuple) else (value,))
        if base in (int, float) and not all(_check_bounds(v, meta) for v in scalars):
            raise SceneError(source, where, raw, _allowed_text(annotation, meta))
        if meta.get("choices") and value not in meta["choices"]:
            raise SceneError(source, where, raw, _allowed_text(annotation, meta))
        values[name] = value
    return cls(**values)


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``section.key=value`` into its path and TOML value (bare words become strings)."""
    path, sep, raw = text.partition("=")
    if not sep or not path.strip():
        raise SceneError("--set", text, text, "", message=f"--set {text!r} is refused: must have the form "
                         "section.key=value, e.g. --set fluid.tau=0.8")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return path.strip().split("."), value


def apply_overrides(data: dict, overrides: list[str] | tuple[str, ...], label: str = "--set") -> dict:
    """Return a copy of raw scene data with ``section.key=value`` overrides applied (label: the option that gave
    them, for messages)."""
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    for text in overrides:
        path, value = parse_override(text)
        if len(path) != 2:
            raise SceneError(label, ".".join(path), value, "a key of the form section.key, e.g. fluid.tau")
        section, name = path
        if section not in SECTIONS:
            raise SceneError(label, section, value, f"unknown section; sections are {', '.join(SECTIONS)}")
        data.setdefault(section, {})
        if section in REPEATABLE and isinstance(data[section], list):
            data[section] = [{**table, name: value} for table in data[section]]
            continue
        if not isinstance(data[section], dict):
            raise SceneError(label, section, data[section], f"a table [{section}]")
        data[section][name] = value
    return data


def remove_keys(data: dict, keys: list[str] | tuple[str, ...], source: str = "--unset") -> dict:
    """Return a copy of raw scene data without the given ``section.key`` keys (``--unset``: so that a key can take
    the place of one the file gives, e.g. fluid.viscosity for fluid.tau) or ``section`` tables. A key the data does
    not give is refused."""
    data = {k: (dict(v) if isinstance(v, dict) else list(v) if isinstance(v, list) else v) for k, v in data.items()}
    for text in keys:
        path = text.strip().split(".")
        section = path[0]
        if len(path) > 2 or section not in data or (len(path) == 2 and not _gives(data[section], path[1])):
            given = sorted({f"{name}.{k}" for name, table in data.items()
                            for t in (table if isinstance(table, list) else [table]) if isinstance(t, dict)
                            for k in t})
            raise SceneError(source, text, text, "", message=f"--unset {text!r} is refused: must be a key or "
                             f"section the scene gives ({', '.join(given) or 'none'})")
        if len(path) == 1:
            del data[section]
        elif isinstance(data[section], list):
            data[section] = [{k: v for k, v in table.items() if k != path[1]} for table in data[section]]
        else:
            data[section] = {k: v for k, v in data[section].items() if k != path[1]}
    return data


def _gives(table, name: str) -> bool:
    """Whether a raw section (a table, or the list of a repeatable one) gives the key."""
    tables = table if isinstance(table, list) else [table]
    return any(isinstance(t, dict) and name in t for t in tables)


def scene_from_dict(data: dict, source: str = "<dict>") -> Scene:
    """Validate raw scene data (as read from TOML) into a Scene; raise SceneError on the first problem. (Files the
    scene names, initial.file, are checked where a run starts: warpfibre.io.checkpoint.check_start_file.)"""
    sections = {}
    for name, table in data.items():
        if name not in SECTIONS:
            raise SceneError(source, name, table, f"unknown section; sections are {', '.join(SECTIONS)}")
        if name in REPEATABLE:
            tables = table if isinstance(table, list) else [table]
            if not tables:
                raise SceneError(source, name, table, f"at least one [[{name}]] table")
            sections[name] = tuple(_read_section(SECTIONS[name], t, name if len(tables) == 1 else f"{name}[{i}]",
                                                 source) for i, t in enumerate(tables))
        else:
            sections[name] = _read_section(SECTIONS[name], table, name, source)
    scene = _counts_from_volume_fractions(_length_mixtures(Scene(**sections, source=source)))
    _check_consistency(scene)
    return scene


def shares(total: int, weights) -> list[int]:
    """total split in proportion to weights, rounded so that the parts add up to total (largest remainders first)."""
    exact = [total * w / sum(weights) for w in weights]
    parts = [math.floor(e) for e in exact]
    by_remainder = sorted(range(len(parts)), key=lambda k: parts[k] - exact[k])
    for k in by_remainder[: total - sum(parts)]:
        parts[k] += 1
    return parts


def _length_mixtures(scene: Scene) -> Scene:
    """The scene with every fibres table that gives lengths split into one table per length, longest first (placed
    first: long fibres find room more easily in an empty box). The count (given, or derived here from
    volume_fraction with the mean spheres per fibre of the mixture) is shared out by length_weights."""
    if not any(spec.lengths or spec.length_weights for spec in scene.fibres):
        return scene
    src = scene.source
    tables = []
    for index, spec in enumerate(scene.fibres):
        name = "fibres" if len(scene.fibres) == 1 else f"fibres[{index}]"
        if not spec.lengths:
            if spec.length_weights:
                raise SceneError(src, f"{name}.length_weights", list(spec.length_weights), f"needs {name}.lengths")
            tables.append(spec)
            continue
        for n in spec.lengths:
            _refuse_too_long(scene, f"{name}.lengths", list(spec.lengths), n, spec.rod_ratio)
        if len(set(spec.lengths)) != len(spec.lengths):
            raise SceneError(src, f"{name}.lengths", list(spec.lengths), "must not repeat a length")
        weights = spec.length_weights or (1.0,) * len(spec.lengths)
        if len(weights) != len(spec.lengths) or sum(weights) <= 0:
            raise SceneError(src, f"{name}.length_weights", list(spec.length_weights), f"must give one weight per "
                             f"length ({len(spec.lengths)}), not all zero")
        if spec.spheres != Fibres.spheres:
            raise SceneError(src, f"{name}.spheres", spec.spheres, f"give {name}.spheres or {name}.lengths, not both")
        if spec.arrangement != "random":
            raise SceneError(src, f"{name}.lengths", list(spec.lengths), "needs arrangement = 'random' (a mixture "
                             "is placed at random)")
        count = spec.count
        if spec.volume_fraction is not None:
            mean = sum(w * n for w, n in zip(weights, spec.lengths, strict=True)) / sum(weights)
            count = _count_from_fraction(scene, name, spec.volume_fraction, mean, spec.count, Fibres.count)
        parts = sorted(zip(spec.lengths, shares(count, weights), strict=True), reverse=True)
        kinds = [dataclasses.replace(spec, spheres=n, count=c, lengths=(), length_weights=(), volume_fraction=None)
                 for n, c in parts if c > 0]
        if not kinds:
            raise SceneError(src, f"{name}.volume_fraction" if spec.volume_fraction else f"{name}.count",
                             spec.volume_fraction or count, "must give at least one fibre in the box")
        tables += kinds
    return dataclasses.replace(scene, fibres=tuple(tables))


def _count_from_fraction(scene: Scene, name: str, phi: float, per: float, given: int, default: int) -> int:
    """The count of table `name` (spheres, or fibres of `per` spheres on average) that fills volume fraction phi of
    the box, round(phi V / (per 4/3 pi a^3)); refused below one, or beside a given count (not the table's default)
    that differs."""
    volume = float(math.prod(scene.domain.shape))
    radius = scene.spheres.radius if scene.spheres is not None else Spheres().radius
    each = 4.0 / 3.0 * math.pi * radius ** 3
    count = int(round(phi * volume / (per * each)))
    if count < 1:
        raise SceneError(scene.source, f"{name}.volume_fraction", phi, f"must give at least one "
                         f"{'fibre' if per > 1 else 'sphere'} in the box ({volume:.0f} nodes; one takes "
                         f"{per * each / volume:.3g})")
    if given not in (default, count):
        raise SceneError(scene.source, f"{name}.count", given, f"give {name}.count or {name}.volume_fraction, not "
                         f"both (volume_fraction = {phi:g} makes {count})")
    return count


def _counts_from_volume_fractions(scene: Scene) -> Scene:
    """The scene with spheres.count and each fibres table's count derived from its volume_fraction where one is
    given: round(phi V / (n 4/3 pi a^3)), V the box volume, n the spheres per fibre (1 for [spheres]). A count given
    beside it must be that count (a resumed scene gives both), or the table's default."""
    src = scene.source
    derived = functools.partial(_count_from_fraction, scene)
    spheres = scene.spheres
    if spheres is not None and spheres.volume_fraction is not None:
        if spheres.arrangement == "positions" or spheres.positions:
            raise SceneError(src, "spheres.volume_fraction", spheres.volume_fraction, "needs arrangement = 'random' "
                             "or 'lattice' (and no spheres.positions)")
        spheres = dataclasses.replace(spheres, count=derived("spheres", spheres.volume_fraction, 1, spheres.count, 0))
    fibres = []
    for index, spec in enumerate(scene.fibres):
        name = "fibres" if len(scene.fibres) == 1 else f"fibres[{index}]"
        if spec.volume_fraction is not None:
            if spec.arrangement != "random":
                raise SceneError(src, f"{name}.volume_fraction", spec.volume_fraction, "needs arrangement = 'random'")
            spec = dataclasses.replace(spec, count=derived(name, spec.volume_fraction, spec.spheres, spec.count, 1))
        fibres.append(spec)
    return dataclasses.replace(scene, spheres=spheres, fibres=tuple(fibres))


def _scenario_folder() -> Path | None:
    """The folder of the scenes shipped with the package: installed as warpfibre/scenarios, or beside the package in
    a source checkout (None if neither exists)."""
    package = Path(__file__).resolve().parents[1]  # warpfibre/ (this module is warpfibre/setup/scene.py)
    for folder in (package / "scenarios", package.parent / "scenarios"):
        if folder.is_dir():
            return folder
    return None


def _shipped_scenes() -> str:
    """The names of the shipped scenes, for messages."""
    folder = _scenario_folder()
    return ", ".join(sorted(p.stem for p in folder.glob("*.toml"))) if folder else "none found"


def scenario_path(name: str) -> Path:
    """A scene file shipped with the package (scenarios/NAME.toml)."""
    folder = _scenario_folder()
    if folder is None or not (folder / f"{name}.toml").is_file():
        raise FileNotFoundError(f"no scenarios/{name}.toml beside the package {Path(__file__).resolve().parents[1]}")
    return folder / f"{name}.toml"


def load_scene(path: str | Path, overrides: list[str] | tuple[str, ...] = (), steps: int | None = None,
               varied: list[str] | tuple[str, ...] = (), unset: list[str] | tuple[str, ...] = ()) -> Scene:
    """Read, override and validate a TOML scene file. A bare name with no such file (e.g. "quickstart") is a scene
    shipped with the package (scenario_path). steps: run.steps instead of the file's (the command line's --steps);
    varied: overrides of a sweep's point (section.key=value, applied after `overrides`, named --vary in messages);
    unset: keys or sections of the file to drop before the overrides (remove_keys)."""
    path = Path(path)
    if (not path.exists() or path.is_dir()) and path.parent == Path(".") and path.suffix in ("", ".toml"):
        # a bare name: NAME.toml here, else the shipped scene NAME
        local = Path(f"{path.stem}.toml")
        try:
            path = local if local.is_file() else scenario_path(path.stem)
        except FileNotFoundError:
            pass
    if not path.exists() or path.is_dir():  # anything else that open() reads will do (a pipe: <(...))
        what = "a folder" if path.is_dir() else "no such file"
        raise SceneError(str(path), "scene", str(path), f"must be a TOML scene file ({what}); the shipped scenes "
                         f"are {_shipped_scenes()}")
    try:
        with open(path, "rb") as handle:
            data = tomllib.load(handle)
    except OSError as error:
        raise SceneError(str(path), "scene", str(path), f"must be a readable TOML file ({error.strerror})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise SceneError(str(path), "scene", str(path), f"must be valid TOML ({error})") from None
    if not data:  # every section would take its defaults: a run of nothing in particular, refused rather than run
        raise SceneError(str(path), "scene", str(path), "must hold at least one section ([domain], [fluid], "
                         f"[spheres], ...; warpfibre info --keys lists them): the file holds none; the shipped "
                         f"scenes are {_shipped_scenes()}")
    source = str(path) + (" with --unset " + " ".join(unset) if unset else "")
    source += " with --set " + " ".join(overrides) if overrides else ""
    source += " with --vary " + " ".join(varied) if varied else ""
    data = remove_keys(data, unset) if unset else data
    data = apply_overrides(apply_overrides(data, overrides), varied, "--vary")
    if steps is not None:
        data = apply_overrides(data, [f"run.steps={steps}"], "--steps")
        source += f" (--steps {steps})"
    return scene_from_dict(data, source)


def _check_fibre_lengths(scene: Scene) -> None:
    """Refuse a fibre longer than the box's diagonal (too_long)."""
    for index, spec in enumerate(scene.fibres):
        name = "fibres" if len(scene.fibres) == 1 else f"fibres[{index}]"
        _refuse_too_long(scene, f"{name}.spheres", spec.spheres, spec.spheres, spec.rod_ratio)


def _refuse_too_long(scene: Scene, key: str, value, spheres: int, rod_ratio: float) -> None:
    """Refuse (naming key = value) a fibre of `spheres` spheres longer than the box's diagonal: 2 a + 2 j (n - 1),
    rods j = rod_ratio a. (Fibres that fit only along a diagonal are left to the placement, which says what it
    reached.)"""
    radius = scene.spheres.radius if scene.spheres is not None else Spheres().radius
    diagonal = math.sqrt(sum(n * n for n in scene.domain.shape))
    span = 2.0 * radius + 2.0 * rod_ratio * radius * (spheres - 1)
    if span > diagonal:
        raise SceneError(scene.source, key, value, f"makes a fibre of {spheres} spheres {span:.4g} lattice spacings "
                         f"long (2 a + 2 j (n - 1), a = {radius:g}, j/a = {rod_ratio:g}), longer than the box's "
                         f"diagonal {diagonal:.4g} ({list(scene.domain.shape)}); at most "
                         f"{int((diagonal - 2 * radius) / (2 * rod_ratio * radius)) + 1} spheres fit")


def _check_consistency(scene: Scene) -> None:
    """Rules between keys (range rules per key are in the declarations)."""
    src = scene.source
    name = scene.scene.name
    if not name.strip() or name != name.strip() or name in (".", "..") or any(c in name for c in "/\\\0"):
        raise SceneError(src, "scene.name", name, "a plain folder name (not empty, no '/' or '\\', not '.' or "
                         "'..'): the run's default output folder is runs/<scene.name>")
    given = _viscosity_keys(scene)
    if len(given) > 1:
        (other, other_value), (name, value) = given[:2]
        raise SceneError(src, name, value, f"give only one of {', '.join(n for n, _ in given)}: each fixes the "
                         f"viscosity, and {other} = {_show(other_value)} is given too")
    _check_walls(scene)
    _check_fibre_lengths(scene)
    if scene.shear is not None:
        shear, axes = scene.shear, wall_axes(scene.domain.walls)
        if not axes:
            raise SceneError(src, "domain.walls", "none", "'x', 'y' or 'z' with [shear]: a shear needs walls")
        if len(axes) > 1:
            raise SceneError(src, "domain.walls", scene.domain.walls, "one axis with [shear] (it moves the two walls "
                             "of one axis); for several wall axes give the face velocities in [walls]")
        if shear.flow_axis == scene.domain.walls:
            raise SceneError(src, "shear.flow_axis", shear.flow_axis,
                             f"a direction tangential to the walls (not {scene.domain.walls!r})")
        if (shear.rate is None) == (shear.reynolds is None):
            raise SceneError(src, "shear.rate", shear.rate, "give exactly one of shear.rate and shear.reynolds")
        if scene.walls != Walls():
            name, value = _wall_velocity_given(scene.walls)
            raise SceneError(src, name, value, "either [shear] or explicit [walls] velocities, not both")
    if scene.turbulence is not None:
        _check_turbulence(scene)
    initial = scene.initial
    if initial.kind == "checkpoint" and not initial.file:
        raise SceneError(src, "initial.file", initial.file, "a checkpoint.h5 path (or run folder) with kind = "
                         "'checkpoint'")
    if initial.kind == "couette" and len(wall_axes(scene.domain.walls)) != 1:
        raise SceneError(src, "initial.kind", "couette", f"one wall axis (the linear profile between two walls; "
                         f"domain.walls = {scene.domain.walls!r})")
    if initial.kind == "random" and initial.rms is None and scene.turbulence is None:
        raise SceneError(src, "initial.rms", None, "a positive rms velocity for kind = 'random' (or a [turbulence] "
                         "section to take it from)")
    speeds = {"initial.velocity": (list(initial.velocity), _norm(initial.velocity))}
    for f in dataclasses.fields(Walls):
        speeds[f"walls.{f.name}"] = (list(getattr(scene.walls, f.name)), _norm(getattr(scene.walls, f.name)))
    if initial.kind in ("taylor_green", "shear_wave"):
        speeds["initial.amplitude"] = (initial.amplitude, initial.amplitude)
    for name, (value, speed) in speeds.items():
        check_speed(src, name, value, speed)


def _check_turbulence(scene: Scene) -> None:
    """Linear forcing needs a fully periodic box and exactly one way of giving its targets."""
    src, t = scene.source, scene.turbulence
    if scene.domain.walls != "none":
        raise SceneError(src, "domain.walls", scene.domain.walls, "'none' with [turbulence] (homogeneous turbulence "
                         "needs a fully periodic box)")
    if scene.shear is not None:
        raise SceneError(src, "shear", "[shear]", "", message=f"{src}: [shear] and [turbulence] are refused "
                         "together: give one of them")
    pair = (t.radius_over_eta is not None, t.reynolds_rms is not None)
    if pair[0] != pair[1]:
        missing = "turbulence.reynolds_rms" if pair[0] else "turbulence.radius_over_eta"
        raise SceneError(src, missing, None, "give turbulence.radius_over_eta and turbulence.reynolds_rms together")
    if pair[0] and t.dissipation is not None:
        raise SceneError(src, "turbulence.dissipation", t.dissipation, "give either turbulence.dissipation or "
                         "radius_over_eta with reynolds_rms, not both")
    if not pair[0] and t.dissipation is None:
        raise SceneError(src, "turbulence.dissipation", None, "a target for [turbulence]: give radius_over_eta "
                         "with reynolds_rms, or dissipation")
    if pair[0]:
        given = _viscosity_keys(scene)
        if given:
            raise SceneError(src, given[0][0], given[0][1], "leave the viscosity to [turbulence]: radius_over_eta "
                             "and reynolds_rms fix it")
    # peak speeds reach about 5 u' per component (METHOD.md §6.3)
    check_speed(src, "turbulence.rms_velocity", t.rms_velocity, 5.0 * t.rms_velocity)


def _viscosity_keys(scene: Scene) -> list[tuple[str, Any]]:
    """The keys that fix the viscosity which the scene gives, with their values."""
    candidates = (("fluid.tau", scene.fluid.tau), ("fluid.viscosity", scene.fluid.viscosity),
                  ("flow.reynolds", scene.flow.reynolds if scene.flow is not None else None))
    return [(name, value) for name, value in candidates if value is not None]


def _wall_velocities_given(walls: Walls) -> list[tuple[str, list]]:
    """The wall velocities that differ from rest, as (key, value)."""
    return [(f"walls.{f.name}", list(getattr(walls, f.name))) for f in dataclasses.fields(Walls)
            if getattr(walls, f.name) != f.default]


def _wall_velocity_given(walls: Walls) -> tuple[str, list]:
    """The first wall velocity that differs from rest (key, value)."""
    given = _wall_velocities_given(walls)
    return given[0] if given else ("walls", "given")


def _check_walls(scene: Scene) -> None:
    """Walls need 2 nodes across them; face velocities only on wall axes, tangential, each face given once."""
    src, walls, axes = scene.source, scene.walls, wall_axes(scene.domain.walls)
    for axis in axes:
        if scene.domain.shape[axis] < 2:
            raise SceneError(src, "domain.shape", list(scene.domain.shape), f"at least 2 nodes across the walls "
                             f"normal to {'xyz'[axis]} (domain.walls = {scene.domain.walls!r})")
    for name, value in _wall_velocities_given(walls):
        face = name.removeprefix("walls.")
        if not axes:
            raise SceneError(src, name, value, "wall velocities only with walls (domain.walls = 'none'; give e.g. "
                             "domain.walls = 'z')")
        if face in ("lower_velocity", "upper_velocity"):
            if len(axes) > 1:
                raise SceneError(src, name, value, f"walls.{face} only with one wall axis; with domain.walls = "
                                 f"{scene.domain.walls!r} give each face as walls.<axis>_lower or _upper")
            axis = axes[0]
            twin = f"walls.{'xyz'[axis]}_{face.split('_')[0]}"
            if getattr(walls, twin.removeprefix("walls.")) != (0.0, 0.0, 0.0):
                raise SceneError(src, name, value, f"give this face once: {twin} is given too")
        else:
            axis = "xyz".index(face[0])
            if axis not in axes:
                raise SceneError(src, name, value, f"a face velocity only on a wall axis: domain.walls = "
                                 f"{scene.domain.walls!r} has no walls normal to {face[0]}")
        if value[axis] != 0.0:
            raise SceneError(src, name, value, f"a tangential velocity: its {'xyz'[axis]} component must be 0")


def check_speed(source: str, name: str, value: Any, speed: float) -> None:
    """Refuse a lattice speed past the Mach limit (METHOD.md §1.4)."""
    if speed > MACH_LIMIT_SPEED:
        raise SceneError(source, name, value, f"must give a lattice speed <= {MACH_LIMIT_SPEED} (|u| = {speed:.3g} is "
                         f"Mach {math.sqrt(3) * speed:.2f}, past the limit 0.3; lower the velocity)")


def _norm(v: tuple[float, ...]) -> float:
    return math.sqrt(sum(c * c for c in v))


def describe_keys() -> str:
    """Every section and key with its default and meaning (for ``warpfibre info --keys``)."""
    lines = []
    for section, cls in SECTIONS.items():
        lines.append(f"[{section}]  {cls.__doc__.splitlines()[0].split(':', 1)[-1].strip()}")
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            lines.append(f"  {f.name} = {_show(f.default) if f.default is not None else '(unset)'}    "
                         f"{_allowed_text(hints[f.name], f.metadata)}")
    return "\n".join(lines)
