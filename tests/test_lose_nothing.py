"""Lose nothing: the time series are written as they are made, a run killed at any moment resumes to the same series
as one never killed, and SIGINT / SIGTERM stop a run with its checkpoint, its series and the --resume command."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import cpu_only, sphere_and_fibre_scene
from warpfibre.apps.runner import SERIES, StopSignals
from warpfibre.io.series import SeriesFile

SCENE = sphere_and_fibre_scene(400, header='[scene]\nname = "lose-nothing"', output="""[output]
checkpoint_every = 50
snapshot_every = 200
render = false
""")


def test_a_series_resumes_from_a_step_and_drops_what_came_after_it_and_cut_lines(tmp_path):
    """SeriesFile: rows appended and flushed as they come; resume(step) keeps the rows up to the step, drops later
    ones and a line cut short by a kill (missing fields), rewrites the file, and appends after them."""
    path = tmp_path / "series.csv"
    series = SeriesFile(path)
    series.start()
    series.append([{"step": 0, "mass": 1.0}, {"step": 10, "mass": 0.5}])
    series.append([{"step": 20, "mass": 0.25}])
    assert path.read_text() == "step,mass\n0,1\n10,0.5\n20,0.25\n"  # on disk before close
    series.close()
    with open(path, "a") as handle:
        handle.write("30\n")  # a kill in the middle of a row
    again = SeriesFile(path)
    again.resume(10)
    assert [r["step"] for r in again.rows] == [0, 10] and again.dropped == 2
    again.append([{"step": 20, "mass": float("nan")}])
    again.close()
    assert path.read_text() == "step,mass\n0,1\n10,0.5\n20,nan\n"


def test_a_second_signal_stops_at_once_and_the_handlers_come_back():
    """StopSignals: the first SIGINT is recorded (the run stops after its steps under way), the second raises
    KeyboardInterrupt at once; the earlier handlers return when the run ends."""
    before = signal.getsignal(signal.SIGINT)
    with StopSignals() as stop:
        signal.raise_signal(signal.SIGINT)
        assert stop.received == signal.SIGINT and stop.name == "SIGINT"
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is before


#: `warpfibre run` of these tests: the CPU, the joint solve in the Warp kernel (ten times the NumPy path's speed)
RUN = [sys.executable, "-m", "warpfibre", "run", "--device", "cpu", "--joint-solve", "device"]
#: SIGKILLs of the random-moments test: 3 in the suite, WARPFIBRE_KILLS=10 for the table of docs/VALIDATION.md
KILLS = int(os.environ.get("WARPFIBRE_KILLS", "3"))


def start_run(folder, *args):
    """`warpfibre run` in a subprocess (the installed package, the test's Warp kernel cache)."""
    return subprocess.Popen([*RUN, *args], cwd=folder, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ))


def series_text(folder) -> dict:
    return {name: (folder / name).read_text() for name in SERIES if (folder / name).exists()}


def wait_for(path, process, timeout=120.0):
    """Until `path` exists (the process's first checkpoint), or the process ends."""
    start = time.perf_counter()
    while not path.exists() and process.poll() is None and time.perf_counter() - start < timeout:
        time.sleep(0.02)


@cpu_only
def test_runs_killed_at_random_moments_resume_to_the_uninterrupted_series(tmp_path):
    """SIGKILL at random moments after the first checkpoint (KILLS of them), then --resume: every time series
    (timeseries, spheres, fibres, joints, suspension) equals the uninterrupted run's to the printed digits, and the
    summary over the whole series is the same (resume is bit for bit on the CPU)."""
    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE)
    whole = tmp_path / "whole"
    start = time.perf_counter()
    assert subprocess.run([*RUN, str(scene), "--out", str(whole), "--quiet"], cwd=tmp_path).returncode == 0
    duration = time.perf_counter() - start
    expected = series_text(whole)
    assert set(expected) == {"timeseries.csv", "spheres.csv", "fibres.csv", "joints.csv", "suspension.csv"}
    assert expected["timeseries.csv"].count("\n") == 1 + 400 // 10 + 1
    summary = json.loads((whole / "run.json").read_text())["summary"]
    rng = np.random.default_rng(7)
    dropped_somewhere = False
    for k in range(KILLS):
        folder = tmp_path / f"killed{k}"
        process = start_run(tmp_path, str(scene), "--out", str(folder), "--quiet")
        wait_for(folder / "checkpoint.h5", process)
        time.sleep(rng.uniform(0.0, 0.5 * duration))
        process.kill()
        process.wait()
        if process.returncode == 0 or "summary" in json.loads((folder / "run.json").read_text()):
            assert series_text(folder) == expected  # it finished before the kill (or had written all but its exit)
            continue
        resumed = subprocess.run([*RUN, "--resume", str(folder)], cwd=tmp_path, capture_output=True, text=True)
        assert resumed.returncode == 0, resumed.stderr
        dropped_somewhere |= "were dropped from its time series" in resumed.stdout
        assert series_text(folder) == expected, k
        again = json.loads((folder / "run.json").read_text())["summary"]
        assert again["fibres"] == summary["fibres"] and again["mass_drift"] == summary["mass_drift"]
    assert dropped_somewhere or KILLS < 5  # some kill came between a checkpoint and the rows after it


@cpu_only
@pytest.mark.parametrize("number, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_stops_the_run_with_its_checkpoint_its_series_and_the_resume_command(tmp_path, number, status):
    """SIGINT or SIGTERM: the run finishes the steps under way, writes its checkpoint and series, says how to resume
    and exits 128 + the signal; --resume then ends with the uninterrupted run's series."""
    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE)
    whole = tmp_path / "whole"
    assert subprocess.run([*RUN, str(scene), "--out", str(whole), "--quiet"], cwd=tmp_path).returncode == 0
    folder = tmp_path / "stopped"
    process = start_run(tmp_path, str(scene), "--out", str(folder))
    wait_for(folder / "checkpoint.h5", process)
    process.send_signal(number)
    out, err = process.communicate(timeout=120)
    assert process.returncode == status, err
    assert "Traceback" not in err and signal.Signals(number).name in err
    assert f"warpfibre run --resume {folder} --steps 400 continues it" in out
    record = json.loads((folder / "run.json").read_text())["summary"]
    assert record["status"] == "interrupted" and record["steps"] < 400
    assert (folder / "checkpoint.h5").exists() and (folder / "timeseries.csv").exists()
    resumed = subprocess.run([*RUN, "--resume", str(folder), "--quiet"], cwd=tmp_path)
    assert resumed.returncode == 0
    assert series_text(folder) == series_text(whole)
