"""Edges of the command line: output folders that cannot be written, scenes too large for the device, broken
checkpoints, random packings past reach, empty scene files, a rerun beside the user's own files, --version, a
missing render path, --quiet against Warp's start-up notice, and the wall time of kept sweep rows. Each bad input is
refused with one line on stderr and exit status 2, before anything is written."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from test_user_input import refused

from conftest import ROOT, fake_checkpoint
from warpfibre.apps.cli import main
from warpfibre.io.output import RunDirectory, add_results, folder_problem
from warpfibre.setup.scene import SceneError, load_scene, scene_from_dict

TAYLOR_GREEN = str(ROOT / "scenarios/taylor_green.toml")
#: a run of a few seconds on the CPU
TINY = ["--set", "domain.shape=[16,16,1]", "--set", "run.steps=20", "--set", "run.diagnostics_every=10",
        "--set", "output.render=false"]


def files_under(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


# 1. output folders


def test_out_under_a_file_and_out_that_is_a_file_are_refused(tmp_path, capsys):
    plain = tmp_path / "notes.txt"
    plain.write_text("mine")
    refused(capsys, ["run", TAYLOR_GREEN, "--out", str(plain / "run")], f"--out '{plain / 'run'}' is refused",
            "must be a folder that can be made and written", f"{plain} is a file, not a folder")
    refused(capsys, ["run", TAYLOR_GREEN, "--out", str(plain)], f"--out '{plain}' is refused",
            "it is a file, not a folder")
    refused(capsys, ["sweep", TAYLOR_GREEN, "--vary", "fluid.tau=0.6,0.7", "--out", str(plain / "s")],
            "is a file, not a folder")
    assert files_under(tmp_path) == ["notes.txt"] and plain.read_text() == "mine"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes through chmod 0555: the case means nothing as root")
def test_out_in_a_folder_without_write_permission_is_refused(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        refused(capsys, ["run", TAYLOR_GREEN, "--out", str(locked / "run")], f"{locked} cannot be written",
                "Permission denied")
        assert not any(locked.iterdir())
    finally:
        locked.chmod(0o755)


@pytest.mark.skipif(not Path("/proc/self").exists(), reason="no /proc here")
def test_out_where_even_root_cannot_write_is_refused(capsys):
    """/proc takes no new files, for root neither (a real probe write, not the permission bits, tells)."""
    assert folder_problem("/proc/warpfibre-test/run") is not None
    refused(capsys, ["run", TAYLOR_GREEN, "--out", "/proc/warpfibre-test/run"], "--out '/proc/warpfibre-test/run' "
            "is refused: must be a folder that can be made and written: /proc cannot be written")
    assert not Path("/proc/warpfibre-test").exists()


def test_a_writable_place_passes_and_the_probe_leaves_nothing(tmp_path):
    assert folder_problem(tmp_path / "a" / "b") is None
    assert folder_problem(tmp_path) is None
    assert not any(tmp_path.iterdir())


def test_the_runner_refuses_an_output_folder_under_a_file(tmp_path):
    """run_scene itself (a sweep's scene folders, the Python API) refuses before it makes anything."""
    from warpfibre.apps.runner import run_scene
    from warpfibre.setup.derive import derive

    (tmp_path / "file").write_text("x")
    scene = load_scene(TAYLOR_GREEN, TINY[1::2])
    with pytest.raises(SceneError, match=r"output folder = '.*file/run' is refused: .*file is a file, not a folder"):
        run_scene(scene, derive(scene), "cpu", tmp_path / "file" / "run", quiet=True)


# 2. memory


def test_a_domain_too_large_for_the_device_is_refused_before_anything_is_made(tmp_path, capsys):
    out = tmp_path / "big"
    err = refused(capsys, ["run", TAYLOR_GREEN, "--set", "domain.shape=[4000,4000,4000]", "--out", str(out)],
                  "domain.shape = [4000, 4000, 4000] is refused: must fit the device memory", "free on cpu",
                  "nodes fit, e.g. [")
    assert "TiB" in err and not out.exists()
    refused(capsys, ["sweep", TAYLOR_GREEN, "--vary", "domain.shape=[16,16,1],[4000,4000,4000]", "--out", str(out)],
            "--vary domain.shape=[4000,4000,4000]: domain.shape = [4000, 4000, 4000] is refused")
    assert not out.exists()


def test_the_memory_refusal_names_a_lattice_that_fits():
    from warpfibre.setup.batch import check_memory, scene_bytes

    scene = load_scene(TAYLOR_GREEN, ["domain.shape=[64,64,64]"])
    free = scene_bytes(scene)  # 80 % of it is allowed: the scene does not fit
    with pytest.raises(SceneError) as error:
        check_memory(scene, "cpu", free=free)
    suggested = json.loads(str(error.value).split("e.g. ")[1])
    assert suggested[0] == suggested[1] == suggested[2] < 64
    check_memory(load_scene(TAYLOR_GREEN, [f"domain.shape={suggested}"]), "cpu", free=free)  # fits


def test_the_memory_estimate_counts_the_particles_and_names_them_when_they_dominate():
    from warpfibre.setup.batch import check_memory, particle_bytes, scene_bytes

    data = {"domain": {"shape": [64, 64, 64]}, "spheres": {"radius": 3.0, "arrangement": "lattice", "count": 1000}}
    scene = scene_from_dict(data)
    assert particle_bytes(scene) > 1000 * 100 * 60  # ~100 markers of a = 3, each with its stencil moments
    assert scene_bytes(scene) > scene_bytes(scene_from_dict({"domain": {"shape": [64, 64, 64]}})) + particle_bytes(
        scene) - 1
    with pytest.raises(SceneError, match=r"spheres.count = 1000 is refused: must fit the device memory: 1000 "
                                         r"spheres with their markers need"):
        check_memory(scene, "cpu", free=particle_bytes(scene))


# 3. checkpoints


def test_resuming_a_checkpoint_whose_populations_do_not_fit_is_refused(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    fake_checkpoint(run / "checkpoint.h5", shape=(8, 8, 8), scene={"domain": {"shape": [16, 16, 16]},
                                                                    "run": {"steps": 100}})
    refused(capsys, ["run", "--resume", str(run), "--steps", "200"], f"--resume '{run}' is refused",
            "holds populations of shape [19, 8, 8, 8], which do not fit the lattice [16, 16, 16] (domain.shape)")
    assert files_under(run) == ["checkpoint.h5"]


def nan_checkpoint(path, shape=(8, 8, 8), scene=None):
    fake_checkpoint(path, shape=shape, scene=scene)
    with h5py.File(path, "r+") as h5:
        h5["fluid/populations"][3, 1, 2, 3] = np.nan
        h5["fluid/populations"][0, 0, 0, 0] = np.inf
    return path


def test_a_checkpoint_of_non_finite_populations_is_refused_when_resumed_or_started_from(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    nan_checkpoint(run / "checkpoint.h5", scene={"domain": {"shape": [8, 8, 8]}, "run": {"steps": 100}})
    err = refused(capsys, ["run", "--resume", str(run), "--steps", "200"], f"--resume '{run}' is refused",
                  "holds 2 non-finite populations (NaN or inf)", "at step 100", "gone unstable")
    assert "tau" not in err and "last good checkpoint" not in err
    assert files_under(run) == ["checkpoint.h5"]
    out = tmp_path / "new"
    refused(capsys, ["run", TAYLOR_GREEN, "--set", "domain.shape=[8,8,8]", "--set", "initial.kind=checkpoint",
                     "--set", f"initial.file={run}", "--out", str(out)], "initial.file =",
            "must be a checkpoint a run can start from", "non-finite populations")
    assert not out.exists()


def test_check_checkpoint_refuses_another_population_count(tmp_path):
    from warpfibre.io.checkpoint import CheckpointError, check_checkpoint

    path = tmp_path / "checkpoint.h5"
    with h5py.File(path, "w") as h5:
        h5.attrs["format"], h5.attrs["step"], h5.attrs["scene"] = 1, 10, "{}"
        h5.create_dataset("fluid/populations", shape=(27, 8, 8, 8), dtype="f4")
    with pytest.raises(CheckpointError, match=r"shape \[27, 8, 8, 8\].*with 19 populations per node"):
        check_checkpoint(path, (8, 8, 8))


# 4. random packings


def test_a_random_packing_past_reach_is_refused_at_once(tmp_path, capsys):
    scene = tmp_path / "dense.toml"
    scene.write_text('[domain]\nshape = [32, 32, 32]\n[spheres]\nradius = 3.0\narrangement = "random"\n'
                     'count = 100000\n')
    refused(capsys, ["run", str(scene), "--out", str(tmp_path / "out")], "spheres.count = 100000 is refused",
            "at most 61 spheres of radius 3 in [32, 32, 32]", "relaxed apart, up to 0.5",
            "this count (100000) makes 818", "arrangement = 'lattice'")
    assert not (tmp_path / "out").exists()


def test_the_packing_bound_lets_through_what_random_placement_reaches():
    from warpfibre.setup.layout import sphere_centres

    data = {"domain": {"shape": [32, 32, 32]}, "spheres": {"radius": 3.0, "arrangement": "random", "count": 61}}
    assert len(sphere_centres(scene_from_dict(data))) == 61  # past random addition: relaxed apart
    data["spheres"]["count"] = 62
    with pytest.raises(SceneError, match="at most 61 spheres"):
        sphere_centres(scene_from_dict(data))


# 5. empty scene files


@pytest.mark.parametrize("text", ["", "# only a comment\n\n"])
def test_an_empty_scene_file_is_refused(tmp_path, capsys, text):
    scene = tmp_path / "empty.toml"
    scene.write_text(text)
    refused(capsys, ["run", str(scene), "--out", str(tmp_path / "out")], "scene = ", "is refused: must hold at least "
            "one section", "the file holds none", "quickstart")
    assert not (tmp_path / "out").exists()


# 6. a rerun beside the user's own files


def test_a_new_run_removes_only_what_the_earlier_run_lists(tmp_path):
    (tmp_path / "render").mkdir()
    (tmp_path / "snapshots").mkdir()
    for name in ("timeseries.csv", "snapshots/snapshot_000010.h5", "render/snapshot_000010-section.png",
                 "render/mine.png", "notes.txt"):
        (tmp_path / name).write_text("x")
    listed = [*RunDirectory.RESULTS, "render/snapshot_000010-section.png", "../outside", "/etc/passwd"]
    (tmp_path / "run.json").write_text(json.dumps({"scene": {}, "results": listed}))
    assert RunDirectory(tmp_path).clear_results() == 4
    assert files_under(tmp_path) == ["notes.txt", "render", "render/mine.png", "snapshots"]


def test_a_record_without_a_results_list_leaves_the_pictures(tmp_path):
    """A run.json of an older version lists nothing: its fixed names and snapshots go, render/ stays (it may hold
    the user's own pictures)."""
    (tmp_path / "render").mkdir()
    (tmp_path / "render/snapshot_000010-section.png").write_text("x")
    (tmp_path / "run.json").write_text(json.dumps({"scene": {}}))
    assert RunDirectory(tmp_path).clear_results() == 1
    assert (tmp_path / "render/snapshot_000010-section.png").exists()


def test_a_rerun_keeps_the_users_own_picture_and_pictures_rendered_later_are_listed(tmp_path, device):
    out = tmp_path / "run"
    argv = ["run", TAYLOR_GREEN, *TINY, "--device", device, "--out", str(out), "--quiet"]
    assert main(argv) == 0
    record = json.loads((out / "run.json").read_text())
    assert "timeseries.csv" in record["results"] and "snapshots/snapshot_*.h5" in record["results"]
    (out / "render").mkdir()
    mine, rendered = out / "render" / "mine.png", out / "render" / "snapshot_000020-section.png"
    mine.write_text("the user's")
    rendered.write_text("a picture of the run")
    add_results(out, [rendered, tmp_path / "elsewhere.png"])  # as warpfibre render RUN does
    assert json.loads((out / "run.json").read_text())["results"][-1] == "render/snapshot_000020-section.png"
    assert main(argv) == 0
    assert mine.read_text() == "the user's" and not rendered.exists()


# 7. --version


def test_version_prints_the_version_and_exits_zero(capsys):
    from warpfibre import __version__

    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0
    assert capsys.readouterr().out == f"warpfibre {__version__}\n"


# 8. render


def test_rendering_a_missing_path_says_it_is_missing(tmp_path, capsys):
    missing = tmp_path / "runs" / "gone"
    refused(capsys, ["render", str(missing)], f"render '{missing}' is refused: no such file or folder",
            "snapshot_*.h5")
    assert not (tmp_path / "runs").exists()


# 9. --quiet and Warp's start-up notice


def warpfibre(*argv) -> subprocess.CompletedProcess:
    """python -m warpfibre in a fresh process (Warp starts there: the notice of a machine without a GPU shows)."""
    return subprocess.run([sys.executable, "-m", "warpfibre", *argv], capture_output=True, text=True, timeout=300,
                          cwd=ROOT)


def test_quiet_prints_nothing_and_refused_input_prints_one_line(tmp_path):
    quiet = warpfibre("run", TAYLOR_GREEN, *TINY, "--out", str(tmp_path / "run"), "--quiet")
    assert quiet.returncode == 0 and quiet.stdout == "" and quiet.stderr == "", quiet.stderr
    big = warpfibre("run", TAYLOR_GREEN, "--set", "domain.shape=[4000,4000,4000]", "--out", str(tmp_path / "big"))
    assert big.returncode == 2 and big.stderr.count("\n") == 1 and "domain.shape" in big.stderr, big.stderr
    start = nan_checkpoint(tmp_path / "start.h5")
    broken = warpfibre("run", TAYLOR_GREEN, "--set", "domain.shape=[8,8,8]", "--set", "initial.kind=checkpoint",
                       "--set", f"initial.file={start}", "--out", str(tmp_path / "new"))
    assert broken.returncode == 2 and broken.stderr.count("\n") == 1 and "non-finite" in broken.stderr, broken.stderr
    assert not (tmp_path / "new").exists()


def test_the_notice_filter_passes_real_errors_on(capfd):
    from warpfibre.runtime import CUDA_DRIVER_NOTICE, stderr_without

    with stderr_without((CUDA_DRIVER_NOTICE,)) as dropped:
        os.write(2, f"{CUDA_DRIVER_NOTICE}. GPU execution will not be available.\nreal error\n".encode())
    assert capfd.readouterr().err == "real error\n"
    assert len(dropped) == 1 and CUDA_DRIVER_NOTICE in dropped[0]


# 10. kept sweep rows


def test_a_kept_sweep_row_shows_the_kept_runs_wall_time(tmp_path, device):
    from warpfibre.apps.sweep import plan, run_sweep

    points = plan(TAYLOR_GREEN, ["fluid.tau=0.8"], ("domain.shape=[8,8,1]", "run.steps=20", "output.render=false"))
    run_sweep(points, device, tmp_path, say=lambda *a: None, progress=False)
    summary = json.loads((tmp_path / points[0].name / "run.json").read_text())["summary"]
    run_sweep(points, device, tmp_path, resume=True, say=lambda *a: None, progress=False)
    (row,) = list(csv.DictReader(open(tmp_path / "sweep.csv")))
    expected = summary["setup_seconds"] + summary["run_seconds"] + summary["finish_seconds"]
    assert float(row["wall_seconds"]) == pytest.approx(expected, rel=1e-6) and expected > 0
