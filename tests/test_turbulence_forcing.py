"""Linear forcing (METHOD.md §6): the injected power 2 A k, the mean left alone, the energy budget, the controller,
resume and the spin-up reused, and the scene checks. On the CPU at 16^3-32^3."""

import csv

import numpy as np
import pytest

from warpfibre.apps.runner import TIME_BUDGET, run_scene, start_simulation
from warpfibre.core.simulation import Simulation
from warpfibre.core.turbulence import random_solenoidal_field
from warpfibre.io.checkpoint import check_start_file, load_checkpoint, write_checkpoint
from warpfibre.kernels import forcing as kf
from warpfibre.setup.derive import derive
from warpfibre.setup.scene import SceneError, scene_from_dict


def forced_scene(n=32, scheme="rm", hold="dissipation", nu=0.01, eps=3e-6, u=0.02, kp=2, **more):
    data = {"domain": {"shape": [n, n, n]}, "fluid": {"viscosity": nu},
            "turbulence": {"scheme": scheme, "hold": hold, "dissipation": eps, "rms_velocity": u},
            "initial": {"kind": "random", "wavenumber": kp}, "output": {"render": False}}
    for section, values in more.items():
        data.setdefault(section, {}).update(values)
    return scene_from_dict(data)


def energy(sim):
    return 0.5 * float(sim.fluid.turbulence_sums()["component_variance"][0].sum())


def test_forcing_grows_a_shear_wave_at_rate_A(device):
    """A known field, u_x = U sin(2 pi y / L): RM forcing adds A to its decay rate nu k^2, so its energy gains 2 A k
    per step over the unforced wave (to 0.5 %; the wave is an exact solution of the forced equations)."""
    base = {"domain": {"shape": [32, 32, 4]}, "fluid": {"viscosity": 0.01},
            "initial": {"kind": "shear_wave", "amplitude": 0.02}}
    forced = Simulation(scene_from_dict({**base, "turbulence": {"scheme": "rm", "hold": "dissipation",
                                                                "dissipation": 3e-6, "rms_velocity": 0.02}}), device)
    free = Simulation(scene_from_dict(base), device)
    coefficient = forced.derived.fluid.turbulence.forcing_coefficient
    rates = []
    for sim in (forced, free):
        sim.advance(100)  # past the start-up transient
        k0 = energy(sim)
        sim.advance(100)
        rates.append(np.log(energy(sim) / k0) / 200.0)  # d ln u / dt
    assert rates[0] - rates[1] == pytest.approx(coefficient, rel=0.005)
    assert -rates[1] == pytest.approx(0.01 * (2 * np.pi / 32) ** 2, rel=0.005)  # and the wave decays as it should


def test_injected_energy_is_2_A_k_summed(device):
    """The device's account of the work done, sum <f.u> / <rho>, equals 2 A k summed over the steps (RM): exactly
    when the forcing updates every step, and to 1e-4 with an update every 8 steps (the power between updates is
    interpolated); with CB the injected power is 2 A k0 = eps_target at every step (to the smoothing of k)."""
    sim = Simulation(forced_scene(scheme="rm", turbulence={"update_every": 1}), device)
    coefficient = sim.derived.fluid.turbulence.forcing_coefficient
    total = 0.0
    for _ in range(20):
        total += 2.0 * coefficient * energy(sim)
        sim.advance(1)
    assert sim.forcing()[0, kf.INJECTED] == pytest.approx(total, rel=1e-3)
    sparse = Simulation(forced_scene(scheme="rm", turbulence={"update_every": 8}), device)
    sparse.advance(40)  # the random start's fastest decay is over by then
    start, total = sparse.forcing()[0, kf.INJECTED], 0.0
    for _ in range(64):
        total += 2.0 * coefficient * energy(sparse)
        sparse.advance(1)
    assert sparse.forcing()[0, kf.INJECTED] - start == pytest.approx(total, rel=1e-4)
    cb = Simulation(forced_scene(scheme="cb", hold="dissipation", eps=3e-6), device)
    cb.advance(100)  # past the start-up transient
    powers = []
    for _ in range(5):
        cb.advance(7)
        powers.append(cb.forcing()[0, kf.POWER])
    assert np.allclose(powers, 3e-6, rtol=0.02)  # A_eff divides by k smoothed over 16 steps, k decays meanwhile


@pytest.mark.parametrize("scheme", ["rm", "cb"])
def test_mean_velocity_is_left_alone(device, scheme):
    """With a mean flow on top of the fluctuations, the forcing acts on u - <u> only: the mean stays put."""
    scene = forced_scene(n=16, scheme=scheme)
    sim = Simulation(scene, device)
    mean = np.array([0.01, -0.004, 0.002])
    u = random_solenoidal_field(16, 0.02, 2, seed=3) + mean
    sim.fluid.initialise(u.astype(np.float32))
    sim.advance(200)
    sums = sim.fluid.turbulence_sums()
    assert np.allclose(sums["mean_velocity"][0], mean, rtol=0, atol=1e-7)
    assert np.allclose(sim.forcing()[0, kf.MEAN_X:kf.MEAN_Z + 1], mean, rtol=0, atol=1e-7)


def test_energy_budget_closes(device):
    """dk/dt = injected power - eps over 400 steps of forced flow, with eps = 2 nu <S:S> from the velocity gradients
    (the budget's three terms measured independently), within 2 % of the dissipated energy.

    Measured: 1.1 % at nu = 0.02; at nu = 0.01 the lattice keeps about 2.4 % less of the injected energy than the
    continuum budget says (with BGK and TRT alike, so not the TRT odd modes): an O(dx^2) effect of forcing the
    small scales of a 32^3 field, smaller where the energy sits at larger scales."""
    nu, every = 0.02, 4
    sim = Simulation(forced_scene(scheme="cb", hold="energy", nu=nu, kp=1), device)
    sim.advance(100)  # past the start, whose populations carry no non-equilibrium part yet
    ks, eps, injected = [], [], []
    for _ in range(101):
        sums = sim.fluid.turbulence_sums()
        ks.append(0.5 * sums["component_variance"][0].sum())
        eps.append(2.0 * nu * sums["strain_square_gradient"][0])
        injected.append(sim.forcing()[0, kf.INJECTED])
        sim.advance(every)
    dissipated = np.trapezoid(eps, dx=every)
    closure = (ks[-1] - ks[0]) - (injected[-1] - injected[0] - dissipated)
    assert abs(closure) < 0.02 * dissipated
    assert injected[-1] - injected[0] > 0.5 * dissipated  # the forcing matters in this budget


def test_non_equilibrium_stress_matches_the_taylor_green_decay(device):
    """Away from tau = 1/2, eps from the non-equilibrium stress is the kinetic-energy decay rate (within 2 %)."""
    scene = scene_from_dict({"domain": {"shape": [32, 32, 1]}, "fluid": {"tau": 0.8},
                             "initial": {"kind": "taylor_green", "amplitude": 0.02}})
    sim = Simulation(scene, device)
    sim.advance(50)
    nu = sim.derived.fluid.viscosity
    k0 = energy(sim)
    sim.advance(1)
    eps = 2.0 * nu * sim.fluid.turbulence_sums()["strain_square"][0]
    sim.advance(1)
    assert eps == pytest.approx((k0 - energy(sim)) / 2.0, rel=0.01)


def test_controller_holds_the_energy(device):
    """hold = energy: k settles at its target 3/2 u'^2 from a start 40 % low, averaged over 10 T_L."""
    scene = forced_scene(n=24, scheme="cb", hold="energy", nu=0.01, eps=2e-6, u=0.02, initial={"rms": 0.015})
    sim = Simulation(scene, device)
    t = sim.derived.fluid.turbulence
    assert energy(sim) < 0.6 * t.target_energy
    sim.advance(int(12 * t.eddy_turnover_time))
    ks = []
    for _ in range(40):
        sim.advance(int(0.25 * t.eddy_turnover_time))
        ks.append(energy(sim))
    assert np.mean(ks) == pytest.approx(t.target_energy, rel=0.05)


def test_run_writes_statistics_and_resumes_to_the_bit(device, tmp_path):
    """A turbulence run writes turbulence.csv and the spectrum; a resumed run matches an uninterrupted one."""
    scene = forced_scene(n=16, scheme="cb", hold="energy", run={"steps": 60, "diagnostics_every": 20},
                         turbulence={"statistics_every": 10}, output={"checkpoint_every": 30})
    whole = run_scene(scene, derive(scene), device, tmp_path / "whole", quiet=True)
    assert whole["status"] == "finished"
    # where the run's time went: every part of the budget, the ones this run has non-zero, adding up to the run
    budget = whole["time_budget_seconds"]
    assert tuple(budget) == TIME_BUDGET and min(budget.values()) >= 0.0
    assert all(budget[k] > 0.0 for k in ("stepping", "diagnostics", "statistics", "checkpoints"))
    assert 0.7 * whole["run_seconds"] <= sum(budget.values()) <= whole["run_seconds"] + whole["finish_seconds"]
    rows = list(csv.DictReader(open(tmp_path / "whole" / "turbulence.csv")))
    assert [int(r["step"]) for r in rows] == list(range(0, 61, 10))
    assert (tmp_path / "whole" / "spectrum.csv").exists()
    half = scene_from_dict({**scene.to_dict(), "run": {"steps": 30, "diagnostics_every": 20}})
    run_scene(half, derive(half), device, tmp_path / "resumed", quiet=True)
    run_scene(scene, derive(scene), device, tmp_path / "resumed", quiet=True, resume=True)
    again = list(csv.DictReader(open(tmp_path / "resumed" / "turbulence.csv")))
    assert [r["step"] for r in again] == [r["step"] for r in rows]
    assert again[-1]["kinetic_energy"] == rows[-1]["kinetic_energy"]
    assert again[-1]["eps_budget"] == rows[-1]["eps_budget"]


def test_batch_projection_in_threads_equals_each_scene_projected_alone(device):
    """Fluid.remove_acoustic_part of scenes 0 and 2 of a batch of three (their FFTs in threads): each projected
    scene holds the fields of remove_acoustic_part on its own fields (to the float32 of the lattice), scene 1 keeps
    its populations exactly."""
    from warpfibre.core.turbulence import remove_acoustic_part

    scenes = [forced_scene(n=12, run={"seed": seed}) for seed in (1, 2, 3)]
    sim = Simulation(scenes, device)
    sim.advance(2)
    fluid = sim.fluid
    density, velocity = (np.array(a, dtype=np.float64) for a in fluid.fields())
    populations = fluid.populations.numpy().copy()
    fluid.remove_acoustic_part([0, 2])
    after_density, after_velocity = (np.array(a, dtype=np.float64) for a in fluid.fields())
    for b in (0, 2):
        rows = fluid.scene_rows(b)
        u, rho = remove_acoustic_part(velocity[rows], density[rows])
        assert np.abs(after_velocity[rows] - u).max() < 1e-6 * np.abs(u).max()
        assert np.abs(after_density[rows] - rho).max() < 1e-6
        assert np.abs(after_velocity[rows] - velocity[rows]).max() > 1e-6  # the projection changed it
    assert np.array_equal(fluid.populations.numpy()[:, fluid.scene_rows(1)], populations[:, fluid.scene_rows(1)])


def test_spin_up_is_reused(device, tmp_path):
    """initial.kind = checkpoint starts from another run's fluid (and its controller state)."""
    scene = forced_scene(n=16, scheme="cb", hold="energy")
    sim = Simulation(scene, device)
    sim.advance(30)
    write_checkpoint(sim.view(0), tmp_path)
    reused = scene_from_dict({**scene.to_dict(), "initial": {"kind": "checkpoint", "file": str(tmp_path)}})
    with pytest.raises(RuntimeError, match="not loaded yet"):  # the core reads no files: it waits for the fluid
        Simulation(reused, device).advance(1)
    other = start_simulation(reused, device)
    assert np.array_equal(other.fluid.populations.numpy(), sim.fluid.populations.numpy())
    state = other.forcing()[0]
    assert state[kf.GAIN] == sim.forcing()[0, kf.GAIN] and state[kf.INJECTED] == 0.0
    with pytest.raises(SceneError, match=r"a checkpoint of this scene's lattice \[16, 16, 8\] .* it holds \[16, 16, "
                       r"16\]"):  # refused where a run starts, before anything runs
        check_start_file(scene_from_dict({**reused.to_dict(), "domain": {"shape": [16, 16, 8]}}))


def test_paper_targets_give_the_papers_lattice_numbers():
    """a/eta = 8.1, Re_rms = 25, a = 6, u' = 0.02: nu = 0.0048, eps = 3.67e-7, A = 3.06e-4, T_L = 1089 (§6.3)."""
    scene = scene_from_dict({"domain": {"shape": [128, 128, 128]},
                             "turbulence": {"radius_over_eta": 8.1, "reynolds_rms": 25.0, "rms_velocity": 0.02}})
    d = derive(scene)
    t = d.fluid.turbulence
    assert d.fluid.viscosity == pytest.approx(0.0048)
    assert t.dissipation == pytest.approx(3.67e-7, rel=2e-3)
    assert t.forcing_coefficient == pytest.approx(3.06e-4, rel=2e-3)
    assert t.eddy_turnover_time == pytest.approx(1089, rel=2e-3)
    assert d.numbers["integral_scale_over_box"] == pytest.approx(0.170, abs=1e-3)


@pytest.mark.parametrize("change, key", [
    ({"domain": {"walls": "z"}}, "domain.walls"),
    ({"turbulence": {"reynolds_rms": None}}, "turbulence.reynolds_rms"),
    ({"fluid": {"tau": 0.6}}, "fluid.tau"),
    ({"turbulence": {"rms_velocity": 0.05}}, "turbulence.rms_velocity"),
    ({"turbulence": {"reynolds_rms": 400.0}}, "turbulence.reynolds_rms"),
    ({"initial": {"kind": "checkpoint"}}, "initial.file"),
])
def test_bad_turbulence_scenes_are_refused(change, key):
    data = {"domain": {"shape": [32, 32, 32]},
            "turbulence": {"radius_over_eta": 8.1, "reynolds_rms": 25.0, "rms_velocity": 0.02}}
    for section, values in change.items():
        data.setdefault(section, {}).update(values)
        data[section] = {k: v for k, v in data[section].items() if v is not None}
    with pytest.raises(SceneError, match=key.replace(".", r"\.")):
        derive(scene_from_dict(data))


def test_acoustic_projection_removes_sound_and_keeps_the_vortical_flow():
    """remove_acoustic_part: a longitudinal wave on a solenoidal field goes, the solenoidal field stays to round-off,
    and the density becomes its mean plus 3 p of the incompressible pressure (here checked for mass only)."""
    from warpfibre.core.turbulence import remove_acoustic_part

    n = 16
    u = random_solenoidal_field(n, 0.02, 2, seed=1)
    x = np.arange(n)
    wave = np.zeros_like(u)
    wave[..., 0] = 0.005 * np.sin(2 * np.pi * x / n)[:, None, None]
    rho = 1.0 + 0.002 * np.cos(2 * np.pi * x / n)[:, None, None] * np.ones((n, n, n))
    projected, density = remove_acoustic_part(u + wave, rho)
    assert np.abs(projected - u).max() < 1e-12
    assert density.mean() == pytest.approx(rho.mean(), rel=1e-12)
    # a shear wave is solenoidal with zero pressure: nothing changes
    shear = np.zeros_like(u)
    shear[..., 0] = 0.01 * np.sin(2 * np.pi * x / n)[None, :, None]
    same, flat = remove_acoustic_part(shear, np.ones((n, n, n)))
    assert np.abs(same - shear).max() < 1e-12 and np.abs(flat - 1.0).max() < 1e-12


def test_fluid_fields_can_be_replaced_in_place(device):
    """Fluid.replace_fields moves the streamed moments to the new fields and keeps the non-equilibrium part."""
    sim = Simulation(forced_scene(n=16, scheme="cb"), device)
    sim.advance(20)
    rho, u = (np.array(a) for a in sim.fluid.fields())
    before = sim.fluid.populations.numpy().copy()
    sim.fluid.replace_fields(rho, u)  # the same fields: nothing moves
    assert np.abs(sim.fluid.populations.numpy() - before).max() < 1e-7
    target = u * 0.5
    sim.fluid.replace_fields(rho, target)
    rho2, u2 = sim.fluid.fields()
    assert np.abs(u2 - target).max() < 1e-6 and np.abs(rho2 - rho).max() < 1e-6


def test_projection_takes_a_sound_wave_out_of_a_forced_box(device):
    """A sound wave planted in a forced box (which linear forcing would keep feeding) is gone after the first
    acoustic projection, down to the lattice's own small compressibility; without projections it stays."""
    from warpfibre.core.turbulence import remove_acoustic_part

    fractions = []
    for every in (1.0, 0.0):
        scene = forced_scene(n=16, scheme="cb", hold="dissipation", nu=0.005, eps=3e-6,
                             turbulence={"projection_every": every})
        sim = Simulation(scene, device)
        u = random_solenoidal_field(16, 0.02, 2, seed=4)
        u[..., 0] += 0.006 * np.sin(2 * np.pi * np.arange(16) / 16)[:, None, None]  # a standing sound wave
        sim.fluid.initialise(u.astype(np.float32))
        sim.advance(int(round(sim.derived.fluid.turbulence.eddy_turnover_time)) + 20)
        rho, v = (np.array(a, dtype=np.float64) for a in sim.fluid.fields())
        projected, _ = remove_acoustic_part(v, rho)
        fractions.append(np.sqrt(np.mean((v - projected) ** 2) / np.mean(v ** 2)))
    with_projection, without = fractions
    assert with_projection < 0.03 < 0.1 < without


def test_validate_turbulence_case_reports_its_targets(tmp_path, device):
    """The validate case at 16^3, 2 + 8 T_L: three results against their targets with the run's samples, and the two
    figures; u' is held by the controller, so Re_rms is near its target even in so small a box."""
    from warpfibre.apps.validate_turbulence import forced_turbulence, plot_turbulence

    results = forced_turbulence(16, 12.8, 29.0, 0.025, device, spin_up=2.0, average=8.0)
    assert [r.reference for r in results] == [12.8, 29.0, 1.0]
    assert all(np.isfinite(r.value) for r in results)
    # a 16^3 box wanders too much for the 10 % stationarity band (the case then reports its error as NaN, not passed)
    assert abs(results[1].value / 29.0 - 1.0) < 0.15
    assert len(results[0].samples["step"]) == len(results[0].samples["eps_budget"]) > 40
    assert len(plot_turbulence(results, tmp_path)) == 2


def test_checkpoint_mid_cycle_restores_the_injected_energy(device, tmp_path):
    """A checkpoint between two forcing updates (step 27 of 8-step cycles) loads with the same injected-energy
    account as the run that wrote it, before any step is taken, and both continue to the bit."""
    scene = forced_scene(n=16, scheme="cb", hold="energy")
    sim = Simulation(scene, device)
    sim.advance(27)
    write_checkpoint(sim.view(0), tmp_path)
    other = Simulation(scene, device)
    load_checkpoint(other.view(0), tmp_path)
    assert other.forcing()[0, kf.INJECTED] == sim.forcing()[0, kf.INJECTED] > 0.0
    sim.advance(13)
    other.advance(13)
    assert np.array_equal(other.fluid.populations.numpy(), sim.fluid.populations.numpy())
    assert np.array_equal(other.forcing(), sim.forcing())
