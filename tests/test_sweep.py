"""warpfibre sweep: every combination runs as a solo run would, the table, resume, and bad values refused first."""

import csv
import json

import numpy as np
import pytest

from conftest import ROOT
from warpfibre.apps.cli import main
from warpfibre.apps.sweep import parse_vary, plan, split_values
from warpfibre.setup.scene import SceneError

SCENE = ROOT / "scenarios" / "taylor_green.toml"
SMALL = ["--set", "domain.shape=[16,16,1]", "--set", "run.steps=40", "--set", "run.diagnostics_every=20",
         "--set", "output.render=false"]


def test_values_split_at_top_level_commas():
    assert split_values("0.6,0.8, 1.0") == ["0.6", "0.8", "1.0"]
    assert split_values("[16,16,1],[8,8,1]") == ["[16,16,1]", "[8,8,1]"]
    assert parse_vary("fluid.tau=0.6,0.8") == ("fluid.tau", ["0.6", "0.8"])
    for bad in ("fluid.tau", "tau=0.6", "fluid.tau="):
        with pytest.raises(SceneError, match="--vary"):
            parse_vary(bad)


def test_a_bad_value_is_refused_before_anything_runs(tmp_path, capsys):
    code = main(["sweep", str(SCENE), "--vary", "fluid.tau=0.8,0.4", "--out", str(tmp_path / "s"), *SMALL])
    assert code == 2 and not (tmp_path / "s").exists()
    assert "fluid.tau = 0.4" in capsys.readouterr().err


def test_sweep_runs_every_combination_like_solo_runs_and_resumes(tmp_path, device, capsys):
    """2 x 2 combinations; each scene's energy decay matches the same scene run alone to the bit (CPU), the table
    lists every combination, and --resume keeps the finished ones."""
    out = tmp_path / "sweep"
    args = ["sweep", str(SCENE), "--vary", "fluid.tau=0.6,0.9", "--vary", "initial.amplitude=0.01,0.02",
            "--device", device, "--out", str(out), *SMALL]
    assert main(args) == 0
    rows = list(csv.DictReader(open(out / "sweep.csv")))
    assert sorted((r["fluid.tau"], r["initial.amplitude"]) for r in rows) == [
        ("0.6", "0.01"), ("0.6", "0.02"), ("0.9", "0.01"), ("0.9", "0.02")]
    assert all(r["status"] == "finished" for r in rows)
    solo = tmp_path / "solo"
    assert main(["run", str(SCENE), "--set", "fluid.tau=0.9", "--set", "initial.amplitude=0.02", "--device", device,
                 "--out", str(solo), "--quiet", *SMALL]) == 0
    ours = json.loads((out / "tau-0.9_amplitude-0.02" / "run.json").read_text())["summary"]["final"]
    alone = json.loads((solo / "run.json").read_text())["summary"]["final"]
    assert ours["kinetic_energy"] == alone["kinetic_energy"]
    # a decaying vortex at higher viscosity has lost more of its energy
    energy = {(r["fluid.tau"], r["initial.amplitude"]): float(r["kinetic_energy"]) for r in rows}
    assert energy[("0.9", "0.02")] < energy[("0.6", "0.02")]
    assert np.isclose(energy[("0.6", "0.02")] / energy[("0.6", "0.01")], 4.0, rtol=1e-3)  # linear decay: E ~ A^2
    capsys.readouterr()
    assert main(args + ["--resume"]) == 0
    assert capsys.readouterr().out.count("finished before, kept") == 4


def test_plan_names_each_combination():
    points = plan(SCENE, ["fluid.tau=0.6,0.9"], ("domain.shape=[16,16,1]",))
    assert [p.name for p in points] == ["tau-0.6", "tau-0.9"]
    assert [p.derived.fluid.tau for p in points] == [0.6, 0.9]


def test_resume_refuses_a_folder_of_another_scene(tmp_path):
    """--resume into a folder run with other values stops before anything runs, naming the keys."""
    from warpfibre.apps.sweep import run_sweep

    scene = SCENE
    short = plan(scene, ["fluid.tau=0.8"], ("domain.shape=[8,8,1]", "run.steps=20", "output.render=false"))
    run_sweep(short, "cpu", tmp_path, say=lambda *a: None)
    longer = plan(scene, ["fluid.tau=0.8"], ("domain.shape=[8,8,1]", "run.steps=40", "output.render=false"))
    with pytest.raises(SceneError, match="run.steps"):
        run_sweep(longer, "cpu", tmp_path, resume=True, say=lambda *a: None)
