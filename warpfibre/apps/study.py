"""`warpfibre study`: the paper's fibre-in-turbulence stiffness study from one command (Derksen 2010, "Fibres in
turbulence", Figures 3-6).

1. spin-up   forced turbulence alone (scenarios/fibre_turbulence.toml without its fibre) for `spinup` large-eddy
             times T_L; its checkpoint (OUT/spinup/) starts every case, so all cases see one turbulent field
2. sweep     one scene per case, batched on one device (warpfibre.sweep): gamma* = gamma / (12 pi nu rho a^2 u_rms)
             = 0, 1.78, 14.2, 56.8 and a welded (stiff) fibre, for `sample` T_L after the release (OUT/sweep/<case>/)
3. analysis  time averages from `release` T_L after the release on (the fibre forgets its straight start), with the
             uncertainty of batch means; the figures; OUT/study.json and OUT/study.csv

Units of the results (lattice units underneath):
    psi-bar     the fibre-averaged joint angle (degrees), psi_max from cos(psi_max / 2) = a / j
    F_j         <|F_jm|> over joints and time, also over the Stokes drag 6 pi mu a u_rms
    T_j         <|T_jm|>, also over 12 pi mu a^2 u_rms (the Stokes drag torque the paper scales gamma with)

`--quick` runs a reduced version on the CPU in minutes (its sizes and targets printed, see QUICK).
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..core.execution import Execution, as_execution

#: The cases: folder name, overrides, gamma* (inf: welded).
CASES = (
    ("gamma-0", ("fibres.joints=bending", "fibres.stiffness_star=0"), 0.0),
    ("gamma-1.78", ("fibres.joints=bending", "fibres.stiffness_star=1.78"), 1.78),
    ("gamma-14.2", ("fibres.joints=bending", "fibres.stiffness_star=14.2"), 14.2),
    ("gamma-56.8", ("fibres.joints=bending", "fibres.stiffness_star=56.8"), 56.8),
    ("stiff", ("fibres.joints=stiff",), math.inf),
)


@dataclass(frozen=True)
class StudySize:
    """The size of a study run: lattice and fibre, turbulence targets, and its durations in large-eddy times."""

    shape: int = 128
    radius: float = 6.0
    spheres: int = 6
    reynolds_rms: float = 25.0
    radius_over_eta: float = 8.1
    spinup: float = 10.0
    sample: float = 40.0
    release: float = 4.0
    #: the joint solve when the execution leaves it to the study ('auto'): the quick study takes the Warp kernel on
    #: the CPU too, ten times faster there than the NumPy reference (docs/PERFORMANCE.md)
    joint_solve: str = "auto"
    #: fluid.storage of every scene of the study (the precision axis of its table)
    storage: str = "fp32"

    def overrides(self) -> list[str]:
        c = (self.shape - 1) / 2.0
        n = self.shape
        return [f"domain.shape=[{n},{n},{n}]", f"fluid.storage={self.storage}", f"spheres.radius={self.radius}",
                f"turbulence.length={self.radius}", f"turbulence.reynolds_rms={self.reynolds_rms}",
                f"turbulence.radius_over_eta={self.radius_over_eta}", f"fibres.spheres={self.spheres}",
                f"fibres.positions=[[{c},{c},{c}]]", "output.render=false", "output.snapshot_fields=full"]


#: The paper's study (a single H100: target under 15 minutes for all five cases).
FULL = StudySize()
#: A reduced version for a CPU: 40^3, four spheres of a = 3, Re_rms = 12 and a/eta = 5 (l = u'^3/eps near 0.2 L, as
#: linear forcing settles), 6 T_L of spin-up and 14 T_L per case, the joint solve in the Warp kernel (on the CPU it
#: is ten times faster than the NumPy reference path, docs/PERFORMANCE.md).
QUICK = StudySize(shape=40, radius=3.0, spheres=4, reynolds_rms=12.0, radius_over_eta=5.0, spinup=6.0, sample=14.0,
                  release=3.0, joint_solve="device")


def study_scene(size: StudySize, extra: list[str] | tuple[str, ...] = ()):
    """The study's scene at this size (scenarios/fibre_turbulence.toml with the size's overrides)."""
    from ..setup.scene import load_scene, scenario_path

    return load_scene(scenario_path("fibre_turbulence"), size.overrides() + list(extra))


def spinup_scene(size: StudySize, steps: int):
    """The turbulence alone: the study scene without spheres, fibres and contacts, from a random field."""
    from ..setup.scene import scene_from_dict

    data = json.loads(json.dumps(study_scene(size, ["initial.kind=random"]).to_dict()))
    for section in ("spheres", "fibres", "contacts"):
        data.pop(section, None)
    data["scene"]["name"] = "study-spinup"
    data["initial"] = {"kind": "random", "wavenumber": 3}
    data["run"].update({"steps": steps, "diagnostics_every": 100})
    data["output"].update({"snapshot_fields": "slices", "checkpoint_every": 0})
    return scene_from_dict(data, "warpfibre study (spin-up)")


def run_study(size: StudySize, execution: Execution | str, out: Path, batch: int | None = None, resume: bool = False,
              say=print, run_plan=None) -> dict:
    """Spin-up, batched sweep and analysis (module docstring); returns the study's summary (also OUT/study.json).
    execution: warpfibre.execution.Execution or a device alias (its joint_solve 'auto' takes size.joint_solve).
    resume: keep the cases that finished before and continue stopped ones from their checkpoints (a finished spin-up
    of the same length is always kept). run_plan: where the cases' batches run (sweep.run_sweep's; apps.cluster on
    a Dask cluster); the spin-up runs here."""
    from ..setup.derive import derive
    from .runner import run_scene
    from .sweep import SweepPoint, finished, run_sweep

    execution = as_execution(execution)
    if execution.joint_solve == "auto":
        execution = replace(execution, joint_solve=size.joint_solve)
    device = execution.device
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    base = study_scene(size, ["initial.kind=random"])
    turnover = derive(base).fluid.turbulence.eddy_turnover_time
    spin = spinup_scene(size, int(round(size.spinup * turnover)))
    say(f"warpfibre study on {device}: {size.shape}^3, a = {size.radius:g}, {size.spheres} spheres per fibre, "
        f"a/eta = {size.radius_over_eta:g}, Re_rms = {size.reynolds_rms:g}; T_L = {turnover:.0f} steps; spin-up "
        f"{size.spinup:g} T_L, then {size.sample:g} T_L per case ({len(CASES)} cases, batched)")
    spin_dir = out / "spinup"
    if (spin_dir / "checkpoint.h5").exists() and finished(spin_dir, spin.run.steps):
        say(f"  spin-up: kept from {spin_dir}")
    else:
        resume = False  # a new spin-up: cases run from an earlier one must not be kept
        summary = run_scene(spin, derive(spin), execution, spin_dir, quiet=True)
        if summary["status"] != "finished":
            raise RuntimeError(f"the spin-up did not finish: {summary['message']}")
        say(f"  spin-up: {summary['steps']} steps in {summary['run_seconds']:.1f} s")
    spin_seconds = time.perf_counter() - t0
    steps = int(round(size.sample * turnover))
    points = []
    for name, overrides, _ in CASES:
        extra = list(overrides) + ["initial.kind=checkpoint", f"initial.file={spin_dir}", f"run.steps={steps}"]
        scene = study_scene(size, extra)
        points.append(SweepPoint(tuple(extra[:len(overrides)]), name, scene, derive(scene)))
    t1 = time.perf_counter()
    rows = run_sweep(points, execution, out / "sweep", resume=resume, batch=batch, say=lambda m: say("  " + m),
                     run_plan=run_plan)
    sweep_seconds = time.perf_counter() - t1
    results = analyse(out, points, turnover, size)
    results.update({"device": device, "size": size.__dict__, "eddy_turnover_time": turnover,
                    "spinup_seconds": spin_seconds, "sweep_seconds": sweep_seconds,
                    "wall_seconds": time.perf_counter() - t0, "sweep": rows})
    figures = plot_study(out, results, points, turnover)
    results["figures"] = figures
    from ..io.output import write_csv, write_json

    write_json(out / "study.json", results)
    write_csv(out / "study.csv", [{k: v for k, v in c.items() if not isinstance(v, list)} for c in results["cases"]])
    say_table(results, say)
    say(f"  wall time {results['wall_seconds']:.0f} s (spin-up {spin_seconds:.0f} s, sweep {sweep_seconds:.0f} s); "
        f"{out}/study.json, study.csv, " + ", ".join(Path(f).name for f in figures))
    return results


def read_fibre_series(folder: Path) -> dict[str, np.ndarray]:
    """fibres.csv of fibre 0 as arrays: step, psi_mean_deg, psi_largest_deg, joint_force_mean, joint_torque_mean."""
    with open(folder / "fibres.csv", newline="") as handle:
        rows = [r for r in csv.DictReader(handle) if int(r["fibre"]) == 0]
    keys = ("step", "psi_mean_deg", "psi_largest_deg", "psi_max_deg", "joint_force_mean", "joint_torque_mean")
    return {k: np.array([float(r[k]) for r in rows]) for k in keys}


def batch_mean(values: np.ndarray, batches: int = 5) -> tuple[float, float]:
    """Mean and its uncertainty from the spread of `batches` consecutive batch means."""
    if len(values) < batches:
        return float(np.mean(values)) if len(values) else math.nan, math.nan
    means = np.array([np.mean(c) for c in np.array_split(values, batches)])
    return float(np.mean(values)), float(np.std(means, ddof=1) / math.sqrt(batches))


def analyse(out: Path, points: list, turnover: float, size: StudySize) -> dict:
    """Time averages of every case after the release transient, in lattice and Stokes units."""
    cases = []
    for (name, _, gamma_star), point in zip(CASES, points, strict=True):
        folder = out / "sweep" / name
        derived = point.derived
        nu = derived.fluid.viscosity
        u_rms = derived.fluid.turbulence.rms_velocity
        a = point.scene.spheres.radius
        stokes_force = 6.0 * math.pi * nu * a * u_rms
        stokes_torque = 12.0 * math.pi * nu * a * a * u_rms
        series = read_fibre_series(folder)
        keep = series["step"] >= size.release * turnover
        psi, psi_err = batch_mean(series["psi_mean_deg"][keep])
        force, force_err = batch_mean(series["joint_force_mean"][keep])
        torque, torque_err = batch_mean(series["joint_torque_mean"][keep])
        psi_max = float(series["psi_max_deg"][0])
        reached = series["psi_largest_deg"][keep] >= 0.95 * psi_max
        cases.append({"case": name, "gamma_star": gamma_star if math.isfinite(gamma_star) else "stiff",
                      "gamma": derived.fibres[0].bending_stiffness, "psi_mean_deg": psi, "psi_mean_err": psi_err,
                      "psi_max_deg": psi_max, "fraction_near_psi_max": float(np.mean(reached)) if len(reached) else 0,
                      "joint_force": force, "joint_force_err": force_err, "joint_force_stokes": force / stokes_force,
                      "joint_force_stokes_err": force_err / stokes_force, "joint_torque": torque,
                      "joint_torque_err": torque_err, "joint_torque_stokes": torque / stokes_torque,
                      "joint_torque_stokes_err": torque_err / stokes_torque, "samples": int(np.sum(keep)),
                      "sampled_eddy_times": float((series["step"][-1] - size.release * turnover) / turnover)})
    return {"cases": cases, "checks": paper_checks(cases)}


def paper_checks(cases: list[dict]) -> dict:
    """The paper's qualitative findings, each True or False for this run (docs/STUDY.md discusses them)."""
    bent = [c for c in cases if c["gamma_star"] != "stiff"]
    psi = [c["psi_mean_deg"] for c in bent]
    forces = [c["joint_force_stokes"] for c in cases]
    return {
        "psi_falls_with_stiffness": bool(all(b <= a for a, b in zip(psi, psi[1:], strict=False))),
        "flexible_fibre_reaches_psi_max": bool(bent[0]["fraction_near_psi_max"] > 0.0),
        "force_spread_over_mean": float((max(forces) - min(forces)) / np.mean(forces)),
        "force_in_stokes_drags": float(np.mean(forces)),
        "torque_zero_when_flexible": bool(bent[0]["joint_torque"] == 0.0),
        "torque_grows_with_stiffness": bool(all(b >= a for a, b in zip(
            [c["joint_torque"] for c in bent], [c["joint_torque"] for c in bent][1:], strict=False))),
    }


def say_table(results: dict, say) -> None:
    say(f"  {'case':>11} {'psi-bar (deg)':>15} {'psi_max':>8} {'near max':>8} {'F_j / F_Stokes':>16} "
        f"{'T_j / T_Stokes':>16} {'T_L sampled':>11}")
    for c in results["cases"]:
        say(f"  {c['case']:>11} {c['psi_mean_deg']:>8.2f} +- {c['psi_mean_err']:<4.2f} {c['psi_max_deg']:>8.1f} "
            f"{100 * c['fraction_near_psi_max']:>7.1f}% {c['joint_force_stokes']:>9.3f} +- "
            f"{c['joint_force_stokes_err']:<4.3f} {c['joint_torque_stokes']:>9.4f} +- "
            f"{c['joint_torque_stokes_err']:<5.4f} {c['sampled_eddy_times']:>9.1f}")
    ch = results["checks"]
    say(f"  paper: psi-bar falls with stiffness: {ch['psi_falls_with_stiffness']}; the flexible fibre reaches "
        f"psi_max: {ch['flexible_fibre_reaches_psi_max']}; F_j = {ch['force_in_stokes_drags']:.2f} Stokes drags "
        f"(spread {100 * ch['force_spread_over_mean']:.0f} % over the cases; paper: about 5, nearly independent); "
        f"T_j zero when flexible: {ch['torque_zero_when_flexible']}, grows with stiffness: "
        f"{ch['torque_grows_with_stiffness']}")


# --- figures -------------------------------------------------------------------------------------------------------

def plot_study(out: Path, results: dict, points: list, turnover: float) -> list[str]:
    """Figures 3-6 of the paper from this run (matplotlib; none without it). Returns the files written."""
    from ..io.output import pyplot

    plt = pyplot()
    if plt is None:
        return []
    files = []
    # Figure 5: psi-bar(t), one panel per case, psi_max dashed
    fig, axes = plt.subplots(len(CASES), 1, figsize=(7, 1.6 * len(CASES)), sharex=True)
    for ax, (name, _, _) in zip(axes, CASES, strict=True):
        s = read_fibre_series(out / "sweep" / name)
        ax.plot(s["step"] / turnover, s["psi_mean_deg"], lw=0.6)
        ax.axhline(s["psi_max_deg"][0], ls="--", color="k", lw=0.8)
        ax.set_ylabel("psi-bar (deg)", fontsize=8)
        ax.set_title(name, fontsize=8, loc="right")
    axes[-1].set_xlabel("t / T_L after the release")
    fig.tight_layout()
    files.append(_save(fig, out / "figure5_psi_series.png", plt))
    # Figure 6: averages against gamma* (the welded fibre to the right of the largest gamma*)
    cases = results["cases"]
    finite = [c["gamma_star"] for c in cases if c["gamma_star"] != "stiff"]
    x = [c["gamma_star"] if c["gamma_star"] != "stiff" else 2.0 * max(finite) for c in cases]
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.3))
    for ax, (key, label) in zip(axes, (("psi_mean_deg", "psi-bar (deg)"), ("joint_force_stokes",
                                                                            "F_j / (6 pi mu a u_rms)"),
                                       ("joint_torque_stokes", "T_j / (12 pi mu a^2 u_rms)")), strict=True):
        err = "psi_mean_err" if key == "psi_mean_deg" else key + "_err"
        ax.errorbar(x, [c[key] for c in cases], yerr=[c[err] for c in cases], fmt="o-", capsize=3)
        ax.set_xscale("symlog", linthresh=1.0)
        ax.set_xticks(x, [f"{c['gamma_star']:g}" if c["gamma_star"] != "stiff" else "stiff" for c in cases],
                      fontsize=7)
        ax.set_xlabel("gamma* = gamma / (12 pi nu rho a^2 u_rms)")
        ax.set_ylabel(label)
    fig.tight_layout()
    files.append(_save(fig, out / "figure6_averages.png", plt))
    # Figure 4: side views of every fibre at three times (x-z projection, chains unwrapped across the periodic box)
    fig, axes = plt.subplots(1, len(CASES), figsize=(2.6 * len(CASES), 3.0))
    for ax, (name, _, _), point in zip(axes, CASES, points, strict=True):
        positions = read_sphere_positions(out / "sweep" / name)
        steps = sorted(positions)
        a = point.scene.spheres.radius
        box = np.array(point.scene.domain.shape, float)
        length = 2.0 * point.derived.fibres[0].rod_length * (point.scene.fibres[0].spheres - 1) + 2.0 * a
        for k, step in enumerate([steps[len(steps) // 3], steps[2 * len(steps) // 3], steps[-1]]):
            chain = unwrap_chain(positions[step], box)
            chain -= chain.mean(axis=0)
            chain[:, 0] += (k - 1) * 1.1 * length  # side by side, a fibre length apart
            for p in chain:
                ax.add_patch(plt.Circle((p[0], p[2]), a, fill=False, lw=0.8))
        ax.set_aspect("equal")
        ax.autoscale_view()
        ax.set_title(f"{name}: x-z, three times", fontsize=8)
        ax.axis("off")
    fig.tight_layout()
    files.append(_save(fig, out / "figure4_side_views.png", plt))
    # Figure 3: the velocity in the plane through the flexible fibre's middle sphere, final state
    figure3 = plot_cross_section(out / "sweep" / CASES[0][0], points[0], plt)
    if figure3:
        files.append(_save(figure3, out / "figure3_cross_section.png", plt))
    return files


def _save(fig, path: Path, plt) -> str:
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return str(path)


def read_sphere_positions(folder: Path) -> dict[int, np.ndarray]:
    """spheres.csv as {step: (S, 3) positions}."""
    out: dict[int, list] = {}
    with open(folder / "spheres.csv", newline="") as handle:
        for r in csv.DictReader(handle):
            out.setdefault(int(r["step"]), []).append([float(r["position_x"]), float(r["position_y"]),
                                                       float(r["position_z"])])
    return {k: np.array(v) for k, v in out.items()}


def unwrap_chain(positions: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Sphere centres of a chain made continuous across periodic boundaries (each next to the one before)."""
    chain = positions.astype(float).copy()
    for m in range(1, len(chain)):
        d = chain[m] - chain[m - 1]
        chain[m] = chain[m - 1] + d - box * np.round(d / box)
    return chain


def plot_cross_section(folder: Path, point, plt):
    """Velocity vectors (every fourth) in the x-z plane through the middle sphere, with the spheres it cuts."""
    from ..io.snapshots import list_snapshots, read_snapshot

    snapshots = list_snapshots(folder / "snapshots")
    if not snapshots:
        return None
    snap = read_snapshot(snapshots[-1])
    if "velocity" not in snap:
        return None
    velocity = snap["velocity"]  # (nx, ny, nz, 3)
    box = np.array(velocity.shape[:3], float)
    positions = np.mod(snap["particles"]["positions"], box)  # centres as drawn: wrapped into the box
    a = point.scene.spheres.radius
    y = int(round(positions[len(positions) // 2][1])) % velocity.shape[1]
    plane = velocity[:, y, :, :]
    step = 4  # one vector in four, as in the paper's Figure 3
    xs, zs = np.meshgrid(np.arange(0, plane.shape[0], step), np.arange(0, plane.shape[1], step), indexing="ij")
    shown = plane[::step, ::step]
    typical = float(np.percentile(np.linalg.norm(shown[..., [0, 2]], axis=-1), 90)) or 1.0
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    ax.quiver(xs, zs, shown[..., 0], shown[..., 2], scale_units="xy", angles="xy", scale=typical / step,
              width=0.002)
    for p in positions:
        dy = abs(p[1] - y)
        dy = min(dy, box[1] - dy)
        if dy < a:
            for ox in (-box[0], 0.0, box[0]):  # a cut sphere near a boundary shows on both sides
                for oz in (-box[2], 0.0, box[2]):
                    ax.add_patch(plt.Circle((p[0] + ox, p[2] + oz), math.sqrt(a * a - dy * dy), fill=False,
                                            color="r", lw=1.0))
    ax.set_aspect("equal")
    ax.set_xlim(0, plane.shape[0])
    ax.set_ylim(0, plane.shape[1])
    ax.set_title(f"u_x, u_z in the plane y = {y} (gamma* = 0, final state)", fontsize=9)
    fig.tight_layout()
    return fig
