"""Scenes: every scenario runs; bad input is refused with one clear message before anything is written."""

import json
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from conftest import ROOT
from warpfibre.apps.cli import EXIT_BAD_INPUT, main
from warpfibre.setup.derive import derive
from warpfibre.setup.scene import SceneError, load_scene, scene_from_dict

SCENARIOS = sorted((ROOT / "scenarios").glob("*.toml"))


def small_overrides(path):
    """Reduced size for a scenario: at most 12 nodes per axis (spheres: a = 3 in 16 nodes), a few steps."""
    steps = ["run.steps=6", "run.diagnostics_every=3"]
    if tomllib.loads(path.read_text()).get("initial", {}).get("kind") == "checkpoint":
        steps.append("initial.kind=random")  # a scene that starts from a spin-up's checkpoint starts here from noise
    scene = load_scene(path, steps)
    if scene.spheres is None and not scene.fibres:
        return [f"domain.shape={[min(n, 12) for n in scene.domain.shape]}", *steps]
    shape = [min(n, 16) for n in scene.domain.shape]
    centre = [n / 2 - 0.5 for n in shape]
    if scene.fibres:  # two spheres of a = 3 along x
        shape = [32] * 3 if scene.turbulence else [32, *shape[1:]]  # a random start needs a cubic box
        centre = [n / 2 - 0.5 for n in shape]
        if scene.fibres[0].arrangement == "random":  # a suspension: its volume fraction, or two fibres
            count = [] if scene.fibres[0].volume_fraction else ["fibres.count=2"]
            return [f"domain.shape={shape}", "spheres.radius=3.0", "fibres.spheres=2", *count, *steps]
        return [f"domain.shape={shape}", "spheres.radius=3.0", "fibres.spheres=2", f"fibres.positions=[{centre}]",
                "fibres.directions=[[1.0, 0.0, 0.0]]", *steps]
    return [f"domain.shape={shape}", "spheres.radius=3.0", f"spheres.positions=[{centre}]", *steps]


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_every_scenario_runs_reduced(path, tmp_path, device, capsys):
    code = main(["run", str(path), "--device", device, "--out", str(tmp_path), "--quiet", *sum(
        (["--set", o] for o in small_overrides(path)), [])])
    assert code == 0
    record = json.loads((tmp_path / "run.json").read_text())
    assert record["summary"]["status"] == "finished" and record["summary"]["steps"] == 6
    assert "tau" in record["derived"]["numbers"] and "mach" in record["derived"]["numbers"]
    assert (tmp_path / "timeseries.csv").read_text().startswith("step,mass")


def test_shear_startup_prints_summary_and_writes_results(tmp_path, device, capsys):
    code = main(["run", str(ROOT / "scenarios/shear_startup.toml"), "--device", device, "--out", str(tmp_path),
                 "--set", "run.steps=400"])
    out = capsys.readouterr().out
    assert code == 0
    assert "tau = 0.8" in out and "shear_reynolds" in out and "finished: 400 steps" in out
    for name in ("run.json", "timeseries.csv", "snapshots/series.xdmf", "snapshots/snapshot_000400.h5", "profile.csv"):
        assert (tmp_path / name).exists()
    summary = json.loads((tmp_path / "run.json").read_text())["summary"]
    assert summary["profile_error"] < 0.01


def test_quickstart_fibre_reports_joints(tmp_path, device, capsys):
    """The README's main job, shortened: a fibre in shear writes its joint angles and forces."""
    code = main(["run", str(ROOT / "scenarios/quickstart.toml"), "--device", device, "--out", str(tmp_path),
                 "--set", "run.steps=200"])
    out = capsys.readouterr().out
    assert code == 0 and "fibre 0 at step 200: psi-bar" in out
    fibres = np.genfromtxt(tmp_path / "fibres.csv", delimiter=",", names=True)
    joints = np.genfromtxt(tmp_path / "joints.csv", delimiter=",", names=True)
    assert len(fibres) == 3 and len(joints) == 6  # steps 0, 100, 200; two joints each
    assert np.all(np.isfinite(joints["force_magnitude"])) and joints["force_magnitude"][-1] > 0
    assert fibres["psi_max_deg"][0] == pytest.approx(2 * np.degrees(np.arccos(1 / 1.2)))
    # run.json carries the fibre results: the last row, and the mean over the three diagnostics steps
    (entry,) = json.loads((tmp_path / "run.json").read_text())["summary"]["fibres"]
    assert entry["step"] == 200 and entry["psi_mean_deg"] == pytest.approx(fibres["psi_mean_deg"][-1], rel=1e-8)
    assert entry["joint_force_mean_time_mean"] == pytest.approx(fibres["joint_force_mean"].mean(), rel=1e-8)


def test_fibre_summary_takes_each_fibre_at_the_last_step():
    """Rows of two fibres over two diagnostics steps (fibre_tables' order: step by step, fibre by fibre): each fibre
    gets its own last values and time means (the printed line once showed the last row, fibre 1, as fibre 0)."""
    from warpfibre.apps.runner import fibre_summary

    def row(step, fibre, psi):
        return {"step": step, "fibre": fibre, "psi_mean_deg": psi, "psi_largest_deg": 2 * psi, "psi_max_deg": 67.1,
                "joint_force_mean": 10 * psi, "joint_torque_mean": 0.0}

    rows = [row(0, 0, 1.0), row(0, 1, 5.0), row(100, 0, 3.0), row(100, 1, 7.0)]
    first, second = fibre_summary(rows)
    assert (first["fibre"], first["step"], first["psi_mean_deg"], first["psi_mean_deg_time_mean"]) == (0, 100, 3.0, 2.0)
    assert (second["fibre"], second["psi_mean_deg"], second["joint_force_mean_time_mean"]) == (1, 7.0, 60.0)


BAD = [
    ({"fluid": {"tau": 0.5}}, "fluid.tau", "> 0.5"),
    ({"fluid": {"tau": "fast"}}, "fluid.tau", "a number"),
    ({"fluid": {"taux": 0.8}}, "fluid.taux", "unknown key"),
    ({"fluids": {"tau": 0.8}}, "fluids", "unknown section"),
    ({"domain": {"shape": [32, 0, 32]}}, "domain.shape", ">= 1"),
    ({"domain": {"shape": [32, 32]}}, "domain.shape", "a list of 3 integers"),
    ({"domain": {"shape": [32, 32.5, 32]}}, "domain.shape", "a list of 3 integers"),
    ({"fluid": {"collision": "mrt"}}, "fluid.collision", "one of 'trt', 'bgk'"),
    ({"initial": {"kind": "uniform", "velocity": [0.2, 0, 0]}}, "initial.velocity", "Mach"),
    ({"domain": {"walls": "z"}, "shear": {"rate": 0.02}}, "shear.rate", "Mach"),
    ({"domain": {"walls": "z"}, "fluid": {"tau": 0.6, "body_force": [1e-3, 0, 0]}}, "fluid.body_force", "Mach"),
    ({"fluid": {"tau": 0.8, "viscosity": 0.1}}, "fluid.viscosity", "only one of"),
    ({"shear": {"rate": 1e-4}}, "domain.walls", "a shear needs walls"),
    ({"domain": {"walls": "z"}, "walls": {"upper_velocity": [0, 0, 0.01]}}, "walls.upper_velocity", "tangential"),
    ({"domain": {"walls": "xz"}, "walls": {"x_upper": [0.01, 0, 0]}}, "walls.x_upper", "tangential"),
    ({"domain": {"walls": "xx"}}, "domain.walls", "one of 'none', 'x'"),
    ({"domain": {"walls": "xw"}}, "domain.walls", "'xyz'"),
    ({"domain": {"walls": "z"}, "walls": {"x_lower": [0, 0.01, 0]}}, "walls.x_lower", "only on a wall axis"),
    ({"domain": {"walls": "none"}, "walls": {"z_upper": [0.01, 0, 0]}}, "walls.z_upper", "only with walls"),
    ({"domain": {"walls": "xz"}, "walls": {"upper_velocity": [0, 0.01, 0]}}, "walls.upper_velocity",
     "only with one wall axis"),
    ({"domain": {"walls": "z"}, "walls": {"upper_velocity": [0.01, 0, 0], "z_upper": [0.01, 0, 0]}},
     "walls.upper_velocity", "give this face once"),
    ({"domain": {"walls": "xz"}, "shear": {"rate": 1e-4}}, "domain.walls", "one axis with [shear]"),
    ({"domain": {"walls": "xz"}, "initial": {"kind": "couette"}}, "initial.kind", "one wall axis"),
    ({"domain": {"walls": "xyz"}, "walls": {"z_upper": [0.2, 0, 0]}}, "walls.z_upper", "Mach"),
    ({"run": {"steps": True}}, "run.steps", "an integer"),
]


@pytest.mark.parametrize("data, key, allowed", BAD, ids=[b[1] + "-" + b[2] for b in BAD])
def test_bad_input_message(data, key, allowed):
    with pytest.raises(SceneError) as error:
        derive(scene_from_dict(data, "bad.toml"))
    message = str(error.value)
    assert message.startswith(f"bad.toml: {key} = ") and allowed in message


def test_bad_input_from_the_command_line_writes_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["run", str(ROOT / "scenarios/quickstart.toml"), "--out", str(out), "--set", "fluid.tau=0.4"])
    err = capsys.readouterr().err
    assert code == EXIT_BAD_INPUT
    assert "quickstart.toml with --set fluid.tau=0.4: fluid.tau = 0.4 is refused: must be a number > 0.5" in err
    assert "Traceback" not in err and not out.exists()


def test_override_unknown_key_and_bad_form(tmp_path, capsys):
    assert main(["run", str(ROOT / "scenarios/quickstart.toml"), "--out", str(tmp_path / "o"), "--set",
                 "fluid.tua=0.8"]) == EXIT_BAD_INPUT
    assert "fluid.tua = 0.8 is refused: unknown key; [fluid] takes tau" in capsys.readouterr().err
    assert main(["run", str(ROOT / "scenarios/quickstart.toml"), "--set", "tau"]) == EXIT_BAD_INPUT
    assert "section.key=value" in capsys.readouterr().err
    assert main(["run", str(tmp_path / "missing.toml")]) == EXIT_BAD_INPUT
    assert "must be a TOML scene file (no such file); the shipped scenes are" in capsys.readouterr().err


def test_overrides_apply_with_toml_values():
    scene = load_scene(ROOT / "scenarios/shear_startup.toml", ["fluid.tau=0.9", "domain.shape=[8,8,8]",
                                                             "fluid.collision=bgk"])
    assert scene.fluid.tau == 0.9 and scene.domain.shape == (8, 8, 8) and scene.fluid.collision == "bgk"


def test_dimensionless_targets_derive_lattice_values():
    """Re = U L / nu fixes nu; a shear Reynolds number fixes the shear rate and the wall speeds."""
    d = derive(scene_from_dict({"flow": {"reynolds": 10, "velocity": 0.02, "length": 50},
                                "domain": {"shape": [8, 8, 20], "walls": "z"},
                                "shear": {"reynolds": 0.05, "length": 6}}))
    assert d.fluid.viscosity == pytest.approx(0.1)
    assert d.fluid.tau == pytest.approx(0.8)
    assert d.fluid.shear_rate == pytest.approx(0.05 * 0.1 / 36)
    assert d.fluid.wall_velocities[2][1][0] == pytest.approx(0.5 * d.fluid.shear_rate * 20)
    assert d.numbers["shear_reynolds"] == pytest.approx(0.05)


def test_trt_magic_and_bgk_rates():
    d = derive(scene_from_dict({"fluid": {"tau": 0.6}}))
    assert d.fluid.magic == pytest.approx(3 / 16) and 1 / d.fluid.omega_minus == pytest.approx(0.5 + (3 / 16) / 0.1)
    b = derive(scene_from_dict({"fluid": {"tau": 0.6, "collision": "bgk"}}))
    assert b.fluid.omega_minus == b.fluid.omega_plus
    assert any("fragile" in w for w in derive(scene_from_dict({"fluid": {"tau": 0.505, "collision": "bgk"}})).warnings)


def test_python_dash_m_works_like_the_console_script():
    result = subprocess.run([sys.executable, "-m", "warpfibre", "info", "--keys"], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0 and "[fluid]" in result.stdout and "magic" in result.stdout


def test_bench_writes_json(tmp_path, device):
    code = main(["bench", "lbm", "--sizes", "8", "--device", device, "--seconds", "0.05", "--out", str(tmp_path)])
    assert code == 0
    result = json.loads((tmp_path / "bench-lbm.json").read_text())
    assert result["copy_bandwidth_bytes_per_s"] > 0
    assert {(c["collision"], c["force_field"]) for c in result["cases"]} == {("trt", False), ("bgk", False),
                                                                             ("trt", True), ("bgk", True)}
    assert all(c["mlups"] > 0 and c["bytes_per_node"] in (152, 164) for c in result["cases"])


def test_unstable_run_stops_with_a_clear_message(tmp_path, capsys):
    """BGK at tau = 0.5001 with a strong vortex diverges: the run stops, says so and exits 3."""
    code = main(["run", str(ROOT / "scenarios/taylor_green.toml"), "--out", str(tmp_path), "--set", "fluid.tau=0.5001",
                 "--set", "fluid.collision=bgk", "--set", "initial.amplitude=0.15", "--set", "domain.shape=[16,16,1]",
                 "--set", "run.steps=4000"])
    out = capsys.readouterr().out
    assert code == 3
    assert "unstable at step" in out and "raise tau" in out
    assert json.loads((tmp_path / "run.json").read_text())["summary"]["status"] == "unstable"


def test_bench_spheres_and_fibres_write_json(tmp_path, device):
    assert main(["bench", "spheres", "--sizes", "24", "--count", "2", "--radius", "3", "--device", device,
                 "--seconds", "0.05", "--out", str(tmp_path)]) == 0
    spheres = json.loads((tmp_path / "bench-spheres.json").read_text())
    assert spheres["markers"] > 0 and spheres["step_ms"] > 0 and "ib_percent_of_lbm" in spheres
    assert main(["bench", "fibres", "--sizes", "48", "--count", "1", "--radius", "3", "--device", device,
                 "--seconds", "0.05", "--bending-stiffness", "60", "--out", str(tmp_path)]) == 0
    fibres = json.loads((tmp_path / "bench-fibres.json").read_text())
    assert fibres["bending_stiffness"] == 60.0
    assert {c["joint_solve"] for c in fibres["cases"]} == {"device", "host"}
    contact_rows = [c for c in fibres["cases"] if c["contacts"]]
    assert [c["contacts"] for c in contact_rows] == ["plain", "friction", "cohesion"]
    assert all("contact_stage_ms" in c and c["substeps_ran"] >= c["quiet_substeps"] for c in contact_rows)


def test_bench_suspension_reports_the_step_against_the_bare_lbm_step(tmp_path, device):
    """The suspension bench in its CPU size (64^3, 16 six-sphere fibres of a = 6 in turbulence with contacts): the
    full step over the bare LBM step, the contact stage's share, the memory per sphere, with the targets beside."""
    assert main(["bench", "suspension", "--device", device, "--seconds", "0.05", "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "bench-suspension.json").read_text())
    assert result["size"] == 64 and result["fibres"] == 16 and result["spheres"] == 96
    assert result["step_target"] == 1.6 and result["contact_target"] == 0.15  # no timing is asserted
    assert np.isfinite(result["step_over_bare"]) and np.isfinite(result["contact_stage_ms"])
    assert 1e3 < result["bytes_per_sphere"] < 1e7 and result["substeps"] >= result["substeps_ran"] >= 1


def test_bench_fibres_refuses_a_negative_bending_stiffness(capsys):
    assert main(["bench", "fibres", "--device", "cpu", "--bending-stiffness", "-1"]) == EXIT_BAD_INPUT
    assert "--bending-stiffness -1.0 is refused: must be a finite number >= 0" in capsys.readouterr().err


def test_timing_the_contact_stage_leaves_the_scene_as_it_was(device):
    """bench.time_contact_stage runs the coupled particle block (which makes the loads from the IB sums) on copies:
    every sphere array, the recorded hydrodynamic loads and the internal momenta included, is as it was, so the rows
    after it time the same scene. (What the timing measures is the bench's business, not this test's.)"""
    from test_fibres_in_fluid import fibre_scene

    from warpfibre.apps.bench import time_contact_stage
    from warpfibre.core.execution import Execution
    from warpfibre.core.simulation import Simulation

    fibres = {"bending_stiffness": 5.0, "count": 2, "positions": [[17.5, 8.5, 11.5], [17.5, 15.0, 11.5]],
              "directions": [[1.0, 0.0, 0.0]]}
    sim = Simulation(fibre_scene(fibres=fibres, contacts={}), Execution(device, joint_solve="device"))
    sim.advance(3)
    sp = sim.spheres
    names = ("position", "velocity", "angular_velocity", "orientation", "hydro_force", "hydro_torque",
             "load_force", "effective_mass", "internal_linear_previous", "velocity_change")
    before = {name: getattr(sp, name).numpy().copy() for name in names}
    _, ran = time_contact_stage(sim, device, 0.01)
    assert ran >= 1
    for name in names:
        assert np.array_equal(getattr(sp, name).numpy(), before[name]), name


def test_bench_batch_runs_the_study_scene_without_its_spin_up(tmp_path, device):
    """The study scene starts from a spin-up checkpoint; the batch bench starts it from a random field instead."""
    assert main(["bench", "batch", "--sizes", "48", "--count", "2", "--radius", "3", "--device", device,
                 "--seconds", "0.05", "--out", str(tmp_path)]) == 0
    batch = json.loads((tmp_path / "bench-batch.json").read_text())
    assert batch["scenes"] == 2 and len(batch["solo_ms"]) == 2 and batch["batched"]["ms_per_step_of_all"] > 0


def test_snapshot_of_a_fibre_run_holds_joints_scene_and_versions(tmp_path, device):
    from warpfibre.io.snapshots import list_snapshots, read_snapshot

    assert main(["run", str(ROOT / "scenarios/quickstart.toml"), "--device", device, "--out", str(tmp_path),
                 "--set", "run.steps=20", "--set", "output.render=false", "--quiet"]) == 0
    snap = read_snapshot(list_snapshots(tmp_path / "snapshots")[-1])
    particles = snap["particles"]
    assert particles["positions"].shape == (3, 3) and particles["joint_force"].shape == (2, 3)
    assert list(particles["fibre_length"]) == [3] and particles["joint_angle"].shape == (2,)
    assert snap["attributes"]["versions"]["warp-lang"] != "not installed"
    assert snap["attributes"]["scene"]["fibres"][0]["spheres"] == 3


def test_the_quickstart_stays_stable_for_three_times_its_run(tmp_path, device):
    """The shipped quickstart went unstable when run 1.5 times longer (its flexible chain folded onto itself: spheres
    overlapping at step 4600 of 6000); with its [contacts] it runs three times its strain. At reduced size (a = 3 in
    36 x 18 x 24, the same shear Reynolds number a^2 rate / nu = 0.2, so the rate is (4/3)^2 the shipped one) the
    shipped run's strain of 6.25 three times over is 5063 steps; the run must finish every health check, the fibre
    bending on the way (the rods of the pictures show it)."""
    scene = load_scene(ROOT / "scenarios/quickstart.toml")
    shipped_strain = derive(scene).fluid.shear_rate * scene.run.steps
    overrides = ["spheres.radius=3.0", "shear.length=3.0", "domain.shape=[36,18,24]",
                 "fibres.positions=[[17.5,8.5,11.5]]", "output.render=false", "output.snapshot_fields=slices"]
    small = load_scene(ROOT / "scenarios/quickstart.toml", overrides)
    steps = int(np.ceil(3 * shipped_strain / derive(small).fluid.shear_rate))
    assert 5000 < steps < 5200
    code = main(["run", str(ROOT / "scenarios/quickstart.toml"), "--device", device, "--joint-solve", "device",
                 "--out", str(tmp_path), "--quiet", "--steps", str(steps), *sum((["--set", o] for o in overrides), [])])
    summary = json.loads((tmp_path / "run.json").read_text())["summary"]
    assert code == 0 and summary["status"] == "finished" and summary["steps"] == steps, summary.get("message")
    fibre = summary["fibres"][0]
    assert fibre["psi_largest_deg_time_mean"] > 5.0  # it bent
