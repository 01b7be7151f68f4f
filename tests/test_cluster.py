"""warpfibre sweep --cluster: the batches as Dask tasks give the local sweep's table, a retried batch continues its
scenes from their checkpoints, and a bad --cluster is refused before anything runs."""

import csv
import json
import os
import signal

import pytest

from conftest import ROOT
from warpfibre.apps.cli import main

distributed = pytest.importorskip("distributed")  # the optional extra, warpfibre[cluster]; CI installs it

SCENE = ROOT / "scenarios" / "taylor_green.toml"
SMALL = ["--set", "domain.shape=[16,16,1]", "--set", "run.steps=40", "--set", "run.diagnostics_every=20",
         "--set", "output.render=false"]
#: What differs between two runs of one scene: the wall time and what is made of it.
TIMING = ("wall_seconds", "mlups")


def table(path):
    return [{k: v for k, v in row.items() if k not in TIMING} for row in csv.DictReader(open(path))]


def test_a_local_cluster_of_two_workers_gives_the_local_sweeps_table(tmp_path, device, capsys):
    """2 x 2 scenes, one batch each (--batch 1), on a local cluster of 2 worker processes: sweep.csv and each scene's
    final state are those of the same sweep run here, to the bit (CPU); a line per finished batch counts the scenes
    done, running and left, and the dashboard's address is printed."""
    args = ["sweep", str(SCENE), "--vary", "fluid.tau=0.6,0.9", "--vary", "initial.amplitude=0.01,0.02",
            "--batch", "1", "--device", device, *SMALL]
    assert main([*args, "--out", str(tmp_path / "here")]) == 0
    capsys.readouterr()
    assert main([*args, "--out", str(tmp_path / "cluster"), "--cluster", "local:2"]) == 0
    out = capsys.readouterr().out
    assert "4 batches on 2 workers; dashboard http" in out and "[4 of 4 scenes done, 0 running, 0 left]" in out
    assert table(tmp_path / "cluster" / "sweep.csv") == table(tmp_path / "here" / "sweep.csv")
    for name in ("tau-0.6_amplitude-0.01", "tau-0.9_amplitude-0.02"):
        finals = [json.loads((tmp_path / where / name / "run.json").read_text())["summary"]["final"]
                  for where in ("here", "cluster")]
        assert finals[0] == finals[1]


def test_a_retried_batch_continues_its_scenes_from_their_checkpoints(tmp_path, device, monkeypatch):
    """A batch whose first attempt stopped after a checkpoint (here: interrupted at step 20 of 40, as a worker that
    dies leaves its last checkpoint) is run again by cluster.run_batch, which continues the scene from that
    checkpoint: 20 more steps, and the final state of an unbroken run, to the bit."""
    from warpfibre.apps.cluster import run_batch
    from warpfibre.apps.sweep import plan
    from warpfibre.core.execution import Execution
    from warpfibre.core.simulation import Simulation

    overrides = ("domain.shape=[16,16,1]", "run.steps=40", "run.diagnostics_every=20", "output.render=false",
                 "output.checkpoint_every=20")
    (point,) = plan(SCENE, ["fluid.tau=0.7"], overrides)
    whole, _ = run_batch([point], Execution(device), tmp_path / "whole")
    advance = Simulation.advance

    def stopped_at_20(self, steps, *args, **kwargs):
        advance(self, steps, *args, **kwargs)
        if self.step_index == 20:
            os.kill(os.getpid(), signal.SIGINT)  # stopped there, its checkpoint at 20 on disk

    monkeypatch.setattr(Simulation, "advance", stopped_at_20)
    first, _ = run_batch([point], Execution(device), tmp_path / "broken")
    monkeypatch.setattr(Simulation, "advance", advance)
    assert first[0]["status"] == "interrupted" and first[0]["steps"] == 20
    resumed, _ = run_batch([point], Execution(device), tmp_path / "broken")
    assert resumed[0]["steps"] == 40 and resumed[0]["final"] == whole[0]["final"]


@pytest.mark.parametrize("value, text", [("local:0", "N >= 1"), ("local:two", "N >= 1"), ("slurm:0", "JOBS >= 1"),
                                         ("pbs:4", "must be local:N"), ("tcp://nohost", "must be local:N")])
def test_a_bad_cluster_is_refused_before_anything_runs(tmp_path, capsys, value, text):
    code = main(["sweep", str(SCENE), "--vary", "fluid.tau=0.8,0.9", "--out", str(tmp_path / "s"), "--cluster",
                 value, *SMALL])
    err = capsys.readouterr().err
    assert code == 2 and not (tmp_path / "s").exists()
    assert f"--cluster {value!r} is refused" in err and text in err, err


def test_the_study_refuses_a_bad_cluster_before_its_spin_up(tmp_path, capsys):
    code = main(["study", "--quick", "--out", str(tmp_path / "s"), "--cluster", "local:-1"])
    err = capsys.readouterr().err
    assert code == 2 and not (tmp_path / "s").exists() and "--cluster 'local:-1' is refused" in err, err


def test_a_worker_killed_mid_batch_is_replaced_and_its_scene_ends_as_an_unkilled_run(tmp_path, device):
    """A local cluster of 2 workers; the worker running the sweep's one batch is killed (SIGKILL) once the scene has
    written a checkpoint; Dask runs the batch again on a worker, which continues from the last checkpoint: the
    scene finishes with the final state of the same sweep run here without a kill, to the bit (CPU)."""
    import threading
    import time

    from distributed import Client, LocalCluster

    from warpfibre.apps.cluster import run_plan
    from warpfibre.apps.sweep import plan, run_sweep

    overrides = ("domain.shape=[16,16,1]", "run.steps=3000", "run.diagnostics_every=100", "output.render=false",
                 "output.checkpoint_every=100")
    points = plan(SCENE, ["fluid.tau=0.7"], overrides)
    run_sweep(points, device, tmp_path / "here", say=lambda m: None, progress=False)
    killed = []
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        def kill_when_checkpointed():
            checkpoint = tmp_path / "cluster" / points[0].name / "checkpoint.h5"
            for _ in range(600):
                busy = [w for w, keys in client.processing().items() if keys]
                if checkpoint.exists() and busy:
                    pid = client.run(os.getpid, workers=busy)[busy[0]]
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
                    return
                time.sleep(0.05)

        killer = threading.Thread(target=kill_when_checkpointed)
        killer.start()
        rows = run_sweep(points, device, tmp_path / "cluster", say=lambda m: None, progress=False,
                         run_plan=lambda *args: run_plan(client, *args))
        killer.join()
    assert killed, "the batch finished before a checkpoint was seen: lengthen the run"
    assert rows[0]["status"] == "finished" and int(rows[0]["steps"]) == 3000
    finals = [json.loads((tmp_path / where / points[0].name / "run.json").read_text())["summary"]
              for where in ("here", "cluster")]
    assert finals[1]["final"] == finals[0]["final"] and finals[1].get("resumed_from", 0) > 0


def slurm_config(tmp_path, text: str):
    path = tmp_path / "cluster.toml"
    path.write_text(text)
    return path


def test_slurm_jobs_book_what_the_cluster_table_asks(tmp_path):
    """--cluster slurm:3 with a [cluster] table: each job's script books the partition, account, wall time, memory,
    cores and GPUs, and runs one single-threaded Dask worker per GPU (dask-jobqueue; nothing is submitted)."""
    pytest.importorskip("dask_jobqueue")
    from warpfibre.apps.cluster import parse_cluster, slurm_cluster

    config = slurm_config(tmp_path, '[cluster]\nqueue = "gpu"\naccount = "fibres"\nwalltime = "02:00:00"\n'
                                    'memory = "32GB"\ncores = 8\ngpus = 2\njob_extra = ["--exclusive"]\n')
    spec = parse_cluster("slurm:3", config)
    assert spec.kind == "slurm" and spec.workers == 3 and dict(spec.options)["workers"] == 2
    cluster = slurm_cluster(spec)
    try:
        script = cluster.job_script()
    finally:
        cluster.close()
    for line in ("#SBATCH -p gpu", "#SBATCH -A fibres", "#SBATCH -t 02:00:00", "#SBATCH --cpus-per-task=8",
                 "#SBATCH --gres=gpu:2", "#SBATCH --exclusive"):
        assert line in script, script
    assert "--nthreads 1" in script and "--nworkers 2" in script, script
    assert parse_cluster("slurm").workers == 1 and dict(parse_cluster("slurm").options)["gpus"] == 0


@pytest.mark.parametrize("text, wanted", [
    ("[cluster]\nqueues = 'gpu'\n", "cluster.queues is refused: not a key of [cluster]; the keys are queue"),
    ("[cluster]\ncores = 0\n", "cluster.cores = 0 is refused: must be a whole number >= 1"),
    ("[cluster]\nmemory = 16\n", "cluster.memory = 16 is refused: must be a string"),
    ("[cluster]\njob_extra = '--exclusive'\n", "cluster.job_extra = '--exclusive' is refused: must be a list"),
    ("[jobs]\ncores = 2\n", "must hold one [cluster] table"),
])
def test_a_bad_cluster_table_is_refused_naming_its_key(tmp_path, capsys, text, wanted):
    config = slurm_config(tmp_path, text)
    code = main(["sweep", str(SCENE), "--vary", "fluid.tau=0.8,0.9", "--out", str(tmp_path / "s"), "--cluster",
                 "slurm:2", "--cluster-config", str(config), *SMALL])
    err = capsys.readouterr().err
    assert code == 2 and not (tmp_path / "s").exists() and wanted in err, err


def test_a_cluster_config_without_slurm_is_refused(tmp_path, capsys):
    config = slurm_config(tmp_path, "[cluster]\ncores = 2\n")
    for extra in ([], ["--cluster", "local:2"]):
        code = main(["sweep", str(SCENE), "--vary", "fluid.tau=0.8,0.9", "--out", str(tmp_path / "s"),
                     "--cluster-config", str(config), *extra, *SMALL])
        assert code == 2 and "--cluster-config" in capsys.readouterr().err


def test_slurm_without_dask_jobqueue_says_what_to_install(tmp_path, monkeypatch):
    import sys

    from warpfibre.apps.cluster import ClusterError, parse_cluster, slurm_cluster

    monkeypatch.setitem(sys.modules, "dask_jobqueue", None)  # an import of it raises ImportError
    with pytest.raises(ClusterError, match=r'needs dask-jobqueue: pip install "warpfibre\[cluster\]"'):
        slurm_cluster(parse_cluster("slurm"))
