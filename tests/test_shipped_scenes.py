"""Every shipped scene stays stable at three times its shipped run, at a size the CPU runs in seconds.

One case per scenarios/*.toml (the quickstart has its own, tests/test_scenes_and_cli.py): the scene reduced (a
smaller box, spheres of a = 3, fewer fibre spheres), keeping the dimensionless numbers the scene gives (shear and
turbulence Reynolds numbers, density ratio, rod ratio, stiffness gamma*), run through `warpfibre run` for three times
the shipped run measured in the scene's own time unit (strain for the shear scenes, large-eddy times T_L for the
turbulence, viscous times a^2 / nu for the spinning sphere, steps for the small fluid scenes). The run must pass every
health check (exit code 0, status finished), and one physical number per scene must hold that a blow-up which stays
finite would break.
"""

import json
import math
from dataclasses import dataclass

import numpy as np
import pytest

from conftest import ROOT
from warpfibre.apps.cli import main
from warpfibre.setup.derive import derive
from warpfibre.setup.scene import MACH_LIMIT_SPEED, load_scene

SHIPPED = sorted(p for p in (ROOT / "scenarios").glob("*.toml") if p.stem != "quickstart")
#: What every reduced run writes less of than the shipped scene: no pictures, the mid-planes only, no checkpoints on
#: the way (output only; the physics is the scene's).
QUIET_OUTPUT = ["output.render=false", "output.snapshot_fields=slices", "output.checkpoint_every=0"]


@dataclass
class Case:
    """A scene's reduced run: the overrides, the steps (three times the shipped run in the scene's time unit) and
    the physical check of what it wrote (check(folder, summary, scene, derived))."""

    overrides: list[str]
    steps: int
    check: object
    joint_solve: str = "auto"


def rows(folder, name):
    return np.genfromtxt(folder / name, delimiter=",", names=True)


def centre(shape):
    return [n / 2 - 0.5 for n in shape]


def shipped(path):
    scene = load_scene(path)
    return scene, derive(scene)


# --- fluid scenes at their shipped size ----------------------------------------------------------------------------

def poiseuille(path):
    """Shipped size (4 x 4 x 24), 3 x 12000 steps (8 viscous times H^2 / nu): the profile is the parabola
    g s (H - s) / (2 nu) and the speed never overshoots its peak g H^2 / (8 nu)."""
    scene, _ = shipped(path)

    def check(folder, summary, small, d):
        peak = d.numbers["poiseuille_peak_speed"]
        assert summary["profile_error"] < 1e-3
        assert np.max(rows(folder, "timeseries.csv")["max_speed"]) < 1.01 * peak

    return Case([], 3 * scene.run.steps, check)


def shear_startup(path):
    """3 x 4000 steps across the shipped 32 nodes between the walls; the box shrinks to 4 x 4 along the walls (the
    start-up flow is uniform along x and y, so the reduction changes nothing): the profile follows the exact start-up
    solution and no fluid moves faster than the walls."""
    scene, _ = shipped(path)
    nz = scene.domain.shape[2]

    def check(folder, summary, small, d):
        assert summary["profile_error"] < 1e-3
        assert np.max(rows(folder, "timeseries.csv")["max_speed"]) <= d.numbers["wall_speed"] * (1 + 1e-4)

    return Case([f"domain.shape=[4,4,{nz}]"], 3 * scene.run.steps, check)


def taylor_green(path):
    """Shipped size (64 x 64), 3 x 2000 steps: the kinetic energy decays as exp(-4 nu k^2 t) all the way (to 5e-4
    of its start) and never grows."""
    scene, _ = shipped(path)

    def check(folder, summary, small, d):
        series = rows(folder, "timeseries.csv")
        k = 2 * np.pi * small.initial.wavenumber / small.domain.shape[0]
        exact = np.exp(-4 * d.fluid.viscosity * k * k * series["step"])
        energy = series["kinetic_energy"] / series["kinetic_energy"][0]
        assert np.all(np.diff(energy) < 0)
        assert np.allclose(energy, exact, rtol=0.02, atol=0)

    return Case([], 3 * scene.run.steps, check)


# --- spheres -------------------------------------------------------------------------------------------------------

def spinning_sphere(path):
    """a = 3 in 32^3 (the shipped box / a), the same rotation Reynolds number Omega a^2 / nu (so Omega four times the
    shipped one at the same tau), for three times the shipped run in viscous times a^2 / nu: 1875 steps. The torque
    stays that of a sphere of radius a (8 pi mu a_h^3 Omega)."""
    scene, d = shipped(path)
    a_shipped, a = scene.spheres.radius, 3.0
    shape = [int(n * a / a_shipped) for n in scene.domain.shape]
    omega = [w * (a_shipped / a) ** 2 for w in scene.spheres.angular_velocity]
    steps = math.ceil(3 * scene.run.steps * (a_shipped / a) ** -2)
    assert steps == 1875

    def check(folder, summary, small, d):
        spheres = rows(folder, "spheres.csv")
        torque = spheres["torque_z"]
        a_h = (abs(torque[-1]) / (8 * np.pi * d.fluid.viscosity * omega[2])) ** (1 / 3)
        assert 0.97 < a_h / a < 1.06
        assert abs(torque[-1] / torque[-2] - 1) < 0.01  # steady
        assert np.max(rows(folder, "timeseries.csv")["max_speed"]) < np.linalg.norm(omega) * a

    return Case([f"domain.shape={shape}", f"spheres.radius={a}", f"spheres.positions=[{centre(shape)}]",
                 f"spheres.angular_velocity={omega}"], steps, check)


def sphere_in_shear(path):
    """a = 3 in 16 x 16 x 24 (the walls 4 a from its centre), shear Reynolds number rate a^2 / nu = 0.05 and density
    ratio 3 as shipped, tau 1.5 (a shear rate of 1.85e-3 per step) for three times the shipped strain 4.63: 7500
    steps. The torque-free sphere spins at half the shear rate (0.97 of it in this box)."""
    scene, d = shipped(path)
    shape = [16, 16, 24]
    overrides = [f"domain.shape={shape}", "spheres.radius=3.0", "shear.length=3.0", "fluid.tau=1.5",
                 f"spheres.positions=[{centre(shape)}]"]
    steps = math.ceil(3 * d.fluid.shear_rate * scene.run.steps / derive(load_scene(path, overrides)).fluid.shear_rate)
    assert 7400 < steps < 7600

    def check(folder, summary, small, d):
        spin = rows(folder, "spheres.csv")["angular_velocity_y"][-1] / (0.5 * d.fluid.shear_rate)
        assert 0.92 < spin < 1.0
        assert np.max(rows(folder, "timeseries.csv")["max_speed"]) <= d.numbers["wall_speed"]

    return Case(overrides, steps, check)


def doublet_in_shear(path):
    """The welded doublet of a = 3 (j/a = 1.2, density ratio 3) in 28 x 16 x 24, shear Reynolds number 0.05 as
    shipped, tau 2.5 (a shear rate of 3.7e-3 per step, the quickstart test's) for three times the shipped strain 9.26:
    7500 steps, one and a half turns. It stays on the mid-plane and turns at Omega_y = (rate/2)(1 + C cos 2 theta)
    with about Arp & Mason's C = 0.654 (0.70 in this box: the walls and images raise it)."""
    scene, d = shipped(path)
    shape = [28, 16, 24]
    overrides = [f"domain.shape={shape}", "spheres.radius=3.0", "shear.length=3.0", "fluid.tau=2.5",
                 f"fibres.positions=[{centre(shape)}]", "run.diagnostics_every=100"]
    steps = math.ceil(3 * d.fluid.shear_rate * scene.run.steps / derive(load_scene(path, overrides)).fluid.shear_rate)
    assert 7400 < steps < 7600

    def check(folder, summary, small, d):
        from warpfibre.apps.validate_spheres import fit_doublet_coefficient

        spheres = rows(folder, "spheres.csv")
        first, second = spheres[spheres["sphere"] == 0], spheres[spheres["sphere"] == 1]
        axis = np.stack([second[f"position_{c}"] - first[f"position_{c}"] for c in "xyz"], axis=1)
        mid = 0.5 * (first["position_z"] + second["position_z"])
        assert np.max(np.abs(mid - centre(shape)[2])) < 0.1
        theta = np.unwrap(np.arctan2(axis[:, 0], axis[:, 2]))
        assert abs(theta[-1] - theta[0]) > 2 * np.pi  # it turned (more than a full turn)
        omega = 0.5 * (first["angular_velocity_y"] + second["angular_velocity_y"])
        c = fit_doublet_coefficient(theta[5:], omega[5:], d.fluid.shear_rate)
        assert 0.6 < c < 0.8

    return Case(overrides, steps, check, joint_solve="device")


def sphere_settling_in_a_box(path):
    """a = 3 in 16 x 16 x 24 released 16 above the bottom (a third of the shipped height; the side walls closer, 2.7 a
    from the axis), gravity 16 times the shipped (an unbounded Stokes speed 4 times), for three times the shipped run
    in fall times (height / speed: 8 times shorter here): 5625 steps. It lands on the bottom wall and rests there,
    never reaching it, and stays on the box's axis."""
    scene, _ = shipped(path)
    shape = [16, 16, 24]
    start = [*centre(shape)[:2], 16.0]
    gravity = [16 * g for g in scene.spheres.gravity]
    steps = 3 * scene.run.steps // 8

    def check(folder, summary, small, d):
        spheres = rows(folder, "spheres.csv")
        gap = spheres["position_z"] + 0.5 - small.spheres.radius
        speed = np.abs(spheres["velocity_z"])
        assert 0.0 < gap[-1] < 0.5 and np.all(gap > 0.0)
        assert speed[-1] < 0.05 * speed.max()
        assert np.max(np.abs(spheres["position_x"] - spheres["position_x"][0])) < 0.05

    return Case([f"domain.shape={shape}", "spheres.radius=3.0", f"spheres.positions=[{start}]",
                 f"spheres.gravity={gravity}", "run.diagnostics_every=125"], steps, check)


# --- turbulence ----------------------------------------------------------------------------------------------------

#: Linear forcing settles to an integral scale l near L / 4 in the small boxes below (measured in 20^3: 0.22 - 0.25 L),
#: so the large-eddy time of the reduced box is T_L = L / (4 u').
BOX_INTEGRAL_SCALE = 0.25


def turbulence_steps(path, shape):
    """Three times the shipped run's large-eddy times T_L (its eddy_turnover_time) in the T_L of the reduced box."""
    scene, d = shipped(path)
    turnovers = scene.run.steps / d.fluid.turbulence.eddy_turnover_time
    box_turnover = BOX_INTEGRAL_SCALE * min(shape) / scene.turbulence.rms_velocity
    return math.ceil(3 * turnovers * box_turnover), 3 * turnovers


def check_turbulence(folder, small, d, turnovers):
    """The box stays turbulent at the target u' (hold = energy), covered the T_L it was meant to, and no node came
    near the Mach limit (5 u' = 0.1 is the scene's expected peak)."""
    stats = rows(folder, "turbulence.csv")
    late = stats[len(stats) // 2 :]
    target = small.turbulence.rms_velocity
    assert abs(np.mean(late["u_rms"]) / target - 1) < 0.2  # 0.90-0.94 of it: the controller still catches up
    assert np.mean(late["isotropy"]) < 2.0  # not a laminar large-scale flow
    assert stats["step"][-1] / np.mean(stats["eddy_turnover_time"]) > 0.95 * turnovers
    assert np.max(rows(folder, "timeseries.csv")["max_speed"]) < 0.6 * MACH_LIMIT_SPEED


def turbulence(path):
    """20^3 with the shipped fluid (u' = 0.02, tau = 0.5144 from a/eta = 8.1 and Re_rms = 25 at a = 6; the box sets
    its own l of about L/4, so T_L = 250 steps) for three times the shipped 30 T_L: 22700 steps from the random
    start."""
    shape = [20, 20, 20]
    steps, turnovers = turbulence_steps(path, shape)
    assert 22000 < steps < 23000

    def check(folder, summary, small, d):
        check_turbulence(folder, small, d, turnovers)

    return Case([f"domain.shape={shape}", "initial.wavenumber=2"], steps, check)


def fibre_turbulence(path):
    """A fibre of two spheres of a = 3 (rod ratio 1.2, density ratio 3, gamma* = 14.2, the contacts for v_max = u')
    in 20^3 with the shipped fluid (turbulence.length stays 6: a/eta = 8.1 at a = 3 would put tau at 0.5072, where the
    forced fluid alone diverges in this box), started from a random field in place of the spin-up's checkpoint, for
    three times the shipped 20 T_L: 15150 steps. The bend stays below psi_max (the contacts keep the spheres apart) and
    the turbulence as in the turbulence case."""
    shape = [20, 20, 20]
    steps, turnovers = turbulence_steps(path, shape)
    assert 15000 < steps < 15300

    def check(folder, summary, small, d):
        check_turbulence(folder, small, d, turnovers)
        fibres = rows(folder, "fibres.csv")
        assert np.max(fibres["psi_largest_deg"]) < fibres["psi_max_deg"][0]
        spheres = rows(folder, "spheres.csv")
        position = np.stack([spheres[f"position_{c}"] for c in "xyz"], axis=1).reshape(-1, 2, 3)
        box = np.array(shape, float)
        gap = np.linalg.norm((position[:, 1] - position[:, 0] + box / 2) % box - box / 2, axis=1) - 6.0
        assert np.min(gap) >= 0.0
        speed = np.linalg.norm(np.stack([spheres[f"velocity_{c}"] for c in "xyz"], axis=1), axis=1)
        assert np.max(speed) < 5 * small.turbulence.rms_velocity

    return Case([f"domain.shape={shape}", "spheres.radius=3.0", "fibres.spheres=2",
                 f"fibres.positions=[{centre(shape)}]", "fibres.directions=[[1.0, 0.0, 0.0]]",
                 "initial.kind=random", "initial.wavenumber=2"], steps, check, joint_solve="device")


def reduced_shear_suspension(path, more: list[str]) -> tuple[list[str], int]:
    """A shear suspension scene reduced to fibres of three spheres of a = 3 in 32 x 24 x 24 at tau 2.5 (its shear
    Reynolds number kept), plus `more`: the overrides and the steps of three times the shipped run in strain units."""
    scene, d = shipped(path)
    overrides = ["domain.shape=[32,24,24]", "spheres.radius=3.0", "fibres.spheres=3", "shear.length=3.0",
                 "fluid.tau=2.5", *more]
    rate = derive(load_scene(path, overrides)).fluid.shear_rate
    return overrides, math.ceil(3 * d.fluid.shear_rate * scene.run.steps / rate)


def suspension_shear(path):
    """Fibres of three welded spheres of a = 3 at the shipped phi = 0.1 in 32 x 24 x 24 (5 fibres), shear Reynolds
    number 0.1 as shipped, tau 2.5 (a shear rate of 7.4e-3 per step), for three times the shipped 10 strain units:
    4090 steps. No sphere overlaps another or a wall, eta_r exceeds 1, and over the second half the walls' eta_r - 1
    and the particle stress's share of it agree (the momentum balance of a suspension in shear)."""
    overrides, steps = reduced_shear_suspension(path, ["run.diagnostics_every=20"])
    assert 4000 < steps < 4200

    def check(folder, summary, small, d):
        assert sum(f.count for f in small.fibres) == 5
        series = rows(folder, "suspension.csv")
        late = series[len(series) // 2:]
        walls, particles = late["relative_viscosity"].mean() - 1, late["stresslet_viscosity"].mean()
        assert 0.1 < walls < 3.0
        assert abs(particles / walls - 1) < 0.05, (walls, particles)  # 0.441 and 0.420 measured
        assert np.nanmin(series["smallest_gap"]) >= 0.0
        trace = series["orientation_xx"] + series["orientation_yy"] + series["orientation_zz"]
        assert np.allclose(trace, 1.0)

    return Case(overrides, steps, check, joint_solve="device")


def suspension_turbulence(path):
    """Three fibres of two spheres of a = 3 (phi 0.085 as the shipped 0.083; rod ratio 1.2, density ratio 3,
    gamma* = 14.2, the contacts for v_max = u') in 20^3 with the shipped fluid, from a random field, for three times
    the shipped 20 T_L (as fibre_turbulence). The turbulence holds, no sphere overlaps another and no bend passes
    psi_max."""
    shape = [20, 20, 20]
    steps, turnovers = turbulence_steps(path, shape)

    def check(folder, summary, small, d):
        check_turbulence(folder, small, d, turnovers)
        assert np.max(rows(folder, "fibres.csv")["psi_largest_deg"]) < d.numbers["psi_max_degrees"]
        assert np.nanmin(rows(folder, "suspension.csv")["smallest_gap"]) >= 0.0

    return Case([f"domain.shape={shape}", "spheres.radius=3.0", "fibres.count=3", "fibres.spheres=2",
                 "initial.kind=random", "initial.wavenumber=2"], steps, check, joint_solve="device")


def flocculation(path):
    """suspension_shear's reduced box and fibres (5 welded fibres of three spheres of a = 3, tau 2.5, Re 0.1),
    cohesive with a pull-off force of one viscous force 6 pi mu a^2 rate, for three times the shipped 10 strain
    units: 4050 steps. No sphere overlaps another, and the fibres end in flocs: over the second half most of them are
    in clusters (all five in one by step 400, measured; the same run without cohesion: 0.43 of them, in flocs that
    part and form again). In this 24-high box the one floc spans the gap between the walls, and at 57 strain units
    (7720 steps) the plug they shear went unstable (a density excursion at a wall node)."""
    overrides, steps = reduced_shear_suspension(path, ["contacts.cohesion_force=1.0", "run.diagnostics_every=40"])
    assert 4000 < steps < 4200

    def check(folder, summary, small, d):
        assert sum(f.count for f in small.fibres) == 5
        clusters = rows(folder, "clusters.csv")
        late = clusters[len(clusters) // 2:]
        assert np.all(clusters["clusters"] <= 5) and np.all(clusters["largest"] <= 5)
        assert late["clustered_fraction"].mean() > CLUSTERED_FRACTION, late["clustered_fraction"].mean()
        assert summary["clusters"]["largest"]["mean"] >= 2
        assert np.nanmin(rows(folder, "suspension.csv")["smallest_gap"]) >= 0.0

    return Case(overrides, steps, check, joint_solve="device")


#: The flocculation case's fraction of fibres in flocs over the second half, which the same run without cohesion
#: stays below (docs/VALIDATION.md: 0.43 without).
CLUSTERED_FRACTION = 0.7


CASES = {f.__name__: f for f in (poiseuille, shear_startup, taylor_green, spinning_sphere, sphere_in_shear,
                                 doublet_in_shear, sphere_settling_in_a_box, turbulence, fibre_turbulence,
                                 suspension_shear, suspension_turbulence, flocculation)}


def test_every_shipped_scene_has_a_case():
    assert {p.stem for p in SHIPPED} == set(CASES)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_scene_stays_stable_for_three_times_its_run(path, tmp_path, device):
    case = CASES[path.stem](path)
    overrides = [*case.overrides, *QUIET_OUTPUT]
    small = load_scene(path, overrides, steps=case.steps)
    code = main(["run", str(path), "--device", device, "--joint-solve", case.joint_solve, "--out", str(tmp_path),
                 "--quiet", "--steps", str(case.steps), *sum((["--set", o] for o in overrides), [])])
    summary = json.loads((tmp_path / "run.json").read_text())["summary"]
    assert code == 0 and summary["status"] == "finished" and summary["steps"] == case.steps, summary.get("message")
    case.check(tmp_path, summary, small, derive(small))
