"""`warpfibre sweep`: every combination of varied scene keys, each run as a solo run would be, and one summary table.

A sweep is a scene file and one or more `--vary KEY=V1,V2,...` (values are TOML, as for --set). Every combination
is validated and derived before the first one runs, so a bad value stops the sweep before anything is written.
Each scene writes its own run folder, OUT/<combination>/ (run.json, time series, snapshots, checkpoint), and the
sweep writes OUT/sweep.csv and OUT/sweep.json with the varied values and each scene's summary numbers.
`--resume` skips the scenes whose run finished and continues a stopped one from its checkpoint.

Scenes that differ only in run-time numbers (warpfibre.batch says which) run together as one batched simulation:
one set of kernel launches per step for all of them. Scenes that differ in structure run in separate groups, one
group after the other; within a group, batches of `--batch B` scenes, or as many as the device memory holds. Inside
a batch every scene gets the largest particle sub-step count any of them needs (batch.harmonise_substeps); its
run.json records that count. `--batch 1` runs the scenes one after the other, each with its own count.
"""

from __future__ import annotations

import itertools
import json
import re
import time
from dataclasses import dataclass
from pathlib import Path

from ..core.execution import Execution, as_execution
from ..setup.scene import Scene, SceneError, load_scene, parse_override


@dataclass(frozen=True)
class SweepPoint:
    """One combination: its overrides (section.key=value), folder name, validated scene and derived values."""

    overrides: tuple[str, ...]
    name: str
    scene: Scene
    derived: object


def split_values(text: str) -> list[str]:
    """Split `V1,V2,...` at top-level commas (a value may be a TOML list such as [32,32,32])."""
    values, depth, current = [], 0, ""
    for char in text:
        depth += char in "[{"
        depth -= char in "]}"
        if char == "," and depth == 0:
            values.append(current.strip())
            current = ""
        else:
            current += char
    values.append(current.strip())
    return [v for v in values if v]


def parse_vary(text: str) -> tuple[str, list[str]]:
    """`section.key=V1,V2` -> (section.key, [V1, V2]); refuses a malformed option with a clear message."""
    key, sep, raw = text.partition("=")
    values = split_values(raw) if sep else []
    if not key.strip() or len(key.strip().split(".")) != 2 or not values:
        raise SceneError("--vary", text, text, "the form section.key=V1,V2,... e.g. fibres.stiffness_star=0,1.78")
    for value in values:
        parse_override(f"{key.strip()}={value}")
    return key.strip(), values


def point_name(overrides: tuple[str, ...]) -> str:
    """A folder name for a combination: key-value pairs joined by '_', characters outside [A-Za-z0-9.-] dropped."""
    parts = []
    for text in overrides:
        key, _, value = text.partition("=")
        parts.append(re.sub(r"[^A-Za-z0-9.\-]", "", f"{key.split('.')[-1]}-{value}"))
    return "_".join(parts) or "base"


def plan(scene_path: str | Path, vary: list[str], overrides: tuple[str, ...] = (),
         unset: tuple[str, ...] = ()) -> list[SweepPoint]:
    """Every combination of the varied values, validated and derived (SceneError on the first bad one); unset: keys
    of the scene file dropped first (warpfibre.setup.scene.remove_keys); a start checkpoint (initial.file) is checked
    too."""
    from ..io.checkpoint import check_start_file
    from ..setup.derive import derive

    axes = [parse_vary(v) for v in vary]
    keys = [k for k, _ in axes]
    if len(set(keys)) != len(keys):
        raise SceneError("--vary", ", ".join(keys), keys, "each key varied once")
    points = []
    for combination in itertools.product(*[values for _, values in axes]):
        varied = tuple(f"{k}={v}" for k, v in zip(keys, combination, strict=True))
        scene = load_scene(scene_path, list(overrides), varied=varied, unset=unset)
        check_start_file(scene)
        points.append(SweepPoint(varied, point_name(varied), scene, derive(scene)))
    return points


def finished(folder: Path, steps: int | None = None) -> bool:
    """Whether the run folder holds a finished run (of `steps` steps, when given)."""
    record = folder / "run.json"
    if not record.exists():
        return False
    summary = json.loads(record.read_text()).get("summary") or {}
    return summary.get("status") == "finished" and (steps is None or summary.get("steps") == steps)


def kept_summary(folder: Path) -> dict:
    """The summary of a finished run kept by --resume, with its fibre results made from fibres.csv where the run
    was written before run.json held them."""
    from .runner import fibre_summary, read_rows

    summary = json.loads((folder / "run.json").read_text())["summary"]
    if "fibres" not in summary and (folder / "fibres.csv").exists():
        rows = read_rows(folder / "fibres.csv")
        if rows:
            summary["fibres"] = fibre_summary(rows)
    return summary


def kept_seconds(summary: dict) -> float:
    """The wall time of a kept run (seconds), from its run.json summary: its set-up, stepping and final writes
    (setup_seconds + run_seconds + finish_seconds; for a run resumed, those of its last part). A run in a batch
    shares its batch's set-up and stepping, as the row of a fresh batch shows the batch's wall time."""
    return float(sum(summary.get(k) or 0.0 for k in ("setup_seconds", "run_seconds", "finish_seconds")))


def check_resumable(point: SweepPoint, folder: Path) -> None:
    """Refuse --resume for a folder that holds a run of a different scene (other sizes, durations or options):
    keeping or continuing it would mix two sweeps' results."""
    record = folder / "run.json"
    if not record.exists():
        return
    held = json.loads(record.read_text()).get("scene") or {}
    wanted = json.loads(json.dumps(point.scene.to_dict()))  # as run.json stores it (tuples as lists)
    differing = []
    for section in sorted(set(held) | set(wanted)):
        a, b = held.get(section), wanted.get(section)
        if a == b:
            continue
        if isinstance(a, dict) and isinstance(b, dict):
            differing += [f"{section}.{k}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
        else:
            differing.append(section)
    if differing:
        raise SceneError("--resume", str(folder), differing[:4], "the folder holds a run with other values of these "
                         "keys; use a new --out, or leave out --resume to run again")


def summary_row(point: SweepPoint, summary: dict, seconds: float) -> dict:
    """The sweep table's row of one scene: the varied values, then what its run reports."""
    row = {text.partition("=")[0]: text.partition("=")[2] for text in point.overrides}
    final = summary.get("final", {})
    row.update({"folder": point.name, "status": summary.get("status", ""), "steps": summary.get("steps", 0),
                "batch": summary.get("batch", 1), "wall_seconds": seconds, "mlups": summary.get("mlups", 0.0),
                "kinetic_energy": final.get("kinetic_energy", ""), "max_speed": final.get("max_speed", ""),
                "mass_drift": summary.get("mass_drift", ""), "signal": summary.get("signal") or ""})
    fibres = summary.get("fibres") or []
    for name in ("psi_mean_deg", "joint_force_mean", "joint_torque_mean"):  # over the run, averaged over fibres
        values = [entry[f"{name}_time_mean"] for entry in fibres]
        row[f"{name}_time_mean"] = sum(values) / len(values) if values else ""
    return row


def batches(points: list[SweepPoint], device: str, batch: int | None = None, out: Path | None = None,
            resume: bool = False, skip: set[str] | frozenset = frozenset()) -> list[list[SweepPoint]]:
    """The points as batches to run: grouped by structure, at most `batch` scenes each (None: as many as fit the
    device's memory). Unless batch = 1, every scene of a structure group gets the group's largest sub-step count
    (points re-derived), decided over all the sweep's points, so it does not depend on which scenes share a batch or
    have finished (skip: names left out of the batches, e.g. finished before). Resumed scenes batch only with scenes
    that continue from the same checkpoint step."""
    import dataclasses

    from ..setup.batch import batch_size, group, harmonise_substeps
    from ..setup.derive import derive

    def start_step(point: SweepPoint) -> int:
        path = out / point.name / "checkpoint.h5" if out is not None else None
        if not (resume and path is not None and path.exists()):
            return 0
        import h5py

        with h5py.File(path, "r") as h5:
            return int(h5.attrs["step"])

    out_batches = []
    for indices in group([p.scene for p in points], [p.derived for p in points], substeps=batch == 1):
        members = [points[i] for i in indices]
        if batch != 1 and len(members) > 1:
            scenes = harmonise_substeps([p.scene for p in members])
            members = [p if s is p.scene else dataclasses.replace(p, scene=s, derived=derive(s))
                       for p, s in zip(members, scenes, strict=True)]
        members = [p for p in members if p.name not in skip]
        if not members:
            continue
        size = batch or batch_size(members[0].scene, device, len(members))
        by_step: dict[int, list[SweepPoint]] = {}
        for p in members:
            by_step.setdefault(start_step(p), []).append(p)
        for same in by_step.values():
            out_batches += [same[k : k + size] for k in range(0, len(same), size)]
    return out_batches


def run_sweep(points: list[SweepPoint], execution: Execution | str, out: Path, resume: bool = False,
              batch: int | None = None, say=print, progress: bool = True, run_plan=None) -> list[dict]:
    """Run the points into out/<name>/, batched (see batches), with warpfibre.execution.Execution `execution` (or a
    device alias); write out/sweep.csv and out/sweep.json (rows in the order of the points). progress: a progress
    line per batch (every 10 s off a terminal). run_plan: run the batches elsewhere instead, run_plan(batches,
    points, execution, out, rows, say) -> the table (apps.cluster.run_plan: as tasks on a Dask cluster)."""
    from ..io.output import write_csv, write_json
    from .runner import describe_time_budget, run_scenes

    execution = as_execution(execution)
    device = execution.device

    out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, dict] = {}
    order = [p.name for p in points]
    if resume:  # the scenes as they run (sub-steps harmonised) must be the scenes the folders hold
        for point in (p for chunk in batches(points, device, batch, out, resume) for p in chunk):
            check_resumable(point, out / point.name)
    for point in points:
        if resume and finished(out / point.name):
            say(f"{point.name}: finished before, kept")
            summary = kept_summary(out / point.name)
            rows[point.name] = summary_row(point, summary, kept_seconds(summary))
    plan_ = batches(points, device, batch, out, resume, skip=set(rows))
    if run_plan is not None:
        return run_plan(plan_, points, execution, out, rows, say)
    for k, chunk in enumerate(plan_):
        names = ", ".join(p.name for p in chunk)
        again = [resume and (out / p.name / "checkpoint.h5").exists() for p in chunk]
        say(f"[batch {k + 1}/{len(plan_)}] {len(chunk)} scene{'s' if len(chunk) > 1 else ''}: {names}"
            + (" (continuing from their checkpoints)" if any(again) else ""))
        start = time.perf_counter()
        summaries = run_scenes([(p.scene, p.derived, out / p.name) for p in chunk], execution, quiet=True,
                               resume=again, progress=progress)
        seconds = time.perf_counter() - start
        for p, summary in zip(chunk, summaries, strict=True):
            say(f"  {p.name}: {summary['status']} at step {summary['steps']}"
                + (f" ({summary['message']})" if summary.get("message") else ""))
            rows[p.name] = summary_row(p, summary, seconds)
        say(f"  batch done in {seconds:.1f} s; {describe_time_budget(summaries[0]['time_budget_seconds'])}")
        write_csv(out / "sweep.csv", [rows[n] for n in order if n in rows])  # a stopped sweep keeps its table
        if any(summary["status"] == "interrupted" for summary in summaries):
            say(f"sweep stopped: {len(rows)} of {len(points)} scenes ran; warpfibre sweep ... --resume with the same "
                "--vary and --out continues it")
            break
    table = [rows[n] for n in order if n in rows]
    write_csv(out / "sweep.csv", table)
    write_json(out / "sweep.json", {"device": device, "scenes": table})
    return table
