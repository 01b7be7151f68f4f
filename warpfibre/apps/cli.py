"""Command line: warpfibre run | sweep | study | bench | validate | render | info.

Bad input is refused before anything runs or is written: one line on stderr naming the file, the
key, the value and what is allowed, and exit status 2. A run that goes unstable exits with 3.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from ..setup.scene import STORAGE_CHOICES, SceneError

EXIT_BAD_INPUT = 2
EXIT_UNSTABLE = 3


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="warpfibre",
        description="Fully resolved flexible fibres in liquid flow "
        "(lattice Boltzmann + immersed boundaries, NVIDIA Warp).",
    )
    from .. import __version__

    parser.add_argument("--version", action="version", version=f"warpfibre {__version__}",
                        help="print the version and exit")
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run a scene")
    run.add_argument("scene", nargs="?", default=None, help="TOML scene file (see scenarios/); not with --resume")
    run.add_argument(
        "--resume",
        default=None,
        metavar="DIR",
        help="continue the run in DIR from its checkpoint, to --steps N steps in total",
    )
    _add_execution(run)
    run.add_argument("--steps", type=int, default=None, help="override run.steps")
    run.add_argument("--out", default=None, help="output folder (default: runs/<scene name>)")
    run.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scene key, e.g. --set fluid.tau=0.8 --set domain.shape=[32,32,32]",
    )
    run.add_argument("--unset", action="append", default=[], metavar="KEY",
                     help="drop a key (or section) the scene file gives, so another can take its place, e.g. "
                          "--unset fluid.tau --set fluid.viscosity=0.05")
    run.add_argument("--quiet", action="store_true", help="print nothing but errors")

    sweep = sub.add_parser("sweep", help="run every combination of varied scene keys, each in its own folder")
    sweep.add_argument("scene", help="TOML scene file")
    sweep.add_argument("--vary", action="append", default=[], metavar="KEY=V1,V2,...",
                       help="a key and its values (TOML), e.g. fibres.stiffness_star=0,1.78,14.2; repeat for more")
    sweep.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                       help="an override for every scene of the sweep")
    sweep.add_argument("--unset", action="append", default=[], metavar="KEY",
                       help="drop a key (or section) the scene file gives, e.g. --unset fluid.tau to vary "
                            "fluid.viscosity")
    _add_execution(sweep)
    sweep.add_argument("--out", default=None, help="output folder (default: runs/<scene name>-sweep)")
    sweep.add_argument("--resume", action="store_true", help="keep finished scenes, continue stopped ones")
    sweep.add_argument("--cluster", default=None, metavar="local:N|tcp://HOST:PORT|slurm[:JOBS]",
                       help="run the batches as tasks on a Dask cluster: N local worker processes, a running "
                       "scheduler, or JOBS SLURM batch jobs (pip install \"warpfibre[cluster]\")")
    sweep.add_argument("--cluster-config", default=None, metavar="FILE",
                       help="with --cluster slurm: a TOML file whose [cluster] table gives queue, account, walltime, "
                       "memory, cores, gpus, workers, job_extra")
    sweep.add_argument("--batch", type=int, default=None, metavar="B",
                       help="scenes per batched simulation (default: as many as the device memory holds; 1: one "
                            "after the other)")

    study = sub.add_parser("study", help="the paper's fibre-in-turbulence stiffness study (spin-up, batched sweep, "
                           "figures)")
    study.add_argument("--quick", action="store_true", help="a reduced version for the CPU (40^3, a = 3), minutes")
    _add_execution(study)
    study.add_argument("--out", default=None, help="output folder (default: runs/study or runs/study-quick)")
    study.add_argument("--batch", type=int, default=None, metavar="B", help="scenes per batch (default: all five)")
    study.add_argument("--resume", action="store_true", help="keep finished cases, continue stopped ones")
    study.add_argument("--cluster", default=None, metavar="local:N|tcp://HOST:PORT|slurm[:JOBS]",
                       help="run the cases' batches as tasks on a Dask cluster (as warpfibre sweep --cluster)")
    study.add_argument("--cluster-config", default=None, metavar="FILE",
                       help="with --cluster slurm: the [cluster] table's TOML file (as warpfibre sweep)")
    study.add_argument("--storage", default="fp32", choices=list(STORAGE_CHOICES),
                       help="fluid.storage of every scene of the study (default fp32)")
    study.add_argument("--sample", type=float, default=None, metavar="T_L",
                       help="large-eddy times per case after the release (default: 40; --quick 14)")
    study.add_argument("--spinup", type=float, default=None, metavar="T_L",
                       help="large-eddy times of turbulence before the fibres are released (default: 10; --quick 6)")

    bench = sub.add_parser("bench", help="measure speed against the copy-bandwidth roofline")
    bench.add_argument(
        "what",
        choices=["lbm", "spheres", "fibres", "turbulence", "batch", "suspension"],
        help="what to benchmark: the fluid kernel, "
        "the immersed-boundary stage of spheres against it, whole fibre steps (device and host "
        "joint solve), linear forcing and the turbulence statistics against the bare fluid step, a batch of "
        "scenes, or a fibre suspension in turbulence (suspension_turbulence.toml; --count fibres, default 256 on a "
        "GPU at 256^3, 16 on the CPU at 64^3)",
    )
    bench.add_argument(
        "--sizes", default=None, help="cubic sizes, e.g. 128,256 (default: 128,256 on a GPU, 32,64 on the CPU)"
    )
    bench.add_argument("--device", default=None)
    bench.add_argument("--storage", default="fp32",
                       help="bench lbm: population storages, comma-separated, or all (fp32,fp16s,fp16c; default "
                            "fp32); the 16-bit rows also as a ratio to float32")
    bench.add_argument("--seconds", type=float, default=1.0, help="timing length per case")
    bench.add_argument(
        "--count",
        default=None,
        help="spheres (bench spheres, default 6), fibre counts (bench fibres, default 1,10,100) or scenes "
        "(bench batch, default 4)",
    )
    bench.add_argument("--radius", type=float, default=None,
                       help="sphere radius (default 6; bench suspension on the CPU: 3, so its 16 fibres fit 64^3)")
    bench.add_argument("--bending-stiffness", type=float, default=100.0,
                       help="bending stiffness gamma of the fibres (bench fibres, lattice units; default 100: 3 "
                            "sub-steps at a = 6; the study's stiffest bending fibre is 7.4: 1 sub-step)")
    bench.add_argument("--out", default="runs/bench", help="folder for the JSON result")

    render = sub.add_parser("render", help="pictures of a snapshot or of a run's latest snapshot (PyVista, off-screen)")
    render.add_argument("path", help="a snapshot_*.h5 file or a run folder")
    render.add_argument("--out", default=None, help="a folder (default: RUN/render/), or NAME.png for "
                        "NAME-section.png, NAME-fibres.png and NAME-series.png")

    validate = sub.add_parser("validate", help="physics cases against analytical and published values")
    validate.add_argument("suite", choices=["sphere", "doublet", "contacts", "turbulence", "stability", "walls",
                                                   "suspension"],
                          help="which validation table")
    validate.add_argument("--quick", action="store_true", help="small sizes on the CPU, looser stated tolerances")
    validate.add_argument("--storage", default="fp32", choices=list(STORAGE_CHOICES),
                          help="fluid.storage of every case (default fp32): the table along the precision axis")
    validate.add_argument("--device", default=None)
    validate.add_argument("--out", default="runs/validate", help="folder for the JSON table")

    info = sub.add_parser("info", help="versions, devices, kernel cache, scene keys")
    info.add_argument("--keys", action="store_true", help="list every scene key with its default and meaning")
    return parser


def _add_execution(command) -> None:
    """The options of warpfibre.execution.Execution: how a run executes, never what it computes."""
    from ..core.execution import JOINT_SOLVES, SCHEDULES

    command.add_argument("--device", default=None, help="cpu or cuda:0 (default: cuda:0 where there is one, else cpu)")
    command.add_argument("--joint-solve", default="auto", choices=JOINT_SOLVES,
                         help="where the fibre joint solve runs: device (a Warp kernel inside the captured step), "
                              "host (the NumPy reference; one copy each way per step) or auto (device on a GPU, "
                              "host on the CPU)")
    command.add_argument("--schedule", default="auto", choices=SCHEDULES,
                         help="serial (one stream), split (the IB work beside the far fluid nodes, warpfibre.near) or "
                              "auto (split on a GPU where the spheres' bricks hold at most half the nodes)")


def _execution(args):
    """(the warpfibre.execution.Execution of the options, None), or (None, the exit status after the message)."""
    from ..core.execution import Execution

    device, failed = _device(args.device)
    if failed is not None:
        return None, failed
    return Execution(device=device, joint_solve=args.joint_solve, schedule=args.schedule), None


def _device(name: str | None) -> tuple[str | None, int | None]:
    """(the Warp device for --device, None), or (None, the exit status after the message) when it is refused."""
    from ..runtime import resolve_device

    try:
        return resolve_device(name), None
    except ValueError as error:
        return None, _fail(str(error))


def _fail(message: str, code: int = EXIT_BAD_INPUT) -> int:
    print(f"warpfibre: {message}", file=sys.stderr)
    return code


def _folder_refused(option: str, path: str | Path, default: bool = False) -> int | None:
    """The exit status after the message when the folder a command writes into cannot be made or written
    (warpfibre.output.folder_problem), else None; checked before anything is made there. default: the folder is the
    command's default, not given."""
    from ..io.output import folder_problem

    problem = folder_problem(path)
    if problem is None:
        return None
    given = f"the output folder {str(path)!r} (the default; give --out)" if default else f"{option} {str(path)!r}"
    return _fail(f"{given} is refused: must be a folder that can be made and written: {problem}")


def _memory_refused(scenes, device: str) -> int | None:
    """The exit status after the message when a scene does not fit the device's memory (warpfibre.batch.check_memory),
    else None; checked before anything is allocated or written."""
    from ..setup.batch import check_memory

    try:
        for scene in scenes:
            check_memory(scene, device)
    except SceneError as error:
        return _fail(str(error))
    return None


def cmd_run(args) -> int:
    from ..io.checkpoint import check_start_file
    from ..setup.derive import derive
    from ..setup.scene import load_scene

    if (args.scene is None) == (args.resume is None):
        return _fail("give a scene file, or --resume DIR to continue a run (not both)")
    try:
        if args.resume:
            scene = _resumed_scene(args)
            if isinstance(scene, int):
                return scene
        else:
            scene = load_scene(args.scene, list(args.overrides), steps=args.steps, unset=args.unset)
            check_start_file(scene)  # (run_scenes checks it again: for callers of the Python API)
    except SceneError as error:
        return _fail(str(error))
    out = Path(args.resume) if args.resume else (Path(args.out) if args.out else Path("runs") / scene.scene.name)
    refused = _folder_refused("--resume" if args.resume else "--out", out, default=not (args.resume or args.out))
    if refused is not None:
        return refused
    execution, failed = _execution(args)
    if failed is not None:
        return failed
    refused = _memory_refused([scene], execution.device)  # before derive: a layout of 10^5 spheres takes a while
    if refused is not None:
        return refused
    try:
        derived = derive(scene)
    except SceneError as error:
        return _fail(str(error))
    from ..io.checkpoint import CheckpointError
    from ..runtime import release_notices
    from .runner import exit_status, run_scene

    release_notices(show=not args.quiet)  # the input is taken: Warp's start-up notice, if any, may show now
    try:  # refused before the run takes its folder (runner.check_output_folder)
        summary = run_scene(scene, derived, execution, out, quiet=args.quiet, resume=bool(args.resume))
    except (SceneError, CheckpointError) as error:  # (a checkpoint that changed since it was checked)
        return _fail(str(error))
    return exit_status([summary])


#: scene sections that --set may change on --resume: how long the run goes and what it writes, not its state
RESUME_SECTIONS = ("run", "output")


def _finished(folder: Path) -> bool:
    """Whether the run folder's run.json holds the summary of a run that ended (finished, unstable or stopped)."""
    try:
        return "summary" in json.loads((folder / "run.json").read_text())
    except (OSError, ValueError):
        return False


def _resumed_scene(args):
    """The scene stored in --resume DIR's checkpoint with run.steps from --steps, or the exit status after the
    message when the folder, --set or --steps is refused."""
    from ..io.checkpoint import NAME, CheckpointError, check_checkpoint, read_scene_data
    from ..setup.scene import apply_overrides, scene_from_dict

    folder = Path(args.resume)
    if not (folder / NAME).is_file():
        return _fail(f"--resume {args.resume!r} is refused: it holds no {NAME} (a run folder of warpfibre run)")
    state_keys = [o for o in args.overrides if o.partition(".")[0].strip() not in RESUME_SECTIONS]
    if state_keys or args.unset:
        given = " ".join([*(f"--set {o}" for o in state_keys), *(f"--unset {u}" for u in args.unset)])
        return _fail(f"{given} is refused with --resume: a resumed run continues the scene stored in its checkpoint; "
                     f"only [{'] and ['.join(RESUME_SECTIONS)}] keys may change (for a changed scene, start a new run "
                     f"from its fluid: --set initial.kind=checkpoint --set initial.file={args.resume} --out NEWDIR; "
                     "the particles then start from the scene)")
    try:
        data, step = read_scene_data(folder)
    except CheckpointError as error:
        return _fail(f"--resume {args.resume!r} is refused: {error}")
    data = apply_overrides(data, args.overrides)
    steps = args.steps if args.steps is not None else int(data.get("run", {}).get("steps", 0))
    given = f"--steps {args.steps}" if args.steps is not None else f"run.steps = {steps}" + (
        "" if any(o.strip().startswith("run.steps") for o in args.overrides) else " (the stored scene's)")
    # (a run stopped after its last checkpoint but before its summary, at its final step, resumes to write its results)
    if steps < step or (steps == step and _finished(folder)):
        return _fail(f"{given} is refused: the run in {args.resume} is at step {step} already; give --steps N with N "
                     f"> {step} steps in total")
    source = f"{folder / NAME}" + (" with --set " + " ".join(args.overrides) if args.overrides else "") + f" ({given})"
    # (the start checkpoint, initial.file, was read at step 0; the run's own checkpoint replaces it: not checked again)
    scene = scene_from_dict(apply_overrides(data, [f"run.steps={steps}"]), source)
    try:  # the state itself, before the run takes the folder: a broken file is named, not a failure later
        check_checkpoint(folder / NAME, scene.domain.shape)
    except CheckpointError as error:
        return _fail(f"--resume {args.resume!r} is refused: {error}")
    return scene


def _cluster_spec(args):
    """(the ClusterSpec of --cluster or None, None), or (None, the exit status of a refused value)."""
    if not args.cluster:
        if args.cluster_config:
            return None, _fail(f"--cluster-config {args.cluster_config!r} is refused without --cluster slurm")
        return None, None
    from .cluster import ClusterError, parse_cluster

    try:
        return parse_cluster(args.cluster, args.cluster_config), None
    except ClusterError as error:
        return None, _fail(str(error))


def cmd_sweep(args) -> int:
    from .sweep import plan, run_sweep

    if not args.vary:
        return _fail("give at least one --vary KEY=V1,V2,... (e.g. --vary fluid.tau=0.6,0.8)")
    try:
        points = plan(args.scene, args.vary, tuple(args.overrides), tuple(args.unset))
    except SceneError as error:
        return _fail(str(error))
    execution, failed = _execution(args)
    if failed is not None:
        return failed
    spec, failed = _cluster_spec(args)
    if failed is not None:
        return failed
    out = Path(args.out) if args.out else Path("runs") / f"{points[0].scene.scene.name}-sweep"
    refused = (_folder_refused("--out", out, default=not args.out)
               or _memory_refused([p.scene for p in points], execution.device))
    if refused is not None:
        return refused
    from ..runtime import release_notices

    release_notices()
    how = "one after the other" if args.batch == 1 else (f"in batches of up to {args.batch}" if args.batch else
                                                           "batched as the device memory allows")
    print(f"sweep of {len(points)} scenes on {execution.device} into {out}/ ({how})")
    from .cluster import ClusterError, plan_runner

    try:
        with plan_runner(spec) as on_cluster:
            rows = run_sweep(points, execution, out, resume=args.resume, batch=args.batch, run_plan=on_cluster)
    except (SceneError, ClusterError) as error:
        return _fail(str(error))
    unstable = [r["folder"] for r in rows if r["status"] != "finished"]
    print(f"{len(rows) - len(unstable)} of {len(points)} scenes finished; table: {out}/sweep.csv"
          + (f"; not finished: {', '.join(unstable)}" if unstable else ""))
    from .runner import exit_status

    return exit_status(rows)


def cmd_study(args) -> int:
    import dataclasses

    from .study import FULL, QUICK, run_study

    execution, failed = _execution(args)
    if failed is not None:
        return failed
    size = QUICK if args.quick else FULL
    for key in ("sample", "spinup"):
        value = getattr(args, key)
        if value is not None:
            if not value > 0:
                return _fail(f"--{key} = {value}: must be a positive number of large-eddy times")
            size = dataclasses.replace(size, **{key: value})
    size = dataclasses.replace(size, storage=args.storage)
    if size.sample <= size.release:
        return _fail(f"--sample = {size.sample:g}: must exceed the {size.release:g} T_L of release transient")
    spec, failed = _cluster_spec(args)
    if failed is not None:
        return failed
    out = Path(args.out) if args.out else Path("runs") / ("study-quick" if args.quick else "study")
    refused = _folder_refused("--out", out, default=not args.out)
    if refused is not None:
        return refused
    from ..runtime import release_notices
    from .cluster import ClusterError, plan_runner

    release_notices()
    try:
        with plan_runner(spec) as on_cluster:
            results = run_study(size, execution, out, batch=args.batch, resume=args.resume, run_plan=on_cluster)
    except (SceneError, RuntimeError, ClusterError) as error:
        return _fail(str(error))
    from .runner import exit_status

    return exit_status(results["sweep"])


def cmd_bench(args) -> int:
    from ..runtime import resolve_device

    try:
        device = resolve_device(args.device)
        sizes = [int(s) for s in args.sizes.split(",")] if args.sizes else None
    except ValueError as error:
        return _fail(
            str(error)
            if "device" in str(error)
            else f"--sizes {args.sizes!r} is refused: must be comma-separated integers, e.g. 128,256"
        )
    from ..io.output import write_json
    from ..runtime import release_notices
    from .bench import bench_batch, bench_fibres, bench_lbm, bench_spheres, bench_suspension, bench_turbulence

    if sizes is None:
        sizes = (
            ([128, 256] if device.startswith("cuda") else [32, 64])
            if args.what == "lbm"
            else ([256] if device.startswith("cuda") else [64]) if args.what == "suspension"
            else ([128] if device.startswith("cuda") else [48])
        )
    if any(n < 4 for n in sizes):
        return _fail(f"--sizes {args.sizes!r} is refused: each size must be >= 4")
    refused = _folder_refused("--out", args.out)
    if refused is not None:
        return refused
    try:
        default = {"spheres": "6", "batch": "4", "suspension": "256" if device.startswith("cuda") else "16"}
        counts = [int(c) for c in (args.count or default.get(args.what, "1,10,100")).split(",")]
    except ValueError:
        counts = []
    if not counts or min(counts) < 1:
        return _fail(f"--count {args.count!r} is refused: must be a positive integer or comma-separated positive "
                     "integers")
    if not (args.seconds > 0.0 and math.isfinite(args.seconds)):
        return _fail(f"--seconds {args.seconds!r} is refused: must be a positive number of seconds per case")
    if args.radius is None:
        args.radius = 3.0 if args.what == "suspension" and not device.startswith("cuda") else 6.0
    if not (args.radius > 0.0 and math.isfinite(args.radius)):
        return _fail(f"--radius {args.radius!r} is refused: must be a positive sphere radius (lattice spacings)")
    storages = list(STORAGE_CHOICES) if args.storage == "all" else [s.strip() for s in args.storage.split(",")]
    wrong = [s for s in storages if s not in STORAGE_CHOICES]
    if wrong or not storages:
        return _fail(f"--storage {args.storage!r} is refused: must be comma-separated storages of "
                     f"{', '.join(STORAGE_CHOICES)}, or all")
    if "fp32" in storages:  # the float32 rows first: the 16-bit rows are given as a ratio to them
        storages.remove("fp32")
        storages.insert(0, "fp32")
    release_notices()
    if args.what == "lbm":
        result = bench_lbm(device, sizes, seconds=args.seconds, storages=storages)
    elif args.what == "spheres":
        try:
            result = bench_spheres(device, sizes[0], counts[0], args.radius, seconds=args.seconds)
        except SceneError as error:
            return _fail(str(error))
    elif args.what == "turbulence":
        result = bench_turbulence(device, sizes[0], seconds=args.seconds)
    elif args.what == "suspension":
        try:
            result = bench_suspension(device, sizes[0], counts[0], args.radius, seconds=args.seconds)
        except SceneError as error:
            return _fail(str(error))
    elif args.what == "batch":
        try:
            result = bench_batch(device, sizes[0], counts[0], args.radius, seconds=args.seconds)
        except SceneError as error:
            return _fail(str(error))
    else:
        if not (args.bending_stiffness >= 0.0 and math.isfinite(args.bending_stiffness)):
            return _fail(f"--bending-stiffness {args.bending_stiffness!r} is refused: must be a finite number >= 0")
        result = bench_fibres(device, sizes[0], counts, radius=args.radius, seconds=args.seconds,
                              bending_stiffness=args.bending_stiffness)
    result["date"] = time.strftime("%Y-%m-%d %H:%M:%S")
    from ..runtime import versions

    result["versions"] = versions()
    path = Path(args.out) / f"bench-{args.what}.json"
    write_json(path, result)
    print(f"wrote {path}")
    return 0


def cmd_validate(args) -> int:
    device, failed = _device(args.device)
    if failed is not None:
        return failed
    refused = _folder_refused("--out", args.out)
    if refused is not None:
        return refused
    from ..io.output import write_json
    from ..runtime import device_description, release_notices, versions
    from .validate import run_suite

    release_notices()
    start = time.perf_counter()
    results = run_suite(args.suite, device, args.quick, storage=args.storage)
    failed = [r for r in results if not r.passed]
    stored = "" if args.storage == "fp32" else f"-{args.storage}"
    path = Path(args.out) / f"validate-{args.suite}{'-quick' if args.quick else ''}{stored}.json"
    write_json(
        path,
        {
            "suite": args.suite,
            "quick": args.quick,
            "storage": args.storage,
            "device": device_description(device),
            "versions": versions(),
            "date": time.strftime("%Y-%m-%d %H:%M:%S"),
            "wall_seconds": time.perf_counter() - start,
            "cases": [r.to_dict() for r in results],
        },
    )
    if args.suite == "doublet":
        from .validate_spheres import plot_doublet_samples

        figure = path.with_suffix(".png")
        if plot_doublet_samples(results, figure):
            print(f"figure: {figure}")
    if args.suite == "turbulence":
        from .validate_turbulence import plot_turbulence

        for figure in plot_turbulence(results, path.parent):
            print(f"figure: {figure}")
    print(
        f"{len(results) - len(failed)} of {len(results)} cases within tolerance in "
        f"{time.perf_counter() - start:.0f} s; wrote {path}"
    )
    return 1 if failed else 0


def cmd_render(args) -> int:
    from ..io.output import add_results
    from ..io.render import render, rendering_works

    path = Path(args.path)
    if not path.exists():  # said before the renderer is probed (a subprocess, seconds)
        return _fail(f"render {args.path!r} is refused: no such file or folder; give a snapshot_*.h5 file or a run "
                     "folder (e.g. runs/quickstart)")
    run = path if path.is_dir() else path.parent.parent  # (a snapshot's run folder, as warpfibre.render takes it)
    out = Path(args.out) if args.out else run / "render"
    refused = _folder_refused("--out", out.parent if out.suffix.lower() == ".png" else out, default=not args.out)
    if refused is not None:
        return refused
    ok, reason = rendering_works()
    if not ok:
        return _fail(f"cannot render here: {reason}", 1)
    try:
        written = render(args.path, args.out)
    except (FileNotFoundError, ValueError) as error:
        return _fail(str(error))
    # pictures in a run's folder are its results: a new run there replaces them (and leaves the user's own)
    add_results(run, written)
    return 0 if written else _fail(f"{args.path}: nothing to render", 1)


def cmd_info(args) -> int:
    if args.keys:
        from ..setup.scene import describe_keys

        print(describe_keys())
        return 0
    from ..runtime import init_warp, release_notices, versions

    wp = init_warp()
    release_notices()  # (on a machine without a GPU the notice says why no CUDA device is listed)
    print(
        json.dumps(
            {
                "versions": versions(),
                "devices": [f"{d.alias}: {d.name}" for d in wp.get_devices()],
                "kernel_cache": wp.config.kernel_cache_dir,
            },
            indent=2,
        )
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    from ..runtime import hold_notices, release_notices

    args = _parser().parse_args(argv)
    if getattr(args, "batch", None) is not None and args.batch < 1:  # sweep and study
        return _fail(f"--batch = {args.batch}: must be at least 1")
    commands = {"run": cmd_run, "sweep": cmd_sweep, "study": cmd_study, "bench": cmd_bench, "validate": cmd_validate,
                "render": cmd_render, "info": cmd_info}
    # Warp's start-up notice (no CUDA driver) is held back until a command has taken its input and starts its work
    # (runtime.release_notices there; --quiet drops it): input refused before then gets one line on stderr
    hold_notices()
    try:
        return commands[args.command](args)
    finally:
        release_notices(show=False)


if __name__ == "__main__":
    sys.exit(main())
