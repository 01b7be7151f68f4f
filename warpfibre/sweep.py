"""`warpfibre sweep`: every combination of varied scene keys, each run as a solo run would be, and one summary table.

A sweep is a scene file and one or more `--vary KEY=V1,V2,...` (values are TOML, as for --set). Every combination
is validated and derived before the first one runs, so a bad value stops the sweep before anything is written.
Each scene writes its own run folder, OUT/<combination>/ (run.json, time series, snapshots, checkpoint), and the
sweep writes OUT/sweep.csv and OUT/sweep.json with the varied values and each scene's summary numbers.
`--resume` skips the scenes whose run finished and continues a stopped one from its checkpoint.

The scenes run one after the other. Running scenes that differ only in run-time numbers as one batched simulation
(the kernels already take per-scene parameter arrays) is the next step (issue #8); this module is the driver it
will plug into.
"""

from __future__ import annotations

import itertools
import json
import re
import time
from dataclasses import dataclass
from pathlib import Path

from .scene import Scene, SceneError, load_scene, parse_override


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


def plan(scene_path: str | Path, vary: list[str], overrides: tuple[str, ...] = ()) -> list[SweepPoint]:
    """Every combination of the varied values, validated and derived (SceneError on the first bad one)."""
    from .derive import derive

    axes = [parse_vary(v) for v in vary]
    keys = [k for k, _ in axes]
    if len(set(keys)) != len(keys):
        raise SceneError("--vary", ", ".join(keys), keys, "each key varied once")
    points = []
    for combination in itertools.product(*[values for _, values in axes]):
        varied = tuple(f"{k}={v}" for k, v in zip(keys, combination, strict=True))
        scene = load_scene(scene_path, list(overrides) + list(varied))
        points.append(SweepPoint(varied, point_name(varied), scene, derive(scene)))
    return points


def _finished(folder: Path) -> bool:
    record = folder / "run.json"
    if not record.exists():
        return False
    summary = json.loads(record.read_text()).get("summary") or {}
    return summary.get("status") == "finished"


def summary_row(point: SweepPoint, summary: dict, seconds: float) -> dict:
    """The sweep table's row of one scene: the varied values, then what its run reports."""
    row = {text.partition("=")[0]: text.partition("=")[2] for text in point.overrides}
    final = summary.get("final", {})
    row.update({"folder": point.name, "status": summary.get("status", ""), "steps": summary.get("steps", 0),
                "wall_seconds": seconds, "mlups": summary.get("mlups", 0.0),
                "kinetic_energy": final.get("kinetic_energy", ""), "max_speed": final.get("max_speed", ""),
                "mass_drift": summary.get("mass_drift", "")})
    return row


def run_sweep(points: list[SweepPoint], device: str, out: Path, resume: bool = False, say=print) -> list[dict]:
    """Run the points one after the other into out/<name>/; write out/sweep.csv and out/sweep.json."""
    from .output import write_csv, write_json
    from .runner import run_scene

    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for i, point in enumerate(points):
        folder = out / point.name
        label = f"[{i + 1}/{len(points)}] {point.name}"
        start = time.perf_counter()
        if resume and _finished(folder):
            say(f"{label}: finished before, kept")
            summary = json.loads((folder / "run.json").read_text())["summary"]
        else:
            again = resume and (folder / "checkpoint.h5").exists()
            say(f"{label}: {'continuing from its checkpoint' if again else 'running'}")
            summary = run_scene(point.scene, point.derived, device, folder, quiet=True, resume=again)
            say(f"{label}: {summary['status']} at step {summary['steps']} in {time.perf_counter() - start:.1f} s"
                + (f" ({summary['message']})" if summary.get("message") else ""))
        rows.append(summary_row(point, summary, time.perf_counter() - start))
        write_csv(out / "sweep.csv", rows)  # after every scene, so a stopped sweep keeps its table
    write_json(out / "sweep.json", {"device": device, "scenes": rows})
    return rows
