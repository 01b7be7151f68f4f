"""Checkpoints: resume equivalence to the bit on the CPU, atomic writes, the last good checkpoint kept."""

import json

import h5py
import numpy as np
import pytest
import warp as wp

from conftest import ROOT, sphere_and_fibre_scene
from warpfibre.apps.cli import main
from warpfibre.core.simulation import Simulation
from warpfibre.core.spheres import SphereSystem
from warpfibre.core.state import State, StateField
from warpfibre.io import checkpoint, output
from warpfibre.setup.scene import load_scene


def write_scene(tmp_path, steps):
    path = tmp_path / "scene.toml"
    path.write_text(sphere_and_fibre_scene(steps))
    return path


def final_state(folder):
    with h5py.File(folder / "checkpoint.h5") as h5:
        return {"populations": h5["fluid/populations"][...], "step": int(h5.attrs["step"]),
                **{k: h5[f"spheres/{k}"][...] for k in SphereSystem.STATE_ARRAYS}}


def test_resumed_run_matches_an_uninterrupted_one_to_the_bit(tmp_path, device, capsys):
    scene = write_scene(tmp_path, 60)
    straight, split = tmp_path / "straight", tmp_path / "split"
    assert main(["run", str(scene), "--device", device, "--out", str(straight), "--quiet"]) == 0
    assert main(["run", str(scene), "--device", device, "--out", str(split), "--quiet", "--steps", "30"]) == 0
    assert main(["run", "--resume", str(split), "--device", device, "--steps", "60", "--quiet"]) == 0
    a, b = final_state(straight), final_state(split)
    assert a["step"] == b["step"] == 60
    for key in a:
        assert np.array_equal(a[key], b[key]), key
    rows = np.genfromtxt(split / "timeseries.csv", delimiter=",", names=True)
    assert list(rows["step"]) == list(range(0, 61, 10))
    assert json.loads((split / "run.json").read_text())["summary"]["resumed_from"] == 30


def test_a_write_killed_part_way_leaves_the_last_checkpoint(tmp_path, device, monkeypatch):
    scene = write_scene(tmp_path, 20)
    out = tmp_path / "run"
    assert main(["run", str(scene), "--device", device, "--out", str(out), "--quiet"]) == 0
    before = final_state(out)

    def killed(*args):
        raise KeyboardInterrupt("killed during the rename")

    monkeypatch.setattr(output.os, "replace", killed)  # the rename of every result file (warpfibre.io.output)
    with pytest.raises(KeyboardInterrupt):
        main(["run", "--resume", str(out), "--device", device, "--steps", "30", "--quiet"])
    monkeypatch.undo()
    after = final_state(out)  # still the step-20 checkpoint, complete and readable
    assert after["step"] == 20 and np.array_equal(after["populations"], before["populations"])
    assert not list(out.glob(".checkpoint.h5.*.tmp"))


def test_unstable_run_keeps_its_last_good_checkpoint(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["run", str(ROOT / "scenarios/taylor_green.toml"), "--out", str(out), "--set", "fluid.tau=0.5001",
                 "--set", "fluid.collision=bgk", "--set", "initial.amplitude=0.15", "--set", "domain.shape=[16,16,1]",
                 "--set", "run.steps=4000", "--set", "output.checkpoint_every=100"])
    printed = capsys.readouterr().out
    assert code == 3 and "last good checkpoint is kept" in printed
    state = final_state_fluid(out)
    assert 0 < state["step"] < 4000 and np.all(np.isfinite(state["populations"]))


def final_state_fluid(folder):
    with h5py.File(folder / "checkpoint.h5") as h5:
        return {"populations": h5["fluid/populations"][...], "step": int(h5.attrs["step"])}


def test_resume_needs_a_checkpoint(tmp_path, capsys):
    assert main(["run", "--resume", str(tmp_path)]) == 2
    assert "holds no checkpoint.h5" in capsys.readouterr().err


def state_arrays(sim, b):
    """Scene b's part of every State field, as host arrays by field name."""
    return {f.name: np.array(sim.state.part(f, b).numpy()) for f in sim.state.fields}


def test_a_checkpoint_holds_every_state_field_and_restores_it(tmp_path):
    """Fluid, turbulence controller, spheres of a fibre with contacts: scene 1 of a batch of two is written, then
    loaded into a fresh solo simulation of the same scene, which must then hold the same State to the bit; a field
    added to the State (new state of a later feature) is written and restored with no change to the checkpoint."""

    overrides = ["domain.shape=[32,32,32]", "spheres.radius=3.0", "fibres.spheres=3", "initial.kind='random'",
                 "turbulence.statistics_every=8"]
    scenes = [load_scene(ROOT / "scenarios/fibre_turbulence.toml",
                         [*overrides, f"fibres.positions=[[{x},15.5,15.5]]"]) for x in (14.5, 16.5)]
    batch = Simulation(scenes, "cpu")
    names = batch.state.names()
    assert {"fluid/populations", "fluid/step_counter", "fluid/forcing_state"} <= set(names)
    assert {f"spheres/{n}" for n in ("position", "orientation", "hydro_force", "internal_angular_previous")} <= \
        set(names)
    later = wp.array(np.arange(6.0), dtype=float, device="cpu")
    batch.state = State(batch.model, [*batch.state.fields, StateField("spheres/later_feature", lambda: later,
                                                                      "spheres")])
    batch.advance(16)
    checkpoint.write_checkpoint(batch.view(1), tmp_path)
    written = state_arrays(batch, 1)
    assert np.any(written["fluid/forcing_state"] != 0) and np.any(written["spheres/hydro_force"] != 0)

    solo = Simulation(scenes[1], "cpu")
    empty = wp.zeros(3, dtype=float, device="cpu")
    solo.state = State(solo.model, [*solo.state.fields, StateField("spheres/later_feature", lambda: empty,
                                                                   "spheres")])
    assert checkpoint.load_checkpoint(solo.view(0), tmp_path) == 16
    restored = state_arrays(solo, 0)
    assert restored.keys() == written.keys()
    for name in written:
        assert np.array_equal(restored[name], written[name]), name
    assert list(restored["spheres/later_feature"]) == [3.0, 4.0, 5.0]  # scene 1's spheres of the batch's six
