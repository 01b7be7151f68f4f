"""`warpfibre run`: one scene from start to summary, with progress, health checks and result files."""

from __future__ import annotations

import gc
import math
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

from ..core.execution import Execution, as_execution
from ..io.output import RunDirectory, folder_problem, list_results, pyplot, write_csv, write_json
from ..io.series import SeriesFile
from ..io.snapshots import SnapshotSeries
from ..runtime import device_description, versions
from ..setup import analytic
from ..setup.batch import scene_bytes
from ..setup.derive import AXES, Derived
from ..setup.scene import Scene, SceneError


class StopSignals:
    """SIGINT (Ctrl-C) and SIGTERM ask a run to stop: it finishes the steps it is recording, writes a checkpoint and
    its time series, and ends with status 'interrupted' (warpfibre run then exits 130 or 143 and prints the --resume
    command). A second signal stops at once. Only the main thread can take signals; elsewhere this does nothing.

    Attributes:
        received: the first signal's number, or None.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, say=print):
        self.say, self.received, self._previous = say, None, {}

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for number in self.SIGNALS:
                self._previous[number] = signal.signal(number, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for number, handler in self._previous.items():
            signal.signal(number, handler)
        self._previous.clear()

    def _handle(self, number, frame) -> None:
        self.received = number
        # the next one acts at once: Ctrl-C raises KeyboardInterrupt, SIGTERM ends the process
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        print(f"\nwarpfibre: {signal.Signals(number).name}: stopping after the steps under way, with a checkpoint "
              "and the time series (again to stop at once)", file=sys.stderr, flush=True)

    @property
    def name(self) -> str:
        return signal.Signals(self.received).name if self.received else ""


class Progress:
    """Progress of a long run: a self-updating line on a terminal, a plain line every `every` seconds otherwise."""

    def __init__(self, total_steps: int, node_count: int, stream=None, every: float = 10.0):
        self.total, self.nodes, self.every = total_steps, node_count, every
        self.stream = stream or sys.stdout
        self.tty = self.stream.isatty()
        self.start = time.perf_counter()
        self.last = self.start

    def estimate(self, steps_timed: int, seconds: float, steps_left: int) -> None:
        """One line before the progress lines: the wall time the run will take, from `steps_timed` steps that took
        `seconds` after the warm-up (kernel compilation and graph capture come with the first steps)."""
        if steps_timed <= 0 or seconds <= 0 or steps_left <= 0:
            return
        rate = steps_timed / seconds
        self.stream.write(f"  estimate: about {_duration(steps_left / rate)} for the {steps_left} steps left "
                          f"({rate:.1f} steps/s, {rate * self.nodes / 1e6:.2f} MLUPS after the warm-up)\n")
        self.stream.flush()

    def update(self, step: int, extra: str = "", force: bool = False) -> None:
        now = time.perf_counter()
        if not (self.tty or force or now - self.last >= self.every):
            return
        self.last = now
        elapsed = now - self.start
        rate = step / elapsed if elapsed > 0 else 0.0
        left = (self.total - step) / rate if rate > 0 else math.inf
        line = (
            f"step {step}/{self.total}  {rate:.1f} steps/s  {rate * self.nodes / 1e6:.2f} MLUPS  "
            f"{_duration(left)} left  {extra}"
        )
        if self.tty:
            self.stream.write("\r" + line.ljust(110)[:150])
            if step >= self.total:
                self.stream.write("\n")
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    if seconds < 120:
        return f"{seconds:.0f} s"
    return f"{seconds / 60:.1f} min"


def describe(scene: Scene, derived: Derived, device: str) -> str:
    """The start-of-run header: what runs, with which lattice values and dimensionless numbers."""
    nx, ny, nz = scene.domain.shape
    f = derived.fluid
    lines = [
        f"warpfibre run: {scene.scene.name} ({scene.source}) on {device}",
        f"  lattice {nx} x {ny} x {nz} = {scene.node_count} nodes, walls: {scene.domain.walls}, "
        f"{scene.run.steps} steps; about {scene_bytes(scene) / 2**20:.0f} MiB on the device",
        f"  fluid: {f.collision.upper()} tau = {f.tau:.6g}, nu = {f.viscosity:.6g}"
        + (f", magic = {f.magic:.4g} (tau- = {1 / f.omega_minus:.5g})" if f.collision == "trt" else ""),
    ]
    numbers = ", ".join(
        f"{k} = {v:.4g}" for k, v in derived.numbers.items() if k not in ("tau", "viscosity", "tau_minus")
    )
    lines.append(f"  numbers: {numbers}")
    c = derived.contacts
    if c is not None:
        lines.append(f"  contacts: lubrication {'on' if c.lubrication else 'off'} (h_c = {c.cutoff:g}, h_min = "
                     f"{c.saturation_gap:.3g}), repulsion {'on' if c.repulsion else 'off'} (h_r = "
                     f"{c.repulsion_range:.3g}, k_r = {c.stiffness:.4g} for v_max = {c.max_approach_speed:g}, t_c = "
                     f"{c.contact_time:.3g}), {derived.substeps} particle sub-steps, pair-list skin {c.skin:g}")
    for w in derived.warnings:
        lines.append(f"  warning: {w}")
    return "\n".join(lines)


def wall_profile(
    scene: Scene, derived: Derived, velocity: np.ndarray, t: float, with_exact: bool = True
) -> list[dict] | None:
    """Mean velocity across the walls of a one-axis channel, with the exact solution where there is one (shear
    start-up, Poiseuille; not with particles, which disturb the flow). None without walls or with several wall axes
    (a duct's or a box's field is not one profile: see the snapshots)."""
    if len(derived.fluid.wall_axes) != 1:
        return None
    (axis,) = derived.fluid.wall_axes
    others = tuple(i for i in range(3) if i != axis)
    mean = velocity.mean(axis=others)  # (n, 3)
    n = scene.domain.shape[axis]
    f = derived.fluid
    exact = None
    lower, upper = (np.array(v) for v in f.wall_velocities[axis])
    flow = int(np.argmax(np.abs(upper - lower))) if np.any(upper != lower) else None
    if with_exact and flow is not None and not any(f.body_force):
        started = np.inf if scene.initial.kind == "couette" else t  # a Couette start is already steady
        exact = analytic.couette_startup(n, lower[flow], upper[flow], f.viscosity, started)
    elif with_exact and flow is None and any(f.body_force) and scene.initial.kind == "rest":
        flow = int(np.argmax(np.abs(f.body_force)))
        exact = analytic.poiseuille(n, f.body_force[flow], f.viscosity) if t > 3 * n * n / f.viscosity else None
    rows = []
    for i, s in enumerate(analytic.wall_coordinate(n)):
        row = {
            "distance_from_lower_wall": float(s),
            "u_x": float(mean[i, 0]),
            "u_y": float(mean[i, 1]),
            "u_z": float(mean[i, 2]),
        }
        if exact is not None:
            row[f"u_{AXES[flow]}_exact"] = float(exact[i])
        rows.append(row)
    return rows


def sphere_table(view) -> list[dict]:
    """One row per sphere of the scene (a SceneView) with its state and hydrodynamic load (empty without spheres)."""
    if view.spheres is None:
        return []
    state = view.sphere_state()
    rows = []
    for s in range(view.sphere_count):
        row = {"step": view.step_index, "sphere": s}
        for name, key in (
            ("position", "position"),
            ("velocity", "velocity"),
            ("angular_velocity", "angular_velocity"),
            ("force", "hydro_force"),
            ("torque", "hydro_torque"),
        ):
            for axis, value in zip("xyz", state[key][s], strict=True):
                row[f"{name}_{axis}"] = float(value)
        rows.append(row)
    return rows


def fibre_tables(sim) -> tuple[list[dict], list[dict]]:
    """Rows per fibre (psi-bar, psi max, F_j = <|F_jm|>, T_j = <|T_jm|>) and per joint of the scene (a SceneView), at
    the current step."""
    if sim.fibres is None:
        return [], []
    from ..core.fibres import joint_table

    table = joint_table(sim.fibres, sim.sphere_state()["orientation"], sim.fibre_step())
    fibre_rows, joint_rows = [], []
    for f in range(sim.fibres.count):
        joints = int(sim.fibres.length[f]) - 1
        if joints == 0:
            continue
        psi_max = np.degrees(sim.derived.fibres[sim.fibre_group[f]].psi_max)
        psi = np.degrees(table["psi"][f, :joints])
        fibre_rows.append(
            {
                "step": sim.step_index,
                "fibre": f,
                "psi_mean_deg": float(psi.mean()),
                "psi_largest_deg": float(psi.max()),
                "psi_max_deg": float(psi_max),
                "joint_force_mean": float(table["force_magnitude"][f, :joints].mean()),
                "joint_torque_mean": float(table["torque_magnitude"][f, :joints].mean()),
            }
        )
        for k in range(joints):
            row = {"step": sim.step_index, "fibre": f, "joint": k, "psi_deg": float(psi[k])}
            for name in ("force", "torque"):
                for axis, value in zip("xyz", table[name][f, k], strict=True):
                    row[f"{name}_{axis}"] = float(value)
                row[f"{name}_magnitude"] = float(table[f"{name}_magnitude"][f, k])
            joint_rows.append(row)
    return fibre_rows, joint_rows


def scene_particles(view) -> tuple[dict, np.ndarray, np.ndarray | None]:
    """What a scene's (a SceneView's) suspension readings start from, copied from the device once: its spheres' state
    (SceneView.sphere_state), each sphere's centre from its fibre's centre along the unwrapped chain (S, 3)
    (rheology.chain_offsets; zero for free spheres), and with [contacts] its candidate pairs, numbered within the
    scene (P, 2) (None without)."""
    from ..core.rheology import chain_offsets

    state = view.sphere_state()
    box = np.array(view.scene.domain.shape, float)
    offsets = np.zeros((view.sphere_count, 3))
    if view.fibres is not None:
        offsets = chain_offsets(state["position"], view.fibres.start, view.fibres.length, box,
                                view.derived.fluid.wall_mask)
    pairs = None
    if view.derived.contacts is not None:
        first, stop = view.spheres_slice.start, view.spheres_slice.stop
        every = view.sim.spheres.particles.contacts.pairs.pair_array()
        pairs = every[(every[:, 0] >= first) & (every[:, 0] < stop)] - first
    return state, offsets, pairs


def particle_stress(view, particles: tuple | None = None) -> np.ndarray:
    """(3, 3) the particle stress of a scene (a SceneView) at this step: the symmetric traceless stresslets of its
    bodies (a fibre's spheres with lever arms from the fibre's centre, free spheres alone) plus, with [contacts], the
    stress of the contact forces between spheres over one particle sub-step from the current state, over the box volume
    (warpfibre.core.rheology). particles: scene_particles(view), when the caller has it already."""
    from ..core.contacts import contact_pair_forces
    from ..core.rheology import contact_stress

    sim, scene, f = view.sim, view.scene, view.derived.fluid
    state, offsets, pairs = particles or scene_particles(view)
    every = np.zeros((sim.spheres.count, 3))
    every[view.spheres_slice] = offsets
    total = sim.spheres.stresslets(every)[view.spheres_slice].sum(axis=0)
    if pairs is not None:
        radius = np.full(view.sphere_count, view.sphere_radius)
        mass = sim.spheres.translational_mass.numpy()[view.spheres_slice]
        # over one particle sub-step, as the step applies them: the implicit lubrication of a close pair is bounded
        # by m v / dt_s, where the bare zeta v of dt = 0 grows as 1/h
        sphere_fibre = None if view.fibres is None else view.fibres.sphere_fibre(view.sphere_count)
        forces = contact_pair_forces(state["position"], state["velocity"], np.zeros_like(state["velocity"]), mass,
                                     radius, pairs, view.derived.contacts, np.array(scene.domain.shape, float),
                                     f.wall_mask, 1.0 / view.derived.substeps, sphere_fibre)
        total = total + contact_stress(forces.n, forces.h + 2 * view.sphere_radius, forces.along)
    return total / float(scene.node_count)


def suspension_row(view, particles: tuple | None = None) -> list[dict]:
    """The suspension's row of this step for a scene with spheres (a SceneView; [] without): the particle stress
    (the bodies' stresslets, fibres as whole bodies, plus the contact forces' stress, over V; warpfibre.core.rheology),
    in simple shear the relative viscosity read from the walls and the particle stress's share of it,
    Sigma_flow,gradient / (mu rate) (equal to eta_r - 1 in a steady shear); for fibres the orientation tensor <p p>
    of their end-to-end unit vectors p, the mean bend and the joint forces; with [contacts] the pairs within the
    lubrication cut-off and the smallest gap. particles: scene_particles(view), when the caller has it already."""
    if view.spheres is None or view.sphere_count == 0:
        return []
    from ..core.contacts import pair_gaps
    from ..core.fibres import joint_table
    from ..core.rheology import relative_viscosity

    scene, f = view.scene, view.derived.fluid
    particles = particles or scene_particles(view)
    state, offsets, pairs = particles
    stress = particle_stress(view, particles)
    row = {"step": view.step_index}
    for i, j in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)):
        row[f"particle_stress_{'xyz'[i]}{'xyz'[j]}"] = float(stress[i, j])
    if f.shear_rate is not None and len(f.wall_axes) == 1:
        (axis,) = f.wall_axes
        flow = AXES_INDEX[scene.shear.flow_axis]
        lower, upper = f.wall_velocities[axis]
        layers = view.fluid.wall_populations(view.index, axis)
        row["relative_viscosity"] = float(relative_viscosity(layers, axis, flow, lower, upper, f.viscosity,
                                                             f.shear_rate))
        # the particle stress's share: equal to relative_viscosity - 1 in a steady shear (momentum balance)
        row["stresslet_viscosity"] = float(stress[flow, axis] / (f.viscosity * f.shear_rate))
    if view.fibres is not None and view.fibres.max_joints:
        ends = [offsets[start + length - 1] - offsets[start]  # the unwrapped chain's end-to-end vector
                for start, length in zip(view.fibres.start, view.fibres.length, strict=True) if length > 1]
        if ends:
            ends = np.array(ends) / np.linalg.norm(ends, axis=1)[:, None]
            order = np.einsum("fi,fj->ij", ends, ends) / len(ends)
            for i, j in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)):
                row[f"orientation_{'xyz'[i]}{'xyz'[j]}"] = float(order[i, j])
            table = joint_table(view.fibres, state["orientation"], view.fibre_step())
            joints = table["force_magnitude"][view.fibres.active]
            row["bend_mean_deg"] = float(np.degrees(table["psi"][view.fibres.active]).mean())
            row["joint_force_mean"], row["joint_force_max"] = float(joints.mean()), float(joints.max())
    if pairs is not None:
        if len(pairs):
            _, gaps = pair_gaps(state["position"], np.full(view.sphere_count, view.sphere_radius), pairs,
                                np.array(scene.domain.shape, float), f.wall_mask)
            row["lubricated_pairs"] = int(np.sum(gaps < view.derived.contacts.cutoff))
            row["smallest_gap"] = float(gaps.min())
        else:
            row["lubricated_pairs"], row["smallest_gap"] = 0, float("nan")
    return [row]


def clusters_row(view, particles: tuple | None = None) -> list[dict]:
    """The clusters.csv row of this step for a scene with [contacts] and at least two fibres or free spheres (a
    SceneView; [] otherwise): the connected components of the fibres bonded by sphere pairs within
    contacts.cohesion_range (warpfibre.core.clusters). particles: scene_particles(view), when the caller has it."""
    from ..core.clusters import cluster_row, fibre_clusters
    from ..core.contacts import pair_gaps

    if view.derived.contacts is None or view.spheres is None or view.sphere_count < 2:
        return []
    state, _, pairs = particles or scene_particles(view)
    sphere_fibre = np.full(view.sphere_count, -1)
    if view.fibres is not None:
        sphere_fibre = view.fibres.sphere_fibre(view.sphere_count).astype(int)
    free = sphere_fibre < 0  # free spheres: fibres of one, numbered after the fibres
    fibres = int(sphere_fibre.max(initial=-1)) + 1
    sphere_fibre[free] = fibres + np.arange(int(free.sum()))
    fibres += int(free.sum())
    if fibres < 2:
        return []
    gaps = np.zeros(0)
    if len(pairs):
        _, gaps = pair_gaps(state["position"], np.full(view.sphere_count, view.sphere_radius), pairs,
                            np.array(view.scene.domain.shape, float), view.derived.fluid.wall_mask)
    bond_gap = view.scene.contacts.cohesion_range
    between = sphere_fibre[pairs[:, 0]] != sphere_fibre[pairs[:, 1]] if len(pairs) else np.zeros(0, bool)
    labels = fibre_clusters(pairs, gaps, bond_gap, sphere_fibre, fibres)
    return [{"step": view.step_index, **cluster_row(labels, int(np.sum((gaps < bond_gap) & between)))}]


#: x, y, z -> 0, 1, 2.
AXES_INDEX = {"x": 0, "y": 1, "z": 2}


def write_snapshot(series, sim, attributes: dict):
    """A snapshot of the scene's current state (a SceneView: fields and spheres); returns the host fields (density,
    velocity)."""
    density, velocity = sim.fields()
    particles = None
    if sim.spheres is not None and sim.sphere_count:
        state = sim.sphere_state()
        particles = {
            "positions": state["position"],
            "velocity": state["velocity"],
            "angular_velocity": state["angular_velocity"],
            "orientation": state["orientation"],
            "radius": np.full(sim.sphere_count, sim.sphere_radius),
            "hydro_force": state["hydro_force"],
            "hydro_torque": state["hydro_torque"],
        }
        if sim.fibres is not None and sim.fibres.max_joints:
            from ..core.fibres import joint_table, world_rods

            table = joint_table(sim.fibres, state["orientation"], sim.fibre_step())
            active = sim.fibres.active
            particles["fibre_start"] = sim.fibres.start
            particles["fibre_length"] = sim.fibres.length
            # (S, 3) world-frame rods centre -> joint, zero where a sphere has no such joint: the bend psi lives in
            # them, not in the centres (ball joints let the rods bend while the centres stay in line)
            particles["rod_plus"], particles["rod_minus"] = world_rods(sim.fibres, state["orientation"])
            particles["joint_angle"] = table["psi"][active]  # (joints,) radians, fibre by fibre
            particles["joint_force"] = table["force"][active]  # (joints, 3) on the first sphere of each joint
            particles["joint_torque"] = table["torque"][active]
        if sim.sphere_count >= 2:
            from ..core.rheology import radial_distribution

            # (bins, 2): r and g(r) of the centres, the first measure of clustering
            particles["radial_distribution"] = np.column_stack(radial_distribution(
                state["position"], sim.scene.domain.shape, sim.derived.fluid.wall_mask,
                bin_width=0.25 * sim.sphere_radius))
    series.write(sim.step_index, float(sim.step_index), density, velocity, particles=particles, attributes=attributes)
    return density, velocity


def plot_profile(rows: list[dict], path: Path, title: str) -> bool:
    """Profile figure (matplotlib, Agg). Returns False if matplotlib is missing."""
    plt = pyplot()
    if plt is None:
        return False
    s = [r["distance_from_lower_wall"] for r in rows]
    fig, ax = plt.subplots(figsize=(5, 4))
    for comp in ("u_x", "u_y", "u_z"):
        values = [r[comp] for r in rows]
        if max(map(abs, values)) > 0:
            ax.plot(values, s, "o", ms=4, label=f"{comp} (lattice Boltzmann)")
    for k in rows[0]:
        if k.endswith("_exact"):
            ax.plot([r[k] for r in rows], s, "-", label=k.replace("_exact", " exact"))
    ax.set_xlabel("velocity (lattice units)")
    ax.set_ylabel("distance from the lower wall (lattice units)")
    ax.set_title(title)
    if ax.get_legend_handles_labels()[0]:  # none where the fluid is at rest: matplotlib warns of an empty legend
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def read_rows(path: Path) -> list[dict]:
    """Rows of an earlier run's CSV (kept as text), or none."""
    import csv

    if not path.exists():
        return []
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def _finish_turbulence(sim, rows: list[dict], velocity: np.ndarray, run_dir: RunDirectory, scene: Scene) -> dict:
    """The figure of turbulence.csv (written as it was made), and the spectrum of the final state (cubic boxes)."""
    from ..io.turbulence_series import plot_series, write_spectrum

    t = sim.derived.fluid.turbulence
    out = {"rows": len(rows)}
    targets = {"energy": t.target_energy, "dissipation": t.dissipation, "eddy_turnover_time": t.eddy_turnover_time}
    if plot_series(rows, run_dir.file("turbulence.png"), targets, scene.scene.name):
        out["figure"] = str(run_dir.file("turbulence.png"))
    nx, ny, nz = scene.domain.shape
    if nx == ny == nz:
        out["spectrum"] = write_spectrum(velocity, sim.derived.fluid.viscosity, run_dir.path,
                                         f"{scene.scene.name}, step {sim.step_index}")
    return out


def check_output_folder(scene: Scene, out: Path) -> None:
    """Refuse, before anything is made or written, a fresh run into a folder it cannot make or write
    (warpfibre.output.folder_problem: a file, a path under a file, a read-only place), and a run into the folder whose
    checkpoint it starts from (initial.kind = 'checkpoint'): the new run would replace the very run it starts from
    (warpfibre.output.RunDirectory.clear_results)."""
    problem = folder_problem(out)
    if problem:
        raise SceneError(scene.source, "output folder", str(out), f"must be a folder that can be made and written: "
                         f"{problem}")
    if scene.initial.kind != "checkpoint" or not scene.initial.file:
        return
    source = Path(scene.initial.file).resolve()
    folder = Path(out).resolve()
    if source == folder or source.parent == folder:
        raise SceneError(scene.source, "initial.file", scene.initial.file, f"a checkpoint outside the output folder "
                         f"{out}: a new run there replaces the run it starts from; give --out another folder")


#: The time series of a run folder, written as they are made (warpfibre.io.series).
SERIES = ("timeseries.csv", "spheres.csv", "fibres.csv", "joints.csv", "turbulence.csv", "suspension.csv",
          "clusters.csv")


class SceneRun:
    """One scene of a run (solo, or one of a batch): its folder, its time series (written as they are made) and how
    it ended."""

    def __init__(self, scene: Scene, derived: Derived, out: Path, device: str, resume: bool):
        self.scene, self.derived, self.resume = scene, derived, resume
        if not resume:
            check_output_folder(scene, out)
        self.run_dir = RunDirectory(out)
        #: files of an earlier run in this folder that a fresh run removed (at its first start: see start)
        self.replaced = 0
        self.record = {"scene": scene.to_dict(), "source": scene.source, "derived": derived.to_dict(),
                       "versions": versions(), "device": device_description(device),
                       # what a later new run in this folder removes, and only that (RunDirectory.clear_results)
                       "results": self.run_dir.results_to_record(resume)}
        self.snapshots: SnapshotSeries | None = None  # opened at the first start
        self.attributes = {"scene": scene.to_dict(), "derived": derived.to_dict(), "versions": self.record["versions"]}
        self.series = {name: SeriesFile(self.run_dir.file(name)) for name in SERIES}
        self.status, self.message = "running", ""
        self.first_step = 0
        self.resumed_from = None  # the checkpoint step a resumed run continued from
        self.dropped = 0  # rows after the checkpoint that a resumed run removed from its series
        self.signal = None  # the signal that stopped it (status 'interrupted')
        self.started = False  # the time series hold the first rows
        self.view = None

    @property
    def rows(self) -> list[dict]:
        return self.series["timeseries.csv"].rows

    @property
    def fibre_rows(self) -> list[dict]:
        return self.series["fibres.csv"].rows

    @property
    def turbulence_rows(self) -> list[dict]:
        return self.series["turbulence.csv"].rows

    def start(self, view) -> None:
        """Attach to the scene's view of a (new) simulation; on the first attach, resume or begin the time series."""
        from ..io.checkpoint import load_checkpoint

        self.view = view
        if self.resume:
            load_checkpoint(view, self.run_dir.path)
        if self.started:
            return
        self.started = True
        self.first_step = view.step_index
        if self.resume:
            self.resumed_from = view.step_index
            for series in self.series.values():  # rows past the checkpoint came from a state it no longer holds
                series.resume(view.step_index)
            self.dropped = sum(series.dropped for series in self.series.values())
            turbulence = self.series["turbulence.csv"]
            turbulence.rows[:] = [{k: float(v) for k, v in r.items()} for r in turbulence.rows]
        elif view.step_index != 0:
            raise ValueError(f"{self.scene.scene.name}: a fresh scene cannot join a batch that resumes at step "
                             f"{view.step_index}: the scenes of a batch continue from one step")
        # Only now, with the simulation built and its initial fields loaded, does the folder change: an earlier run's
        # results are removed (so that the two never mix) and this run's record, series and snapshots begin. A
        # set-up that fails (memory, a batch refused) leaves the earlier run as it was.
        if not self.resume:
            self.replaced = self.run_dir.clear_results()
            for series in self.series.values():
                series.start()
            self.record_diagnostics(view.diagnostics())
        write_json(self.run_dir.file("run.json"), self.record)
        cfg = self.scene.output
        self.snapshots = SnapshotSeries(self.run_dir.file("snapshots"),
                                        every=cfg.snapshot_every or max(self.scene.run.steps, 1),
                                        fields=cfg.snapshot_fields, subsample=cfg.subsample)
        if view.derived.fluid.turbulence is not None and not self.turbulence_rows:
            from ..io.turbulence_series import turbulence_row

            self.series["turbulence.csv"].append([turbulence_row(view)])

    def record_diagnostics(self, d) -> None:
        """Append this step's rows to the time series (flushed: a kill loses no row of an earlier step)."""
        self.series["timeseries.csv"].append([d.as_row()])
        self.series["spheres.csv"].append(sphere_table(self.view))
        more_fibres, more_joints = fibre_tables(self.view)
        self.series["fibres.csv"].append(more_fibres)
        self.series["joints.csv"].append(more_joints)
        # the suspension's and the clusters' rows read the same state and pairs: copied from the device once
        particles = scene_particles(self.view) if self.view.spheres is not None and self.view.sphere_count else None
        self.series["suspension.csv"].append(suspension_row(self.view, particles))
        self.series["clusters.csv"].append(clusters_row(self.view, particles))

    def close(self) -> None:
        for series in self.series.values():
            series.close()


def start_simulation(scenes, execution: Execution | str = "cpu", derived=None, resumed=None):
    """A Simulation of the scenes (one, or a batch; warpfibre.core.simulation.Simulation's arguments) whose
    initial.kind = 'checkpoint' scenes start from their initial.file's fluid (warpfibre.io.checkpoint); resumed: per
    scene, continued at once from its own checkpoint by the caller, so its start file is not read."""
    from ..core.simulation import Simulation
    from ..io.checkpoint import load_start_fluid

    sim = Simulation(scenes, execution, derived, resumed=resumed)
    for b in list(sim.awaiting_start):
        load_start_fluid(sim.view(b))
    return sim


def run_scene(
    scene: Scene, derived: Derived, execution: Execution | str, out: Path, quiet: bool = False, resume: bool = False
) -> dict:
    """Run a validated scene and write its results under out (execution: warpfibre.execution.Execution, or a device
    alias). Returns the summary.

    resume: continue from out/checkpoint.h5 up to scene.run.steps in total, appending to the time series.
    Checkpoints are written every output.checkpoint_every steps after a health check passed, and at the end of a
    healthy run, so a run that goes unstable keeps its last good one.
    """
    return run_scenes([(scene, derived, Path(out))], execution, quiet=quiet, resume=[resume])[0]


def run_scenes(jobs: list[tuple[Scene, Derived, Path]], execution: Execution | str, quiet: bool = False,
               resume: list[bool] | None = None, progress: bool | None = None) -> list[dict]:
    """Run scenes of one structure together as one batched simulation (warpfibre.batch), each writing its own
    results under its folder exactly as a solo run would; returns their summaries in order.

    jobs: (scene, derived, folder) per scene; resume: per scene, continue from its folder's checkpoint (all resumed
    scenes of a batch must stand at one step); progress: print the progress line (default: unless quiet). A scene
    that goes unstable stops with its message and keeps its last good checkpoint; the others write a checkpoint of
    their (healthy) state and go on as a smaller batch.
    """
    from ..io.checkpoint import check_start_file

    execution = as_execution(execution)
    device = execution.device
    say = (lambda *a: None) if quiet else print
    resume = resume or [False] * len(jobs)
    for (scene, _, _), again in zip(jobs, resume, strict=True):
        if not again:  # (a resumed scene's start file was read at its step 0)
            check_start_file(scene)
    runs = [SceneRun(scene, derived, Path(out), device, again)
            for (scene, derived, out), again in zip(jobs, resume, strict=True)]
    for r in runs:
        say(describe(r.scene, r.derived, device))
    if len(runs) > 1:
        say(f"  {len(runs)} scenes as one batch: {len(runs)} x {runs[0].scene.node_count} nodes")
    t0 = time.perf_counter()
    budget = dict.fromkeys(TIME_BUDGET, 0.0)  # where the run's wall time goes (seconds), over all batches
    with StopSignals() as stop:
        _run_batches(list(runs), execution, say, quiet, progress, budget, stop, t0)
    return [r.summary for r in runs]


def _run_batches(active: list[SceneRun], execution: Execution, say, quiet: bool, progress, budget: dict, stop,
                 t0: float) -> None:
    """run_scenes' batches: the active scenes as one simulation until each has finished, gone unstable or been
    stopped; the healthy ones of a batch that loses a scene continue as a smaller batch."""
    setup_seconds, run_seconds = 0.0, 0.0
    while active:
        sim = start_simulation([r.scene for r in active], execution, [r.derived for r in active],
                               resumed=[r.resume for r in active])
        for b, r in enumerate(active):
            first = not r.started
            r.start(sim.view(b))
            if first and r.resumed_from is not None:
                dropped = (f"; {r.dropped} rows written after it by the run that stopped were dropped from its time "
                           "series" if r.dropped else "")
                say(f"  {r.scene.scene.name}: resuming from the checkpoint at step {r.resumed_from}{dropped}")
            if first and r.replaced:
                say(f"  {r.scene.scene.name}: replacing the earlier run in {r.run_dir.path}/ ({r.replaced} files "
                    "removed; --resume continues a run instead)")
        if not setup_seconds:
            setup_seconds = time.perf_counter() - t0
        t_run = time.perf_counter()
        failed = _advance_batch(sim, active, not (progress if progress is not None else not quiet), budget, stop)
        run_seconds += time.perf_counter() - t_run
        budget["acoustic projections"] += sim.projection_seconds
        budget["stepping"] -= sim.projection_seconds  # the projections run inside advance
        for r in active:
            if r in failed or r.status == "interrupted":
                continue
            if sim.step_index >= r.scene.run.steps:
                r.status = "finished"
            else:  # a smaller batch continues from here: keep this healthy state, and what a solo run writes here
                from ..io.checkpoint import write_checkpoint

                write_checkpoint(r.view, r.run_dir.path)
                r.resume = True
                if r.scene.output.snapshot_every and r.snapshots.due(sim.step_index):
                    write_snapshot(r.snapshots, r.view, r.attributes)
        for r in active:
            if r.status != "running":
                r.summary = _finish_scene(r, setup_seconds, run_seconds, len(active), say, budget)
            r.view = None  # the views hold the batch's device arrays: let them go before the next batch is built
        active = [r for r in active if r.status == "running"]
        del sim
        gc.collect()


#: The parts of a run's wall time after its set-up (summary "time_budget_seconds"): the steps on the device (the
#: host waits for them at each diagnostics step), the health checks with the time series they record, the
#: turbulence statistics, the host-side acoustic projections (turbulence scenes), checkpoints and snapshots.
TIME_BUDGET = ("stepping", "diagnostics", "statistics", "acoustic projections", "checkpoints", "snapshots")


def _advance_batch(sim, runs: list[SceneRun], quiet: bool, budget: dict[str, float],
                   stop: StopSignals | None = None) -> list[SceneRun]:
    """Advance a batch to the end of its run, recording every scene's time series; returns the scenes whose health
    check failed (their status set to unstable), which stops the batch at that step. A stop signal (stop.received)
    ends it after the chunk under way: every healthy scene writes its checkpoint and is 'interrupted'. Adds the
    seconds of each part to budget (TIME_BUDGET; the acoustic projections are inside stepping, the caller moves them
    out)."""
    from ..core.fluid import wp
    from ..core.simulation import UnstableRunError
    from ..io.checkpoint import write_checkpoint
    from ..io.turbulence_series import turbulence_row

    sync = wp.synchronize_device
    scene = sim.scene
    steps, every, cfg = scene.run.steps, scene.run.diagnostics_every, scene.output
    turbulence = sim.derived.fluid.turbulence
    stats_every = turbulence.statistics_every if turbulence is not None else 0
    first_step = sim.step_index
    progress = Progress(steps - first_step, scene.node_count * sim.batch) if not quiet else None

    def check(diagnostics) -> list[SceneRun]:
        failed = []
        for r, d in zip(runs, diagnostics, strict=True):
            try:
                r.view.check_health(d)
            except UnstableRunError as error:  # say which scene: a sweep runs many
                r.status, r.message = "unstable", f"{r.scene.scene.name} ({r.scene.source}): {error}"
                failed.append(r)
        return failed

    chunks = 0
    while sim.step_index < steps:
        chunk = min(every, steps - sim.step_index)
        for cadence in (cfg.snapshot_every, cfg.checkpoint_every, stats_every):
            if cadence:
                chunk = min(chunk, cadence - sim.step_index % cadence)
        clock = time.perf_counter()
        sim.advance(chunk)
        sync(sim.device)  # so that the device's time counts as stepping
        chunks += 1
        if progress and chunks == 2:  # the first chunk compiled and captured: the second times the steps
            progress.estimate(chunk, time.perf_counter() - clock, steps - sim.step_index)
        clock = _count(budget, "stepping", clock)
        if stats_every and (sim.step_index % stats_every == 0 or sim.step_index == steps):
            sums = sim.fluid.turbulence_sums()
            for r in runs:
                r.series["turbulence.csv"].append([turbulence_row(r.view, r.turbulence_rows[-1], sums=sums)])
            clock = _count(budget, "statistics", clock)
        if sim.step_index % every == 0 or sim.step_index == steps:
            diagnostics = sim.all_diagnostics()
            for r, d in zip(runs, diagnostics, strict=True):
                r.record_diagnostics(d)
            failed = check(diagnostics)
            if failed:
                return failed
            if progress:
                worst = max(d.max_speed for d in diagnostics)
                progress.update(sim.step_index - first_step, f"max |u| = {worst:.3g}")
            clock = _count(budget, "diagnostics", clock)
        if cfg.checkpoint_every and sim.step_index % cfg.checkpoint_every == 0 and sim.step_index < steps:
            failed = check(sim.all_diagnostics())  # only a healthy state becomes the checkpoint
            if failed:
                return failed
            for r in runs:
                write_checkpoint(r.view, r.run_dir.path)
            clock = _count(budget, "checkpoints", clock)
        if cfg.snapshot_every and runs[0].snapshots.due(sim.step_index) and sim.step_index < steps:
            for r in runs:
                write_snapshot(r.snapshots, r.view, r.attributes)
            clock = _count(budget, "snapshots", clock)
        if stop is not None and stop.received and sim.step_index < steps:
            failed = check(sim.all_diagnostics())  # only a healthy state becomes the checkpoint
            for r in runs:
                if r in failed:
                    continue
                write_checkpoint(r.view, r.run_dir.path)
                r.status, r.signal = "interrupted", stop.received
                r.message = (f"stopped by {stop.name} at step {sim.step_index}: warpfibre run --resume "
                             f"{r.run_dir.path} --steps {r.scene.run.steps} continues it")
            _count(budget, "checkpoints", clock)
            return failed
    return []


def fibre_summary(fibre_rows: list[dict]) -> list[dict]:
    """Per fibre: its values at the last diagnostics step and their means over every diagnostics step of the run
    (fibre_tables' rows; a resumed run's rows include those before the resume)."""
    names = ("psi_mean_deg", "psi_largest_deg", "joint_force_mean", "joint_torque_mean")
    last = max(int(row["step"]) for row in fibre_rows)
    out = []
    for f in sorted({int(row["fibre"]) for row in fibre_rows}):
        rows = [row for row in fibre_rows if int(row["fibre"]) == f]
        final = next(row for row in reversed(rows) if int(row["step"]) == last)
        entry = {"fibre": f, "step": last, "psi_max_deg": float(final["psi_max_deg"]), "samples": len(rows)}
        entry.update({name: float(final[name]) for name in names})
        entry.update({f"{name}_time_mean": float(np.mean([float(row[name]) for row in rows])) for name in names})
        out.append(entry)
    return out


def length_class_summary(fibres: list[dict], lengths) -> list[dict]:
    """Per fibre length (spheres per fibre), over its fibres (fibre_summary's entries; lengths[f] the spheres of
    fibre f): the count and the mean over those fibres of each run-mean value (psi-bar, its largest joint bend, the
    mean joint force and torque) with its standard error over the fibres (none for a class of one)."""
    names = ("psi_mean_deg", "psi_largest_deg", "joint_force_mean", "joint_torque_mean")
    out = []
    for n in sorted({int(lengths[e["fibre"]]) for e in fibres}):
        mine = [e for e in fibres if int(lengths[e["fibre"]]) == n]
        entry = {"spheres": n, "fibres": len(mine)}
        for name in names:
            values = np.array([e[f"{name}_time_mean"] for e in mine])
            entry[name] = float(values.mean())
            if len(values) > 1:
                entry[f"{name}_error"] = float(values.std(ddof=1) / np.sqrt(len(values)))
        out.append(entry)
    return out


def series_summary(rows: list[dict], skip: float = 0.5, batches: int = 10) -> dict:
    """Per numeric column of a time series (suspension.csv's rows): the mean over the rows after the first `skip` of
    the run (the start-up) and its batch-mean standard error, the rows cut into `batches` consecutive batches (fewer
    when there are fewer than 2 rows a batch), s / sqrt(batches) of the batch means: an error bar that holds while
    the batches are longer than the series' correlation time. NaN columns and the step are left out."""
    if not rows:
        return {}
    steps = np.array([float(row["step"]) for row in rows])
    kept = [row for row, step in zip(rows, steps, strict=True) if step >= steps[0] + skip * (steps[-1] - steps[0])]
    out = {"from_step": int(float(kept[0]["step"])), "samples": len(kept)}
    count = min(batches, len(kept) // 2)
    for name in rows[0]:
        if name == "step":
            continue
        values = np.array([float(row[name]) for row in kept])
        if not np.all(np.isfinite(values)):
            continue
        entry = {"mean": float(values.mean())}
        if count >= 2:
            means = [part.mean() for part in np.array_split(values, count)]
            entry["error"] = float(np.std(means, ddof=1) / np.sqrt(count))
        out[name] = entry
    return out


def _count(budget: dict[str, float], part: str, since: float) -> float:
    """Add the seconds since `since` to budget[part]; returns now."""
    now = time.perf_counter()
    budget[part] += now - since
    return now


def describe_time_budget(budget: dict[str, float]) -> str:
    """One line of where a run's wall time went (TIME_BUDGET parts that took any)."""
    total = sum(budget.values())
    parts = [f"{name} {seconds:.1f} s ({100 * seconds / total:.0f} %)" for name, seconds in budget.items()
             if seconds >= 0.05]
    return "time: " + (", ".join(parts) if parts else "none")


def _finish_scene(r: SceneRun, setup_seconds: float, run_seconds: float, batch: int, say,
                  budget: dict[str, float]) -> dict:
    """Write a scene's results (time series, final snapshot, figures, run.json) and print its summary lines
    (budget: the run's time budget so far, TIME_BUDGET)."""
    from ..io.checkpoint import write_checkpoint

    sim, scene, derived, run_dir, out_cfg = r.view, r.scene, r.derived, r.run_dir, r.scene.output
    status, message = r.status, r.message
    budget = dict(budget)  # this scene's copy, with its final checkpoint and snapshot
    finish_start = time.perf_counter()
    if status == "finished":
        write_checkpoint(sim, run_dir.path)
        _count(budget, "checkpoints", finish_start)
    elif run_dir.file("checkpoint.h5").exists():
        message += (f" (the last good checkpoint is kept: warpfibre run --resume {run_dir.path} continues it as it "
                    f"was; a changed scene starts a new run from its fluid: --set initial.kind=checkpoint --set "
                    f"initial.file={run_dir.path} --out NEWDIR)")
    r.close()  # the time series are on disk already: every row was flushed as it was made
    rows, fibre_rows, turbulence_rows = r.rows, r.fibre_rows, r.turbulence_rows
    since = time.perf_counter()
    density, velocity = write_snapshot(r.snapshots, sim, r.attributes)
    _count(budget, "snapshots", since)
    finish_seconds = time.perf_counter() - finish_start
    turbulence = derived.fluid.turbulence
    turbulence_summary = _finish_turbulence(sim, turbulence_rows, velocity, run_dir, scene) if turbulence else None
    done = sim.step_index - r.first_step
    summary = {
        "status": status,
        "message": message,
        "steps": sim.step_index,
        "setup_seconds": setup_seconds,
        "run_seconds": run_seconds,
        # the final checkpoint and snapshot, after run_seconds (time_budget_seconds counts them)
        "finish_seconds": finish_seconds,
        "resumed_from": r.resumed_from,
        "signal": int(r.signal) if r.signal else None,
        "batch": batch,
        # a batch's wall time is shared: each scene's rate is its share of the batch's
        "mlups": scene.node_count * done / run_seconds / 1e6 if run_seconds > 0 else 0.0,
        "mass_drift": mass_drift(rows),
        "final": rows[-1],
        "time_budget_seconds": budget,
    }
    if turbulence_summary:
        summary["turbulence"] = turbulence_summary
    if fibre_rows:
        summary["fibres"] = fibre_summary(fibre_rows)
        lengths = sim.fibres.length if sim.fibres is not None else ()
        if len({int(lengths[e["fibre"]]) for e in summary["fibres"]}) > 1:  # a mixture of lengths (free spheres,
            summary["fibre_lengths"] = length_class_summary(summary["fibres"], lengths)  # chains of one, aside)
    if r.series["suspension.csv"].rows:
        summary["suspension"] = series_summary(r.series["suspension.csv"].rows)
    if r.series["clusters.csv"].rows:
        summary["clusters"] = series_summary(r.series["clusters.csv"].rows)
    profile = wall_profile(scene, derived, velocity, float(sim.step_index), with_exact=sim.spheres is None)
    if profile:
        write_csv(run_dir.file("profile.csv"), profile)
        exact_key = next((k for k in profile[0] if k.endswith("_exact")), None)
        if exact_key:
            comp = exact_key[:3]
            err = max(abs(row[comp] - row[exact_key]) for row in profile)
            scale = max(abs(row[exact_key]) for row in profile)
            summary["profile_error"] = err / scale if scale > 0 else err
        if plot_profile(profile, run_dir.file("profile.png"), f"{scene.scene.name}, step {sim.step_index}"):
            summary["profile_figure"] = str(run_dir.file("profile.png"))
    record = r.record
    record["summary"] = summary
    write_json(run_dir.file("run.json"), record)

    name = f"{scene.scene.name}: " if batch > 1 else ""
    if status == "unstable":
        last_good = [row for row in rows if math.isfinite(float(row["mass"]))]
        say(f"{name}unstable at step {sim.step_index}, after {done} steps in {run_seconds:.1f} s; the last healthy "
            f"diagnostics were at step {int(float(last_good[-1]['step'])) if last_good else r.first_step} "
            f"(mass drift {summary['mass_drift']:.2e} up to there)")
    else:
        say(f"{name}{status}: {done} steps to step {sim.step_index} in {run_seconds:.1f} s ({summary['mlups']:.2f} "
            f"MLUPS, set-up {setup_seconds:.1f} s); mass drift {summary['mass_drift']:.2e}, max |u| = "
            f"{float(rows[-1]['max_speed']):.4g}")
    if "profile_error" in summary:
        say(
            f"  profile across the walls against the exact solution: max error {summary['profile_error']:.2e} "
            "of the peak"
        )
    if message:
        say(f"  {message}")
    if batch == 1:  # a batch says it once (warpfibre.sweep)
        say(f"  {describe_time_budget(budget)}")
    if out_cfg.render and status != "interrupted":  # (a stop asked for is not kept waiting for pictures)
        from ..io.render import render, rendering_works

        ok, reason = rendering_works()
        if ok:
            summary["pictures"] = [str(p) for p in render(run_dir.path, say=lambda *a: None)]
            record["results"] = list_results(record["results"], run_dir.path, summary["pictures"])
            say(f"  pictures in {run_dir.path}/render/: " + ", ".join(Path(p).name for p in summary["pictures"]))
        else:
            say(f"  no pictures: {reason}")
        write_json(run_dir.file("run.json"), record)
    if turbulence_summary:
        last = turbulence_rows[-1]
        say(f"  turbulence at step {int(last['step'])}: u' = {last['u_rms']:.4g} (target "
            f"{turbulence.rms_velocity:.4g}), "
            f"eps = {last['eps_gradient']:.3g} (target {turbulence.dissipation:.3g}), a/eta = "
            f"{last['radius_over_eta']:.3g}, Re_lambda = {last['reynolds_lambda']:.3g}, isotropy "
            f"{last['isotropy']:.3f}; turbulence.csv" + (", spectrum.csv/png" if "spectrum" in turbulence_summary
                                                         else ""))
    shown = 3  # fibre lines printed; run.json and fibres.csv hold every fibre
    for entry in summary.get("fibres", [])[:shown]:
        say(f"  fibre {entry['fibre']} at step {entry['step']}: psi-bar {entry['psi_mean_deg']:.2f} deg (psi_max "
            f"{entry['psi_max_deg']:.1f}; mean over the run {entry['psi_mean_deg_time_mean']:.2f}), F_j "
            f"{entry['joint_force_mean']:.4g}, T_j {entry['joint_torque_mean']:.4g}")
    if len(summary.get("fibres", [])) > shown:
        say(f"  ... and {len(summary['fibres']) - shown} more fibres (run.json, fibres.csv)")
    for c in summary.get("fibre_lengths", []):
        say(f"  fibres of {c['spheres']} spheres ({c['fibres']}), run means: psi-bar {c['psi_mean_deg']:.2f} deg, "
            f"F_j {c['joint_force_mean']:.4g}, T_j {c['joint_torque_mean']:.4g}")
    written = [name for name in ("run.json", "checkpoint.h5", *SERIES, "profile.csv", "profile.png", "turbulence.png",
                                 "spectrum.csv", "spectrum.png") if run_dir.file(name).is_file()]
    if (run_dir.file("snapshots") / "series.xdmf").is_file():
        written.append("snapshots/ (HDF5 + series.xdmf for ParaView)")
    say(f"  results in {run_dir.path}/: " + ", ".join(written))
    return summary


def exit_status(summaries: list[dict]) -> int:
    """The command's exit status for these scenes: 128 + the signal for a run stopped by one (130 for SIGINT, 143 for
    SIGTERM), 3 when one went unstable, else 0."""
    signals = [s["signal"] for s in summaries if s.get("status") == "interrupted" and s.get("signal")]
    if signals:
        return 128 + int(signals[0])
    return 3 if any(s.get("status") == "unstable" for s in summaries) else 0


def mass_drift(rows: list[dict]) -> float:
    """The relative change of the fluid mass from the first row of the time series to its last finite one (a run
    that went unstable writes nan once nodes are non-finite)."""
    masses = [float(row["mass"]) for row in rows if math.isfinite(float(row["mass"]))]
    return masses[-1] / masses[0] - 1.0 if masses else math.nan
