"""`warpfibre study` end to end at a toy size (the pipeline: spin-up, batched sweep, averages, figures), and its
analysis helpers against hand computations."""

import csv
import json
import math

import numpy as np

from warpfibre.apps.study import CASES, StudySize, batch_mean, run_study, unwrap_chain

TOY = StudySize(shape=24, radius=3.0, spheres=2, reynolds_rms=8.0, radius_over_eta=4.0, spinup=0.5, sample=1.0,
                release=0.25, joint_solve="device")


def test_study_pipeline_at_toy_size(device, tmp_path):
    results = run_study(TOY, device, tmp_path, say=lambda *a: None)
    assert [c["case"] for c in results["cases"]] == [name for name, _, _ in CASES]
    assert all(r["status"] == "finished" and r["batch"] == len(CASES) for r in results["sweep"])
    by_case = {c["case"]: c for c in results["cases"]}
    # a ball joint passes no torque; a weld does not bend
    assert by_case["gamma-0"]["joint_torque"] == 0.0
    assert by_case["stiff"]["psi_mean_deg"] < 1e-3
    assert by_case["gamma-56.8"]["joint_torque"] > 0.0
    # psi_max from cos(psi_max / 2) = a / j with j / a = 1.2
    assert math.isclose(by_case["gamma-0"]["psi_max_deg"], np.degrees(2 * np.arccos(1 / 1.2)), rel_tol=1e-6)
    # the averages are those of the case's own fibres.csv after the release, in Stokes drags
    turnover = results["eddy_turnover_time"]
    with open(tmp_path / "sweep" / "gamma-1.78" / "fibres.csv") as handle:
        rows = [r for r in csv.DictReader(handle) if float(r["step"]) >= TOY.release * turnover]
    force = np.mean([float(r["joint_force_mean"]) for r in rows])
    case = by_case["gamma-1.78"]
    assert math.isclose(case["joint_force"], force, rel_tol=1e-12)
    run = json.loads((tmp_path / "sweep" / "gamma-1.78" / "run.json").read_text())
    nu = run["derived"]["fluid"]["viscosity"]
    assert math.isclose(case["joint_force_stokes"], force / (6 * math.pi * nu * 3.0 * 0.02), rel_tol=1e-9)
    assert (tmp_path / "study.csv").exists() and json.loads((tmp_path / "study.json").read_text())["cases"]
    assert len(results["figures"]) == 4 and all((tmp_path / f).exists() for f in results["figures"])
    # run again with --resume: every case finished, so nothing runs (no checkpoint rewritten) and the averages are
    # the same
    checkpoints = sorted((tmp_path / "sweep").glob("*/checkpoint.h5"))
    written = [p.stat().st_mtime_ns for p in checkpoints]
    again = run_study(TOY, device, tmp_path, resume=True, say=lambda *a: None)
    assert [c["joint_force"] for c in again["cases"]] == [c["joint_force"] for c in results["cases"]]
    assert len(checkpoints) == len(CASES) and [p.stat().st_mtime_ns for p in checkpoints] == written


def test_batch_mean_and_chain_unwrapping():
    values = np.repeat([1.0, 2.0, 3.0, 4.0, 5.0], 4)
    mean, err = batch_mean(values, batches=5)
    assert mean == 3.0 and math.isclose(err, np.std([1, 2, 3, 4, 5], ddof=1) / math.sqrt(5))
    box = np.array([20.0, 20.0, 20.0])
    chain = np.array([[18.0, 1.0, 5.0], [1.0, 1.0, 5.0], [4.0, 19.0, 5.0]])  # crosses x = 20 and y = 0
    assert np.allclose(unwrap_chain(chain, box), [[18, 1, 5], [21, 1, 5], [24, -1, 5]])
