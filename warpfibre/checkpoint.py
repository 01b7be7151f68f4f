"""Checkpoints: everything a run needs to continue, in one HDF5 file written under a temporary name and renamed.

Contents of checkpoint.h5:
    attrs       step, format version, the resolved scene (JSON)
    /fluid      populations (19, B*nx, ny, nz) float32 (the current buffer), step_counter, and forcing_state
                (B, 9) float64 in turbulence scenes (controller gain, injected energy, ...)
    /spheres    position, velocity, angular_velocity, orientation, internal momenta of the last step, the last
                hydrodynamic loads (float64), when the scene has spheres or fibres
The fibre structure (rods in the body frames) is rebuilt from the scene, which is deterministic. A resumed run
continues bit for bit on the CPU device: its kernels run serially, the spreading atomics included. On a GPU the
atomic additions of the immersed-boundary spreading and of the reductions come in a varying order, so results
agree to float32 round-off, not to the bit.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np

FORMAT = 1
NAME = "checkpoint.h5"
SPHERE_ARRAYS = ("position", "velocity", "angular_velocity", "orientation", "internal_linear_previous",
                 "internal_angular_previous", "hydro_force", "hydro_torque")


def write_checkpoint(sim, folder: str | Path) -> Path:
    """Write the state of a Simulation to folder/checkpoint.h5 (atomically: temporary name, then rename)."""
    import h5py

    folder = Path(folder)
    path = folder / NAME
    fd, tmp = tempfile.mkstemp(prefix=f".{NAME}.", suffix=".tmp", dir=folder)
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as h5:
            h5.attrs["step"] = sim.step_index
            h5.attrs["format"] = FORMAT
            h5.attrs["scene"] = json.dumps(sim.scene.to_dict())
            fluid = h5.create_group("fluid")
            fluid.create_dataset("populations", data=sim.fluid.populations.numpy())
            fluid.create_dataset("step_counter", data=sim.fluid.step_counter.numpy())
            if sim.fluid.linear_forcing:
                fluid.create_dataset("forcing_state", data=sim.fluid.forcing_state.numpy())
            if sim.spheres is not None:
                group = h5.create_group("spheres")
                for name in SPHERE_ARRAYS:
                    group.create_dataset(name, data=getattr(sim.spheres, name).numpy())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_scene_data(folder: str | Path) -> dict:
    """The resolved scene stored in a checkpoint, as raw scene data."""
    import h5py

    with h5py.File(Path(folder) / NAME, "r") as h5:
        return json.loads(h5.attrs["scene"])


def load_checkpoint(sim, folder: str | Path) -> int:
    """Put a checkpoint's state into a Simulation built from the same scene; returns the step it continues from."""
    import h5py

    with h5py.File(Path(folder) / NAME, "r") as h5:
        if int(h5.attrs["format"]) != FORMAT:
            raise ValueError(f"{folder}/{NAME}: checkpoint format {h5.attrs['format']} is not {FORMAT}")
        populations = h5["fluid/populations"][...]
        if populations.shape != tuple(sim.fluid.populations.shape):
            raise ValueError(f"{folder}/{NAME}: populations {populations.shape} do not fit the scene's lattice "
                             f"{tuple(sim.fluid.populations.shape)}")
        sim.fluid.populations.assign(populations)
        sim.fluid.step_counter.assign(h5["fluid/step_counter"][...])
        if sim.fluid.linear_forcing and "fluid/forcing_state" in h5:
            sim.fluid.forcing_state.assign(h5["fluid/forcing_state"][...])
        if sim.spheres is not None:
            for name in SPHERE_ARRAYS:
                getattr(sim.spheres, name).assign(np.asarray(h5[f"spheres/{name}"][...]))
        sim.step_index = int(h5.attrs["step"])
    return sim.step_index


def load_fluid(fluid, source: str | Path) -> None:
    """Start a Fluid from the populations of another run's checkpoint (a spin-up reused; initial.kind = checkpoint).

    source: the checkpoint.h5 or the run folder that holds it. The lattice must match; the forcing state (mean,
    gain) comes along when both are turbulence runs, so the controller continues where the spin-up left it; the
    injected-energy total and the step count start again from zero.
    """
    import h5py

    path = Path(source)
    path = path / NAME if path.is_dir() else path
    if not path.is_file():
        raise FileNotFoundError(f"initial.file = {str(source)!r}: no checkpoint at {path}")
    with h5py.File(path, "r") as h5:
        populations = h5["fluid/populations"][...]
        if populations.shape != tuple(fluid.populations.shape):
            raise ValueError(f"initial.file = {str(source)!r}: its populations {populations.shape} do not fit this "
                             f"scene's lattice {tuple(fluid.populations.shape)}")
        fluid.populations.assign(populations)
        if fluid.linear_forcing and "fluid/forcing_state" in h5:
            from .kernels import forcing as kf

            state = np.array(h5["fluid/forcing_state"][...])
            state[:, kf.INJECTED] = 0.0
            state[:, kf.STEPS] = 0.0
            fluid.forcing_state.assign(state)
