"""Tests run on Warp's CPU device (DESIGN.md, tests)."""

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))  # the NumPy references in tests/reference.py

from warpfibre.runtime import init_warp  # noqa: E402

init_warp()

DEVICE = os.environ.get("WARPFIBRE_TEST_DEVICE", "cpu")
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def device():
    return DEVICE


#: A test of the CPU device itself (bitwise comparisons, Warp's CPU graphs, the CPU's automatic choices): it runs in
#: the CPU suite, and is left out where the tests run on a GPU (WARPFIBRE_TEST_DEVICE), whose Warp may lack the CPU
#: compiler.
cpu_only = pytest.mark.skipif(DEVICE != "cpu", reason="a test of the CPU device; the suite runs on " + DEVICE)


def sphere_and_fibre_scene(steps: int, header: str = "", output: str = "") -> str:
    """The TOML of a small scene with a moving, spinning free sphere and a bending doublet (24 x 16 x 16, a = 3), for
    the checkpoint and lose-nothing tests: `header` goes before it, `output` after it."""
    return f"""{header}
[domain]
shape = [24, 16, 16]
[fluid]
tau = 0.8
[spheres]
radius = 3.0
positions = [[8.3, 7.6, 7.5]]
velocity = [0.01, 0.002, 0.0]
angular_velocity = [0.0, 0.0, 0.001]
[fibres]
count = 1
spheres = 2
joints = "bending"
bending_stiffness = 100.0
positions = [[17.5, 7.5, 7.5]]
directions = [[0.2, 1.0, 0.0]]
[run]
steps = {steps}
diagnostics_every = 10
{output}"""


def roundoff(device: str, cpu: float, cuda: float) -> float:
    """The tolerance of a comparison that is bitwise-reproducible on the CPU but not on a GPU, where the order of
    float32 atomic adds (spreading, sums) changes from run to run: `cpu` there, `cuda` on a GPU."""
    return cpu if device == "cpu" else cuda


def fake_checkpoint(path, shape=(8, 8, 8), step=100, scene=None):
    """An HDF5 file laid out as a checkpoint (format, step, scene, populations of one scene's lattice, left unwritten):
    enough for the checks that read them before a run (warpfibre.io.checkpoint.stored_lattice, read_scene_data)."""
    import json

    import h5py

    with h5py.File(path, "w") as h5:
        h5.attrs["format"] = 1
        h5.attrs["step"] = step
        h5.attrs["scene"] = json.dumps(scene or {"run": {"steps": step}})
        h5.create_dataset("fluid/populations", shape=(19, *shape), dtype="f4")
    return path
