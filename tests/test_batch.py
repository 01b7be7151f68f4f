"""Batched simulation (warpfibre.setup.batch, Simulation of several scenes): a scene inside a batch gives what it gives
alone, results per scene, an unstable scene stops alone, and scenes of different structure are refused."""

import csv

import numpy as np
import pytest

from conftest import ROOT
from warpfibre.apps.runner import run_scene, run_scenes
from warpfibre.apps.sweep import batches, plan
from warpfibre.core.contacts import pair_gaps
from warpfibre.core.execution import Execution
from warpfibre.core.simulation import Simulation
from warpfibre.setup.batch import check_batchable, group, harmonise_substeps, structure_key
from warpfibre.setup.derive import derive
from warpfibre.setup.scene import load_scene, scene_from_dict

QUICKSTART = ROOT / "scenarios" / "quickstart.toml"
# a bent three-sphere fibre with bending joints and contacts in shear: every particle stage of a step runs
FIBRE = ["fibres.joints=bending", "contacts.skin=0.5", "fibres.bend_angle=30"]


def fibre_scene(stiffness: float):
    return load_scene(QUICKSTART, FIBRE + [f"fibres.stiffness_star={stiffness}"])


def turbulence_scene(rms: float, seed: int):
    return scene_from_dict({"domain": {"shape": [16, 16, 16]}, "initial": {"kind": "random", "wavenumber": 2},
                            "turbulence": {"rms_velocity": rms, "radius_over_eta": 2.0, "reynolds_rms": 6.0,
                                           "length": 2.0, "statistics_every": 10},
                            "run": {"seed": seed, "steps": 40, "diagnostics_every": 10}}, "test")


def final_state(sim: Simulation, b: int) -> dict:
    view = sim.view(b)
    state = {"populations": np.array(sim.fluid.populations[:, sim.fluid.scene_rows(b)].numpy())}
    if sim.spheres is not None:
        state.update({k: v.copy() for k, v in view.sphere_state().items()})
    if sim.fluid.linear_forcing:
        state["forcing"] = np.array(sim.forcing()[b])
    return state


def assert_same(alone: dict, batched: dict):
    for key, value in alone.items():
        scale = max(float(np.max(np.abs(value))), 1e-30)
        assert np.max(np.abs(batched[key] - value)) <= 1e-6 * scale, key


@pytest.mark.parametrize("kind", ["fibres", "turbulence"])
def test_scene_in_batch_matches_scene_alone(device, kind):
    """Two scenes that differ in run-time numbers (bending stiffness; forcing target and seed), advanced as one
    batch, end where each ends alone: populations, sphere state and forcing state to round-off."""
    if kind == "fibres":
        scenes, steps = harmonise_substeps([fibre_scene(0.5), fibre_scene(3.0)]), 20
    else:
        scenes, steps = [turbulence_scene(0.02, 1), turbulence_scene(0.03, 2)], 30
    alone = []
    for scene in scenes:
        sim = Simulation(scene, device)
        sim.advance(steps)
        alone.append(final_state(sim, 0))
    batch = Simulation(scenes, device)
    batch.advance(steps)
    for b in range(2):
        assert_same(alone[b], final_state(batch, b))
    # the two scenes really differ, so the comparison above can fail
    key = "position" if kind == "fibres" else "populations"
    assert np.max(np.abs(alone[0][key] - alone[1][key])) > 1e-4


@pytest.mark.parametrize("joint_solve", ["host", "device"])
def test_scenes_of_a_batch_take_their_own_contact_substeps(device, joint_solve):
    """With the adaptive contact sub-steps every scene of a batch plans its own count: a fibre bent to within the
    engage gap of touching (its steps run the repulsion's 36 sub-steps) beside a straight one (1 sub-step) ends as
    each ends alone, to round-off, with either joint solve. (One count for the whole batch, the old behaviour, moved
    the straight fibre by 1e-4 of its position and its hydrodynamic torque by 8 % in six steps.)"""
    def scene(bend):
        return load_scene(QUICKSTART, FIBRE[:2] + [f"fibres.bend_angle={bend}", "fibres.stiffness_star=1.0"])

    execution = Execution(device, joint_solve=joint_solve)

    scenes = harmonise_substeps([scene(130.0), scene(0.0)])
    alone, counts = [], []
    for s in scenes:
        sim = Simulation(s, execution)
        particles = sim.spheres.particles
        particles.contacts.update(sim.spheres.position)  # (the first advance lists the pairs again)
        _, gaps = pair_gaps(sim.spheres.position.numpy(), particles.radius, particles.contacts.pairs.pair_array(),
                            particles.box, particles.walls)
        counts.append(particles.substeps if np.any(gaps < particles.contacts.params.engage_gap)
                      else particles.quiet_substeps)
        sim.advance(6)
        alone.append(final_state(sim, 0))
    assert counts[0] > counts[1] == 1  # the two scenes' first steps run different counts
    batch = Simulation(scenes, execution)
    batch.advance(6)
    if batch.spheres.particles.device_fibres is not None:  # the device's per-scene schedule
        assert list(batch.spheres.particles.contacts.schedule.numpy()) == counts
    for b in range(2):
        assert_same(alone[b], final_state(batch, b))


def test_batched_run_writes_each_scene_as_alone(device, tmp_path):
    """run_scenes writes every scene's folder as run_scene would: the same time series, to round-off."""
    scenes = [turbulence_scene(0.02, 1), turbulence_scene(0.03, 2)]
    summaries = run_scenes([(s, derive(s), tmp_path / f"batch{b}") for b, s in enumerate(scenes)], device,
                           quiet=True)
    assert [s["status"] for s in summaries] == ["finished", "finished"]
    assert all(s["batch"] == 2 for s in summaries)
    for b, scene in enumerate(scenes):
        run_scene(scene, derive(scene), device, tmp_path / f"alone{b}", quiet=True)
        for name in ("timeseries.csv", "turbulence.csv"):
            rows = [list(csv.DictReader(open(tmp_path / f"{where}{b}" / name))) for where in ("alone", "batch")]
            assert len(rows[0]) == len(rows[1]) > 2
            for r0, r1 in zip(*rows, strict=True):
                for k in ("kinetic_energy", "mass", "u_rms", "injected_energy"):
                    if k in r0:
                        assert float(r1[k]) == pytest.approx(float(r0[k]), rel=1e-6, abs=1e-12), (name, k)
        assert (tmp_path / f"batch{b}" / "checkpoint.h5").exists()


def test_unstable_scene_stops_alone(device, tmp_path):
    """A scene of a batch that diverges stops with its message; the other finishes, as a smaller batch."""
    def scene(force):  # a body force on a periodic box: 1e-3 runs away past the lattice speed limit in ~300 steps
        return scene_from_dict({"domain": {"shape": [8, 8, 8]}, "fluid": {"tau": 0.8, "body_force": [force, 0, 0]},
                                "run": {"steps": 400, "diagnostics_every": 20},
                                "output": {"checkpoint_every": 100, "snapshot_every": 20, "render": False}},
                               f"force-{force}")
    good, bad = scene(1e-6), scene(1e-3)
    summaries = run_scenes([(s, derive(s), tmp_path / n) for s, n in ((bad, "bad"), (good, "good"))], device,
                           quiet=True)
    assert summaries[0]["status"] == "unstable" and "lattice speed" in summaries[0]["message"]
    assert 100 < summaries[0]["steps"] < 400 and "checkpoint is kept" in summaries[0]["message"]
    assert summaries[1]["status"] == "finished" and summaries[1]["steps"] == 400
    alone = run_scene(good, derive(good), device, tmp_path / "alone", quiet=True)
    assert summaries[1]["final"]["momentum_x"] == pytest.approx(alone["final"]["momentum_x"], rel=1e-6)
    # the survivor writes what it writes alone, at the step where its partner failed too
    names = [sorted(p.name for p in (tmp_path / where / "snapshots").glob("*.h5")) for where in ("good", "alone")]
    assert names[0] == names[1]
    rows = [(tmp_path / where / "timeseries.csv").read_text().splitlines() for where in ("good", "alone")]
    assert len(rows[0]) == len(rows[1])


def test_fresh_scene_cannot_join_a_resumed_batch(device, tmp_path):
    """Scenes of a batch continue from one step: a fresh scene beside a resumed one is refused, not run short."""
    first, second = turbulence_scene(0.02, 1), turbulence_scene(0.03, 2)
    run_scene(first, derive(first), device, tmp_path / "a", quiet=True)
    with pytest.raises(ValueError, match="continue from one step"):
        run_scenes([(first, derive(first), tmp_path / "a"), (second, derive(second), tmp_path / "b")], device,
                   quiet=True, resume=[True, False])


def test_structure_decides_the_batch():
    """Scenes that differ in run-time numbers share a structure; a different lattice does not, and the refusal
    names the key."""
    a, b = fibre_scene(0.5), fibre_scene(3.0)
    assert structure_key(a, derive(a), substeps=False) == structure_key(b, derive(b), substeps=False)
    c = load_scene(QUICKSTART, FIBRE + ["fibres.stiffness_star=0.5", "domain.shape=[40,24,32]",
                                       "fibres.positions=[[19.5,11.5,15.5]]"])
    with pytest.raises(ValueError, match="domain.shape"):
        check_batchable([a, c], [derive(a), derive(c)])
    assert group([a, b, c], [derive(s) for s in (a, b, c)], substeps=False) == [[0, 1], [2]]


def test_sweep_batches(tmp_path):
    """The sweep puts scenes of one structure into batches of the requested size, sub-steps harmonised."""
    points = plan(QUICKSTART, ["fibres.stiffness_star=0.5,3,100", "domain.shape=[48,24,32],[40,24,32]"],
                  tuple(FIBRE + ["fibres.positions=[[19.5,11.5,15.5]]"]))
    plan_ = batches(points, "cpu", batch=2)
    assert [len(b) for b in plan_] == [2, 1, 2, 1]
    for chunk in plan_:
        assert len({p.scene.domain.shape for p in chunk}) == 1
    # one sub-step count per structure group, whatever shares a batch or was finished before
    counts = {p.name: p.derived.substeps for chunk in plan_ for p in chunk}
    assert len({counts[p.name] for p in points if p.scene.domain.shape == (48, 24, 32)}) == 1
    again = {p.name: p.derived.substeps for chunk in batches(points, "cpu", batch=3, skip={points[-1].name})
             for p in chunk}
    assert all(again[name] == counts[name] for name in again)
