"""What a user meets at the edges: scene files, --resume, bench options, rendering and the run folder. Each case of
bad input is refused with one line that names the key and the value, before anything is written, and no traceback;
the results a run leaves are readable by others and never mix with an earlier run's."""

import json
import os

import h5py
import pytest

from conftest import ROOT, fake_checkpoint
from warpfibre.apps.cli import EXIT_BAD_INPUT, main
from warpfibre.setup.derive import derive
from warpfibre.setup.scene import SceneError, load_scene

QUICKSTART = str(ROOT / "scenarios/quickstart.toml")


def refused(capsys, argv, *fragments):
    """main(argv) exits with the bad-input status and one message holding every fragment, no traceback."""
    code = main(argv)
    err = capsys.readouterr().err
    assert code == EXIT_BAD_INPUT, err
    assert "Traceback" not in err and err.count("\n") == 1, err
    for fragment in fragments:
        assert fragment in err, err
    return err


def test_a_folder_or_an_unreadable_file_as_the_scene(tmp_path, capsys):
    refused(capsys, ["run", str(tmp_path)], "must be a TOML scene file (a folder)", "quickstart")
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00 not text")
    refused(capsys, ["run", str(binary)], "must be valid TOML")


def test_a_shipped_scene_runs_by_its_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no quickstart.toml here
    assert load_scene("quickstart").scene.name == "quickstart"
    assert load_scene("quickstart.toml", ["run.steps=5"]).run.steps == 5


def test_set_without_a_value_names_the_form(capsys):
    refused(capsys, ["run", QUICKSTART, "--set", "fluid.tau"], "--set 'fluid.tau' is refused: must have the form "
            "section.key=value")


def test_conflicting_keys_show_their_values(capsys):
    refused(capsys, ["run", QUICKSTART, "--set", "fluid.viscosity=0.1"],
            "fluid.viscosity = 0.1 is refused: give only one of fluid.tau, fluid.viscosity",
            "fluid.tau = 1.0 is given too")


def test_steps_and_vary_are_named_as_given(tmp_path, capsys):
    refused(capsys, ["run", QUICKSTART, "--steps", "0", "--set", "fluid.tau=0.4"], "(--steps 0)")
    from warpfibre.apps.sweep import plan

    with pytest.raises(SceneError, match=r"with --vary fluid\.tua=1: fluid\.tua = 1 is refused: unknown key"):
        plan(QUICKSTART, ["fluid.tua=1,2"])


@pytest.mark.parametrize("name", ["", "../escape", "a/b", " padded", "."])
def test_scene_name_must_be_a_plain_folder_name(name):
    with pytest.raises(SceneError, match="scene.name = .* is refused: a plain folder name"):
        load_scene(QUICKSTART, [f'scene.name="{name}"'])


def test_a_start_checkpoint_is_checked_before_the_run(tmp_path, capsys):
    not_hdf5 = tmp_path / "notes.h5"
    not_hdf5.write_text("not HDF5")
    out = tmp_path / "out"
    base = ["run", QUICKSTART, "--out", str(out), "--set", "initial.kind=checkpoint"]
    refused(capsys, [*base, "--set", f"initial.file={not_hdf5}"], "initial.file =", "must be a warpfibre checkpoint",
            "is not an HDF5 file")
    other = fake_checkpoint(tmp_path / "other.h5", shape=(16, 16, 16))
    refused(capsys, [*base, "--set", f"initial.file={other}"], "a checkpoint of this scene's lattice [48, 24, 32]",
            "it holds [16, 16, 16]")
    plain = tmp_path / "plain.h5"
    with h5py.File(plain, "w") as h5:
        h5["x"] = 1
    refused(capsys, [*base, "--set", f"initial.file={plain}"], "not a warpfibre checkpoint")
    assert not out.exists()


def test_resume_refuses_set_steps_already_done_and_a_broken_checkpoint(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    fake_checkpoint(run / "checkpoint.h5", step=300, scene={"run": {"steps": 300}})
    refused(capsys, ["run", "--resume", str(run), "--steps", "400", "--set", "fluid.tau=0.9"],
            "--set fluid.tau=0.9 is refused with --resume", "initial.file=")
    refused(capsys, ["run", "--resume", str(run), "--steps", "100"], "--steps 100 is refused", "at step 300 already")
    (run / "run.json").write_text(json.dumps({"scene": {}, "summary": {"status": "finished"}}))
    refused(capsys, ["run", "--resume", str(run)], "run.steps = 300 (the stored scene's) is refused")
    (run / "run.json").unlink()  # stopped after its last checkpoint, before its summary: resumed to write its results
    refused(capsys, ["run", "--resume", str(run)], "do not fit the lattice")  # (here a fake file's populations)
    (run / "checkpoint.h5").write_bytes(b"garbage")
    refused(capsys, ["run", "--resume", str(run), "--steps", "400"], "is not an HDF5 file")


@pytest.mark.parametrize("argv, fragment", [
    (["bench", "spheres", "--count", "0"], "--count '0' is refused"),
    (["bench", "batch", "--count", "-2"], "--count '-2' is refused"),
    (["bench", "lbm", "--seconds", "-1"], "--seconds -1.0 is refused"),
    (["bench", "spheres", "--radius", "0"], "--radius 0.0 is refused"),
])
def test_bench_refuses_counts_times_and_radii_that_mean_nothing(argv, fragment, tmp_path, capsys):
    refused(capsys, [*argv, "--device", "cpu", "--sizes", "16", "--out", str(tmp_path)], fragment)
    assert not any(tmp_path.iterdir())


def test_rendering_a_file_that_is_no_snapshot_says_so(tmp_path):
    from warpfibre.io.render import render

    with pytest.raises(ValueError, match="is not a warpfibre snapshot"):
        render(QUICKSTART, tmp_path / "pictures")
    assert not (tmp_path / "pictures").exists()


def test_result_files_take_the_umask_mode(tmp_path):
    from warpfibre.io.output import write_h5_atomically, write_json

    mask = os.umask(0o022)
    try:
        write_json(tmp_path / "run.json", {"a": 1})
        write_h5_atomically(tmp_path / "data.h5", lambda h5: h5.create_dataset("x", data=[1]))
    finally:
        os.umask(mask)
    for name in ("run.json", "data.h5"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o644, name


def test_a_new_run_clears_an_earlier_runs_results_only(tmp_path):
    from warpfibre.io.output import RunDirectory

    (tmp_path / "snapshots").mkdir()
    for name in ("timeseries.csv", "fibres.csv", "snapshots/snapshot_000005.h5", "snapshots/series.xdmf", "notes.txt"):
        (tmp_path / name).write_text("x")
    assert RunDirectory(tmp_path).clear_results() == 0  # no run.json of a run: not a run folder, left alone
    (tmp_path / "run.json").write_text(json.dumps({"scene": {}}))
    assert RunDirectory(tmp_path).clear_results() == 5
    assert sorted(p.name for p in tmp_path.rglob("*") if p.is_file()) == ["notes.txt"]


def test_a_refused_layout_names_the_key_that_was_given():
    with pytest.raises(SceneError) as error:
        derive(load_scene(QUICKSTART, ["fibres.positions=[[23.5, 11.5, 3.0]]"]))
    message = str(error.value)
    assert ": fibres.positions[0] = [23.5, 11.5, 3.0] is refused: it puts a sphere at" in message
    assert "between the walls" in message
    with pytest.raises(SceneError, match=r"fibres.positions\[0\] = .* radius 6 \(spheres.radius\)"):
        derive(load_scene(QUICKSTART, ["spheres.radius=6"]))


def test_the_image_warning_names_the_periodic_axis():
    warnings = derive(load_scene(QUICKSTART)).warnings
    (image,) = [w for w in warnings if "periodic images" in w]
    assert "along y (24 nodes)" in image  # z is bounded by walls: no images there


def test_unset_lets_another_key_take_the_place_of_one_the_file_gives(capsys):
    scene = load_scene(QUICKSTART, ["fluid.viscosity=0.05"], unset=["fluid.tau"])
    assert scene.fluid.tau is None and derive(scene).fluid.tau == pytest.approx(0.65)  # tau = 3 nu + 1/2
    refused(capsys, ["run", QUICKSTART, "--unset", "fluid.viscosity"], "--unset 'fluid.viscosity' is refused: must "
            "be a key or section the scene gives", "fluid.tau")
    refused(capsys, ["run", QUICKSTART, "--unset", "fluid.tau", "--set", "fluid.tau=0.4"], "with --unset fluid.tau "
            "with --set fluid.tau=0.4: fluid.tau = 0.4 is refused")
    from warpfibre.apps.sweep import plan

    points = plan(QUICKSTART, ["fluid.viscosity=0.05,0.1"], unset=("fluid.tau",))
    assert [p.derived.fluid.tau for p in points] == pytest.approx([0.65, 0.8])


def test_a_run_may_not_start_from_the_checkpoint_of_its_own_output_folder(tmp_path, capsys):
    """The new run would replace the run it starts from (a review found the start checkpoint deleted)."""
    folder = tmp_path / "spinup"
    folder.mkdir()
    fake_checkpoint(folder / "checkpoint.h5", shape=(48, 24, 32))
    base = ["run", QUICKSTART, "--set", "initial.kind=checkpoint", "--set", f"initial.file={folder}"]
    refused(capsys, [*base, "--out", str(folder)], "a checkpoint outside the output folder", "give --out another")
    assert (folder / "checkpoint.h5").exists()


def test_a_failed_set_up_leaves_the_earlier_run_as_it_was(tmp_path, monkeypatch):
    """The earlier run's results go only once the new simulation is built (here its build fails)."""
    from warpfibre.apps.runner import run_scene
    from warpfibre.core import simulation

    (tmp_path / "run.json").write_text(json.dumps({"scene": {}}))
    (tmp_path / "timeseries.csv").write_text("step\n0\n")

    def no_memory(*args, **kwargs):
        raise MemoryError("out of device memory")

    monkeypatch.setattr(simulation, "Simulation", no_memory)  # the runner imports it when it runs
    scene = load_scene(QUICKSTART, ["run.steps=10"])
    with pytest.raises(MemoryError):
        run_scene(scene, derive(scene), "cpu", tmp_path, quiet=True)
    assert json.loads((tmp_path / "run.json").read_text()) == {"scene": {}}
    assert (tmp_path / "timeseries.csv").read_text() == "step\n0\n"


def test_resume_takes_run_and_output_keys_and_ignores_the_start_checkpoint(tmp_path, capsys):
    """--set of [run] and [output] keys is allowed with --resume; the stored scene's start checkpoint (a spin-up
    folder, here gone) is not read again."""
    from warpfibre.apps.cli import _resumed_scene

    run = tmp_path / "run"
    run.mkdir()
    stored = {"domain": {"shape": [8, 8, 8]}, "initial": {"kind": "checkpoint", "file": str(tmp_path / "gone")},
              "run": {"steps": 300}}
    fake_checkpoint(run / "checkpoint.h5", step=300, scene=stored)

    class Args:
        resume, steps, unset = str(run), None, []
        overrides = ["run.steps=500", "output.checkpoint_every=100"]

    scene = _resumed_scene(Args)
    assert scene.run.steps == 500 and scene.output.checkpoint_every == 100
    assert "run.steps = 500)" in scene.source and "stored scene" not in scene.source
    refused(capsys, ["run", "--resume", str(run), "--steps", "400", "--set", "domain.shape=[8,8,16]"],
            "--set domain.shape=[8,8,16] is refused with --resume", "only [run] and [output] keys", "--out NEWDIR")


def test_a_bare_name_prefers_a_file_here_and_sees_past_a_folder_of_that_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "quickstart").mkdir()  # e.g. run from inside runs/
    assert load_scene("quickstart").source.endswith("scenarios/quickstart.toml")
    (tmp_path / "quickstart.toml").write_text('[scene]\nname = "mine"\n')
    assert load_scene("quickstart").scene.name == "mine"


def test_vary_errors_are_labelled_vary():
    from warpfibre.apps.sweep import plan

    with pytest.raises(SceneError, match=r"^--vary: flui = 0.6 is refused: unknown section"):
        plan(QUICKSTART, ["flui.tau=0.6,0.7"])


def test_unset_lists_the_keys_of_repeated_tables(tmp_path, capsys):
    scene = tmp_path / "two.toml"
    scene.write_text('[domain]\nshape = [32, 32, 32]\n[[fibres]]\ncount = 1\n[[fibres]]\ncount = 1\n')
    refused(capsys, ["run", str(scene), "--unset", "fibres.spheres"], "domain.shape, fibres.count")
