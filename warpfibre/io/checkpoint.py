"""Checkpoints: everything a run needs to continue, in one HDF5 file written under a temporary name and renamed.

Contents of checkpoint.h5: the attributes step, format version and the resolved scene (JSON), and one dataset per
field of the simulation's State (warpfibre.core.state), scene b's part of it, under the field's name:
    /fluid      populations (19, nx, ny, nz) as the scene stores them (the current buffer: float32, float16 for
                fluid.storage = 'fp16s', uint16 for 'fp16c'), step_counter, and forcing_state
                (1, 9) float64 in turbulence scenes (controller gain, injected energy, ...)
    /spheres    position, velocity, angular_velocity, orientation, internal momenta of the last step, the last
                hydrodynamic loads (float64), when the scene has spheres or fibres
New state is a new StateField, and the checkpoint holds it with no change here.
Every function takes a scene view (warpfibre.core.simulation.SceneView: Simulation.view(b), scene b of a batch as
a solo run of it would be seen), never the simulation itself.

The fibre structure (rods in the body frames) is rebuilt from the scene, which is deterministic. A resumed run
continues bit for bit on the CPU device: its kernels run serially, the spreading atomics included. On a GPU the
atomic additions of the immersed-boundary spreading and of the reductions come in a varying order, so results
agree to float32 round-off, not to the bit.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..setup.scene import Scene, SceneError
from .output import write_h5_atomically

FORMAT = 1
NAME = "checkpoint.h5"


def write_checkpoint(view, folder: str | Path) -> Path:
    """Write the state of a scene (view: Simulation.view(b)) to folder/checkpoint.h5 (atomically: temporary name, then
    rename). A scene's checkpoint is the same whether it ran alone or in a batch, so either can resume it."""
    path = Path(folder) / NAME

    def fill(h5) -> None:
        h5.attrs["step"] = view.step_index
        h5.attrs["format"] = FORMAT
        h5.attrs["scene"] = json.dumps(view.scene.to_dict())
        state = view.sim.state
        for field in state.fields:
            h5.create_dataset(field.name, data=state.part(field, view.index).numpy())

    write_h5_atomically(path, fill)
    return path


class CheckpointError(ValueError):
    """A file that is not a readable warpfibre checkpoint (the message says what is wrong with it)."""


def _open_checkpoint(path: Path):
    """h5py.File(path) of a warpfibre checkpoint, or CheckpointError saying why it is not one."""
    import h5py

    try:
        h5 = h5py.File(path, "r")
    except OSError:
        raise CheckpointError(f"{path} is not an HDF5 file, or cannot be read") from None
    if "format" not in h5.attrs or "scene" not in h5.attrs or "fluid/populations" not in h5:
        h5.close()
        raise CheckpointError(f"{path} is an HDF5 file but not a warpfibre checkpoint (no scene and populations)")
    if int(h5.attrs["format"]) != FORMAT:
        found = h5.attrs["format"]
        h5.close()
        raise CheckpointError(f"{path} has checkpoint format {found}; this version reads format {FORMAT}")
    return h5


def read_scene_data(folder: str | Path) -> tuple[dict, int]:
    """The resolved scene stored in a run folder's checkpoint, as raw scene data, and the step it was written at
    (CheckpointError if it is not one)."""
    path = Path(folder) / NAME
    with _open_checkpoint(path) as h5:
        try:
            return json.loads(h5.attrs["scene"]), int(h5.attrs["step"])
        except (TypeError, ValueError):
            raise CheckpointError(f"{path}: its stored scene is not valid JSON") from None


def stored_lattice(path: str | Path) -> tuple[int, int, int]:
    """(nx, ny, nz) of the populations a checkpoint file holds (CheckpointError if it is not one)."""
    with _open_checkpoint(Path(path)) as h5:
        return tuple(int(n) for n in h5["fluid/populations"].shape[1:])


def _nonfinite(dataset) -> int:
    """The NaN and inf entries of an HDF5 dataset, read one slab of its first axis at a time (one population over
    the lattice: the whole array twice over may not fit the host's memory)."""
    if dataset.ndim == 0 or dataset.shape[0] == 0:
        return int(not np.all(np.isfinite(dataset[()])))
    return sum(int(np.count_nonzero(~np.isfinite(dataset[i]))) for i in range(dataset.shape[0]))


def _check_state(path: Path, h5, shape) -> None:
    """CheckpointError unless the open checkpoint's populations are (Q, *shape) and every stored number of the state
    is finite."""
    from ..kernels.lattice import Q

    populations = h5["fluid/populations"]
    wanted = (Q, *(int(n) for n in shape))
    if tuple(populations.shape) != wanted:
        raise CheckpointError(f"{path} holds populations of shape {list(populations.shape)}, which do not fit the "
                              f"lattice {list(wanted[1:])} (domain.shape) with {Q} populations per node: a damaged "
                              "or altered file")
    bad = _nonfinite(populations)
    if bad:
        step = int(h5.attrs.get("step", -1))
        raise CheckpointError(f"{path} holds {bad} non-finite population{'s' if bad > 1 else ''} (NaN or inf) of "
                              f"{populations.size} at step {step}: the state of a run that had already gone "
                              "unstable, or a damaged file, which no run can continue; use an earlier checkpoint, or "
                              "start anew")
    for name, dataset in (h5["spheres"].items() if "spheres" in h5 else ()):
        if _nonfinite(dataset):
            raise CheckpointError(f"{path} holds non-finite sphere values (spheres/{name}, NaN or inf) at step "
                                  f"{int(h5.attrs.get('step', -1))}: a damaged file, or a run that had gone unstable; "
                                  "use an earlier checkpoint, or start anew")


def stored_storage(dataset) -> str:
    """How a checkpoint's populations are stored ('fp32', 'fp16s', 'fp16c'; warpfibre.kernels.storage)."""
    from ..kernels.storage import storage_of_dtype

    return storage_of_dtype(dataset.dtype)


def _check_storage(path: Path, dataset, storage: str) -> None:
    """A resumed run continues bit for bit in the storage it was written in, and only in that one."""
    stored = stored_storage(dataset)
    if stored != storage:
        raise CheckpointError(f"{path} holds populations stored as {stored}, this scene's fluid.storage is {storage}: "
                              f"resume with fluid.storage = '{stored}', or start a new run from it (initial.kind = "
                              "'checkpoint'), which converts")


def check_checkpoint(path: str | Path, shape) -> None:
    """Refuse (CheckpointError, saying why) a checkpoint file that is not one, whose populations do not fit the
    lattice `shape` (nx, ny, nz), or whose state holds NaN or inf: checked where a run resumes from it or starts
    from it, before anything is written, so that a broken file is named as such rather than the run failing
    later."""
    path = Path(path)
    with _open_checkpoint(path) as h5:
        _check_state(path, h5, shape)


def load_checkpoint(view, folder: str | Path) -> int:
    """Put a checkpoint's state into a scene (view: Simulation.view(b)) built from the same scene; returns the step it
    continues from (the scenes of a batch must all resume from the same step)."""
    import h5py

    b, state = view.index, view.sim.state
    path = Path(folder) / NAME
    with h5py.File(path, "r") as h5:
        if int(h5.attrs["format"]) != FORMAT:
            raise CheckpointError(f"{path}: checkpoint format {h5.attrs['format']} is not {FORMAT}")
        _check_state(path, h5, view.fluid.shape)  # (CheckpointError: a ValueError, as before)
        _check_storage(path, h5["fluid/populations"], view.fluid.storage)
        missing = [field.name for field in state.fields if field.name not in h5]
        if missing:
            raise CheckpointError(f"{path} lacks {', '.join(missing)}, which this scene's state holds: a checkpoint "
                                  "of another scene, or a damaged file")
        step = int(h5.attrs["step"])
        if view.sim.batch > 1 and b > 0 and step != view.sim.step_index:
            raise ValueError(f"{folder}/{NAME}: a checkpoint at step {step}, but this batch resumes at step "
                             f"{view.sim.step_index}: the scenes of a batch continue from one step")
        for field in state.fields:
            part = state.part(field, b)
            stored = h5[field.name]
            wanted = (*part.shape, *getattr(part.dtype, "_shape_", ()))  # a vec3d array's host copy is (n, 3)
            if tuple(stored.shape) != wanted:
                raise CheckpointError(f"{path}: {field.name} holds shape {list(stored.shape)}, this scene's state "
                                      f"{list(wanted)}: a checkpoint of another scene, or a damaged file")
            part.assign(np.asarray(stored[...]))
        view.sim.step_index = step  # (which steps reduce the forcing sums follows from it)
        view.sim.invalidate_particle_state()
    return step


def start_file(scene: Scene) -> Path:
    """The checkpoint.h5 an initial.kind = 'checkpoint' scene starts from (initial.file, or the run folder holding
    it)."""
    source = Path(scene.initial.file)
    return source / NAME if source.is_dir() else source


def check_start_file(scene: Scene) -> None:
    """initial.kind = 'checkpoint': initial.file must be a warpfibre checkpoint (or a run folder holding one) of the
    scene's lattice. Raises SceneError naming initial.file; called where a run starts, before anything is written."""
    if scene.initial.kind != "checkpoint":
        return
    src, given = scene.source, scene.initial.file
    path = start_file(scene)
    if not given or not path.is_file():
        raise SceneError(src, "initial.file", given, "must name a checkpoint.h5, or a run folder holding one, when "
                         "initial.kind = 'checkpoint' (e.g. run scenarios/turbulence.toml --out runs/turbulence "
                         "first)")
    try:
        lattice = stored_lattice(path)
    except CheckpointError as error:
        raise SceneError(src, "initial.file", given, f"must be a warpfibre checkpoint ({error})") from None
    if lattice != tuple(scene.domain.shape):
        raise SceneError(src, "initial.file", given, f"a checkpoint of this scene's lattice {list(scene.domain.shape)}"
                         f" (domain.shape): it holds {list(lattice)}")
    try:
        check_checkpoint(path, scene.domain.shape)
    except CheckpointError as error:
        raise SceneError(src, "initial.file", given, f"must be a checkpoint a run can start from ({error})") from None


def load_start_fluid(view) -> None:
    """Start scene view.index (an initial.kind = 'checkpoint' scene) from the populations of another run's checkpoint
    (a spin-up reused).

    The lattice must match; the forcing state (mean, gain) comes along when both are turbulence runs, so the
    controller continues where the spin-up left it; the injected-energy total and the step count start again from
    zero.
    """
    import h5py

    check_start_file(view.scene)
    fluid, b = view.fluid, view.index
    with h5py.File(start_file(view.scene), "r") as h5:
        stored = h5["fluid/populations"]
        populations = stored[...]
        if stored_storage(stored) != fluid.storage:  # a spin-up stored otherwise: its deviations, rounded anew
            from ..kernels.storage import decode

            populations = fluid.encode(decode(populations, stored_storage(stored)))
        fluid.populations[:, fluid.scene_rows(b)].assign(populations)
        if fluid.linear_forcing and "fluid/forcing_state" in h5:
            from ..kernels import forcing as kf

            state = np.array(fluid.forcing_state.numpy())
            state[b] = h5["fluid/forcing_state"][0]
            state[b, kf.INJECTED] = 0.0
            state[b, kf.STEPS] = 0.0
            fluid.forcing_state.assign(state)
    view.sim.start_loaded(b)
