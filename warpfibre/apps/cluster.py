"""Sweeps on a Dask cluster (`warpfibre sweep ... --cluster SPEC`): each batch of the local sweep's plan becomes one
Dask task that runs in a worker process and writes its scenes' folders on the shared output path; the table is
gathered as the local sweep writes it.

SPEC: `local:N` starts a local cluster of N worker processes (one thread each; on a machine with GPUs worker k runs
its batches on cuda:(k mod GPUs)), `tcp://HOST:PORT` joins a running scheduler, `slurm[:JOBS]` submits JOBS batch
jobs (default 1) through dask-jobqueue, each with the workers, cores, GPUs, memory and wall time of the [cluster]
table of `--cluster-config FILE` (SLURM_KEYS; every worker one thread, worker k of a job on its job's GPU k). A
batch whose worker dies is run again on a live one (the scheduler reschedules it) and continues each scene from the
checkpoint its folder holds, so nothing that reached a checkpoint is run again. The Dask packages are optional:
`pip install "warpfibre[cluster]"` (dask[distributed], dask-jobqueue).
"""

from __future__ import annotations

import contextlib
import functools
from dataclasses import dataclass
from pathlib import Path

#: Times Dask runs a batch again after it raised (a dead worker's batch is rescheduled apart from these).
RETRIES = 3


class ClusterError(ValueError):
    """A --cluster value that is not allowed, or a cluster that cannot be had: the message says why."""


#: The keys of a --cluster-config file's [cluster] table for slurm (what, allowed) and their defaults.
SLURM_KEYS = {
    "queue": ("the partition (sbatch -p)", None),
    "account": ("the account (sbatch -A)", None),
    "walltime": ("each job's wall time, HH:MM:SS", "01:00:00"),
    "memory": ("each job's memory, e.g. '16GB'", "8GB"),
    "cores": ("CPU cores each job books", 1),
    "gpus": ("GPUs each job books (--gres=gpu:N)", 0),
    "workers": ("Dask workers per job, one thread each (default: one per GPU, else 1)", None),
    "job_extra": ("more #SBATCH directives, a list of strings", []),
}


@dataclass(frozen=True)
class ClusterSpec:
    """Where a sweep's batches run: kind 'local' (workers: N processes), 'address' (a scheduler to join) or 'slurm'
    (workers: JOBS batch jobs, options: the [cluster] table's keys, SLURM_KEYS)."""

    kind: str
    workers: int = 0
    address: str = ""
    options: tuple = ()


def slurm_options(config: str | Path | None) -> dict:
    """The [cluster] table of a --cluster-config TOML file checked against SLURM_KEYS, with the defaults filled in;
    ClusterError naming the file, the key, the value and what is allowed."""
    import tomllib

    table = {}
    if config is not None:
        path = Path(config)
        try:
            data = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as error:
            raise ClusterError(f"--cluster-config {str(config)!r} is refused: not a readable TOML file ({error})") \
                from None
        table = data.get("cluster", {})
        if not isinstance(table, dict) or set(data) - {"cluster"}:
            raise ClusterError(f"--cluster-config {str(config)!r} is refused: must hold one [cluster] table (keys: "
                               f"{', '.join(SLURM_KEYS)})")
    options = {key: default for key, (_, default) in SLURM_KEYS.items()}
    for key, value in table.items():
        if key not in SLURM_KEYS:
            raise ClusterError(f"{config}: cluster.{key} is refused: not a key of [cluster]; the keys are "
                               f"{', '.join(SLURM_KEYS)}")
        options[key] = value
    for key in ("cores", "gpus", "workers"):
        value = options[key]
        low = 0 if key == "gpus" else 1
        if value is not None and (not isinstance(value, int) or isinstance(value, bool) or value < low):
            raise ClusterError(f"{config}: cluster.{key} = {value!r} is refused: must be a whole number >= {low} "
                               f"({SLURM_KEYS[key][0]})")
    for key in ("queue", "account", "walltime", "memory"):
        if options[key] is not None and not isinstance(options[key], str):
            raise ClusterError(f"{config}: cluster.{key} = {options[key]!r} is refused: must be a string "
                               f"({SLURM_KEYS[key][0]})")
    if not (isinstance(options["job_extra"], list) and all(isinstance(x, str) for x in options["job_extra"])):
        raise ClusterError(f"{config}: cluster.job_extra = {options['job_extra']!r} is refused: must be a list of "
                           "strings (#SBATCH directives, e.g. ['--exclusive'])")
    if options["workers"] is None:
        options["workers"] = max(1, options["gpus"])
    return options


def parse_cluster(text: str, config: str | Path | None = None) -> ClusterSpec:
    """ClusterSpec of a --cluster value (and, for slurm, of the --cluster-config file); ClusterError naming the value
    and what is allowed."""
    allowed = ("local:N (N worker processes), tcp://HOST:PORT (a running Dask scheduler) or slurm[:JOBS] (batch "
               "jobs through dask-jobqueue, options from --cluster-config)")
    if text == "slurm" or text.startswith("slurm:"):
        jobs = text.partition(":")[2] or "1"
        if not jobs.isdigit() or int(jobs) < 1:
            raise ClusterError(f"--cluster {text!r} is refused: slurm:JOBS needs a whole number JOBS >= 1 of jobs")
        return ClusterSpec("slurm", workers=int(jobs), options=tuple(slurm_options(config).items()))
    if config is not None:
        raise ClusterError(f"--cluster-config {str(config)!r} is refused with --cluster {text!r}: it configures "
                           "slurm jobs only")
    if text.startswith("local:"):
        count = text.partition(":")[2]
        if not count.isdigit() or int(count) < 1:
            raise ClusterError(f"--cluster {text!r} is refused: local:N needs a whole number N >= 1 of workers")
        return ClusterSpec("local", workers=int(count))
    if text.startswith("tcp://") and ":" in text[len("tcp://"):]:
        return ClusterSpec("address", address=text)
    raise ClusterError(f"--cluster {text!r} is refused: must be {allowed}")


def open_client(spec: ClusterSpec):
    """A dask.distributed Client on the cluster of `spec` (a local one is started here, and closes with the client);
    ClusterError when the Dask packages are missing or the scheduler cannot be reached."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise ClusterError("--cluster needs Dask: pip install \"warpfibre[cluster]\" (dask[distributed])") from None
    if spec.kind == "local":
        cluster = LocalCluster(n_workers=spec.workers, threads_per_worker=1, processes=True, dashboard_address=":0")
        return Client(cluster)
    if spec.kind == "slurm":
        cluster = slurm_cluster(spec)
        cluster.scale(jobs=spec.workers)
        return Client(cluster)
    try:
        return Client(spec.address, timeout="10s")
    except OSError as error:
        raise ClusterError(f"--cluster {spec.address!r}: no Dask scheduler answered there ({error})") from None


def slurm_cluster(spec: ClusterSpec):
    """The dask-jobqueue SLURMCluster of a slurm spec, no job submitted yet (its job_script() is what each job runs);
    ClusterError when dask-jobqueue is missing. Each job books `cores` CPUs, `gpus` GPUs and runs `workers` Dask
    workers of one thread each."""
    try:
        from dask_jobqueue import SLURMCluster
    except ImportError:
        raise ClusterError("--cluster slurm needs dask-jobqueue: pip install \"warpfibre[cluster]\"") from None
    o = dict(spec.options)
    extra = list(o["job_extra"]) + ([f"--gres=gpu:{o['gpus']}"] if o["gpus"] else [])
    return SLURMCluster(cores=o["workers"], processes=o["workers"], job_cpu=o["cores"], memory=o["memory"],
                        walltime=o["walltime"], queue=o["queue"], account=o["account"], job_extra_directives=extra,
                        scheduler_options={"dashboard_address": ":0"})


@contextlib.contextmanager
def plan_runner(spec: ClusterSpec | None):
    """sweep.run_sweep's run_plan for `spec` (None: None, the batches run here): the client opened (open_client;
    ClusterError if it cannot be), and on leaving closed with the local cluster it started."""
    if spec is None:
        yield None
        return
    client = open_client(spec)
    try:
        yield functools.partial(run_plan, client)
    finally:
        cluster = client.cluster  # None when a running scheduler was joined
        client.close()
        if cluster is not None:
            cluster.close()


def worker_device(device: str) -> str:
    """The device a worker runs its batches on: `device` on the CPU; on a GPU machine the worker's own card, by its
    rank (a local cluster's worker k is named k, a slurm job's worker k JOB-k), modulo the cards."""
    if not device.startswith("cuda"):
        return device
    import warp as wp
    from distributed import get_worker

    cards = max(1, wp.get_cuda_device_count())
    name = str(get_worker().name)
    rank = name.rsplit("-", 1)[-1]  # a local worker's number, or a slurm job's worker k (name JOB-k)
    return f"cuda:{int(rank) % cards}" if rank.isdigit() else device


def run_batch(chunk: list, execution, out: Path, progress: bool = False) -> tuple[list[dict], float]:
    """One task: run a batch of sweep points (sweep.SweepPoint) into out/<name>/, each scene continuing from the
    checkpoint its folder holds (a retried task: its first attempt's worker died); (their summaries, the wall
    seconds of the batch)."""
    import dataclasses
    import time

    from .runner import run_scenes
    from .sweep import check_resumable

    execution = dataclasses.replace(execution, device=worker_device(execution.device))
    again = [(out / p.name / "checkpoint.h5").exists() for p in chunk]
    for p, resumed in zip(chunk, again, strict=True):
        if resumed:
            check_resumable(p, out / p.name)
    start = time.perf_counter()
    summaries = run_scenes([(p.scene, p.derived, out / p.name) for p in chunk], execution, quiet=True, resume=again,
                           progress=progress)
    return summaries, time.perf_counter() - start


def submit_batches(client, plan: list[list], execution, out: Path):
    """Submit every batch of the plan as a task (RETRIES more tries if it raises); yields (batch index, (summaries,
    seconds), the indices of the batches running now) as they finish, in the order they finish."""
    from distributed import as_completed

    futures = {client.submit(run_batch, chunk, execution, out, retries=RETRIES, pure=False, key=f"batch-{k}"): k
               for k, chunk in enumerate(plan)}
    for future in as_completed(futures):
        running = {key for keys in client.processing().values() for key in keys}
        yield futures[future], future.result(), {futures[f] for f in futures if f.key in running}


def run_plan(client, plan_: list[list], points: list, execution, out: Path, rows: dict[str, dict], say) -> list[dict]:
    """sweep.run_sweep's batches as tasks on the cluster of `client` (submit_batches; pass it as run_sweep's run_plan
    with the client bound); the table as run_sweep writes it (a batch's wall_seconds: its worker's run of it)."""
    from ..io.output import write_csv, write_json
    from .sweep import summary_row

    order = [p.name for p in points]
    say(f"{len(plan_)} batches on {len(client.scheduler_info()['workers'])} workers; dashboard "
        f"{client.dashboard_link}")
    total, done = sum(len(c) for c in plan_), 0
    for k, (summaries, seconds), running in submit_batches(client, plan_, execution, out):
        for p, summary in zip(plan_[k], summaries, strict=True):
            rows[p.name] = summary_row(p, summary, seconds)
            say(f"  {p.name}: {summary['status']} at step {summary['steps']}"
                + (f" ({summary['message']})" if summary.get("message") else ""))
        done += len(plan_[k])
        busy = sum(len(plan_[j]) for j in running)
        say(f"[{done} of {total} scenes done, {busy} running, {total - done - busy} left]")
        write_csv(out / "sweep.csv", [rows[n] for n in order if n in rows])
    table = [rows[n] for n in order if n in rows]
    write_csv(out / "sweep.csv", table)
    write_json(out / "sweep.json", {"device": execution.device, "scenes": table})
    return table
