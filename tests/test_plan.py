"""The step plan (warpfibre.core.plan): the stages in the order of METHOD.md §3.3 with what they read and write, the
split schedule's check, and steps whose launches depend on the step index alone (no counter rewound around a
capture: any chunking of the same steps, replayed from graphs or recorded eagerly, ends in the same state)."""

import numpy as np
import pytest

from conftest import roundoff
from warpfibre.core.execution import Execution
from warpfibre.core.plan import StepPlan, plan_period, stage
from warpfibre.core.simulation import Simulation
from warpfibre.kernels import forcing as kf
from warpfibre.setup.scene import scene_from_dict


def fibre_turbulence(n: int = 24) -> dict:
    """Forced turbulence (the forcing updates every 8 steps) with a bending doublet and contacts (the pair list
    rebuilt every 4 steps at these speeds): every step-dependent choice of a step."""
    return {"domain": {"shape": [n, n, n]}, "initial": {"kind": "random", "wavenumber": 2},
            "turbulence": {"rms_velocity": 0.02, "radius_over_eta": 2.0, "reynolds_rms": 6.0, "length": 2.0},
            "spheres": {"radius": 3.0},
            "fibres": {"count": 1, "spheres": 2, "joints": "bending", "bending_stiffness": 50.0,
                       "positions": [[11.5, 11.5, 11.0]], "directions": [[1.0, 0.3, 0.0]]},
            "contacts": {}, "run": {"seed": 3}}


def test_the_stages_come_in_the_order_of_the_method(device):
    """Plain fluid: the collide-stream alone; free spheres: the IB, then their update; fibres: the IB, the particle
    sub-steps, the correction; the fluid stage last, reading the force field the others wrote."""
    fluid = Simulation(scene_from_dict({"domain": {"shape": [8, 8, 8]}}), device).plan
    assert fluid.stages == () and fluid.period == 2
    spheres = Simulation(scene_from_dict({"domain": {"shape": [24, 24, 24]},
                                          "spheres": {"radius": 3.0, "positions": [[11.5, 11.5, 11.5]]}}), device).plan
    assert [s.name.split(":")[0] for s in spheres.stages] == ["immersed boundary", "free spheres"]
    fibres = Simulation(scene_from_dict(fibre_turbulence()), device).plan
    assert [s.name.split(":")[0] for s in fibres.stages] == ["immersed boundary", "particle sub-steps",
                                                             "implicit marker correction"]
    assert "force field" in fibres.fluid_stage.reads
    assert all("force field" in s.writes for s in (fibres.stages[0], fibres.stages[2]))
    assert fibres.period == plan_period(8, 4) == 8  # the forcing's update and the pair list's rebuild intervals
    assert len(fibres.describe()) == 1 + len(fibres.stages) + 1


def test_the_split_schedule_refuses_a_stage_that_writes_what_the_far_part_reads(device):
    """The far part of the fluid runs beside the stages before it: a stage writing the populations would race it."""
    sim = Simulation(scene_from_dict({"domain": {"shape": [24, 24, 24]},
                                      "spheres": {"radius": 3.0, "positions": [[11.5, 11.5, 11.5]]}}),
                     Execution(device, schedule="split"))
    assert sim.plan.schedule == "split"
    bad = stage("a boundary condition on the populations", lambda step: None, ("populations",), ("populations",))
    with pytest.raises(ValueError, match="a boundary condition on the populations writes what it reads"):
        StepPlan([*sim.plan.stages, bad], sim.fluid, sim.near, sim.plan.period)
    with pytest.raises(ValueError, match="must be even"):
        StepPlan(list(sim.plan.stages), sim.fluid, None, 3)


def state(sim: Simulation) -> dict:
    sim.fluid.settle_forces()
    out = {"populations": sim.fluid.populations.numpy(), "forcing": sim.forcing(), **sim.spheres.state(),
           "joints": sim.spheres.fibre_step().joint_force}
    return {key: np.array(value) for key, value in out.items()}


@pytest.mark.parametrize("schedule", ["serial", "split"])
def test_any_chunking_of_the_steps_gives_the_same_run(device, schedule):
    """32 steps of the forced fibre scene (forcing updates at steps 7, 15, ...; pair-list rebuilds every 4): advanced
    at once, and in chunks that start and end off the plan's period (eager steps, then graph replays, then eager
    steps again, with Warp's CPU graphs on the CPU), and with a checkpoint-like write of the spheres between chunks:
    the same state, to the bit on the CPU (on a GPU the float32 atomics add in another order: to round-off). Every
    step-dependent choice follows the step index, so no replay can shift one."""
    execution = Execution(device, joint_solve="device", schedule=schedule, capture=True)
    once = Simulation(scene_from_dict(fibre_turbulence()), execution)
    once.advance(32)
    chunked = Simulation(scene_from_dict(fibre_turbulence()), execution)
    assert chunked.plan.period == 8
    for chunk in (3, 5, 13, 1, 10):
        chunked.advance(chunk)
        chunked.spheres.position.assign(chunked.spheres.position.numpy())  # a write between steps: lists stale
        chunked.invalidate_particle_state()
    assert chunked.step_index == once.step_index == 32 and chunked._graphs
    a, b = state(once), state(chunked)
    for key, value in a.items():
        scale = max(float(np.abs(value).max()), 1e-30)
        assert np.abs(b[key] - value).max() <= roundoff(device, 0.0, 1e-4) * scale, key
    assert a["forcing"][0, kf.INJECTED] > 0.0  # the forcing did work
    assert int(chunked.fluid.steps_done()) == 32  # the device's own count of the steps that ran
