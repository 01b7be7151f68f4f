"""Snapshot series: one HDF5 file per output step and an XDMF index that ParaView opens as a time series.

Layout of a snapshot folder:
    snapshot_000123.h5   one file per snapshot, the step zero-padded to six digits
    series.xdmf          XDMF 3 index of every snapshot in the folder, rewritten after each write

Layout of one snapshot file (fields stored z-y-x major, as XDMF and ParaView expect):
    attrs                step, time, units, fields ("full" | "slices" | "subsample"), grid_shape (nx, ny, nz),
                         and every caller attribute as a JSON string
    /density             (nz, ny, nx) float32, lattice density            ("full" and "subsample")
    /velocity            (nz, ny, nx, 3) float32, lattice velocity (x, y, z components last)
    /slice_x/density     (nz, ny, 1) the mid-plane x = nx // 2, and /slice_x/velocity (nz, ny, 1, 3)  ("slices")
    /slice_y/...         (nz, 1, nx[, 3]) the mid-plane y = ny // 2
    /slice_z/...         (1, ny, nx[, 3]) the mid-plane z = nz // 2
    /particles/<name>    the caller's particle arrays, (N, ...) each, stored as given
    /xdmf/particle_vertices   (N, 1) int64 vertex list, only so that the XDMF reader can build the point cells

Each group holding density and velocity carries attrs origin and spacing, in x, y, z order and lattice units
(node i of a full grid sits at x = i). A file is written under a temporary name in the same folder and
renamed with os.replace, so a write stopped at any moment never leaves a half file under the final name.
"""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from .output import _jsonable, atomic_write_bytes, write_h5_atomically

FIELD_MODES = ("full", "slices", "subsample")
INDEX_NAME = "series.xdmf"
UNITS = "lattice units"
AXES = "z, y, x (velocity components x, y, z last)"
_AXIS_NUMBER = {"x": 0, "y": 1, "z": 2}
_SNAPSHOT_NAME = re.compile(r"^snapshot_(\d+)\.h5$")
# File attributes the series itself writes; a caller attribute may not reuse these names.
_RESERVED_ATTRIBUTES = frozenset(
    {"step", "time", "units", "fields", "axes", "grid_shape", "attribute_names", "origin", "spacing"}
)
_CHUNK_BYTES = 1 << 20  # about 1 MiB per chunk: large enough for gzip, small enough to read one plane cheaply


def snapshot_name(step: int) -> str:
    """File name of the snapshot of a step: snapshot_000123.h5."""
    return f"snapshot_{int(step):06d}.h5"


def list_snapshots(folder: str | Path) -> list[Path]:
    """The complete snapshot files in a folder, by increasing step (temporary files of unfinished writes left out)."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := _SNAPSHOT_NAME.match(p.name)) and p.is_file()]
    return [p for _, p in sorted(found)]


# --- describing a file: the one source of what the XDMF index says about it -------------------------------------


@dataclass(frozen=True)
class _FluidGrid:
    """One uniform grid of a snapshot: the HDF5 group holding density and velocity, and where its nodes sit."""

    name: str  # "fluid", "slice_x", "slice_y" or "slice_z"; one temporal collection per name
    group: str  # HDF5 path of the group, "/" or "/slice_x"
    shape_zyx: tuple[int, int, int]  # node counts, the stored dataset shape
    origin_xyz: tuple[float, float, float]
    spacing_xyz: tuple[float, float, float]


@dataclass(frozen=True)
class _ParticleArray:
    name: str
    shape: tuple[int, ...]
    number_type: str | None  # XDMF NumberType, None where XDMF cannot describe the dtype
    precision: int


@dataclass(frozen=True)
class _Snapshot:
    file_name: str
    step: int
    time: float
    grids: tuple[_FluidGrid, ...]
    particle_count: int  # 0 where the snapshot has no particle positions
    particle_arrays: tuple[_ParticleArray, ...]


def _number_type(dtype: np.dtype) -> str | None:
    return {"f": "Float", "i": "Int", "u": "UInt"}.get(dtype.kind)


def _join(group: str, name: str) -> str:
    return f"{group.rstrip('/')}/{name}"


def _describe(h5: h5py.File, file_name: str, position_key: str) -> _Snapshot:
    grids = []
    for name, group in [("fluid", "/")] + [(f"slice_{a}", f"/slice_{a}") for a in "xyz"]:
        if group not in h5 or "density" not in h5[group]:
            continue
        attrs = h5[group].attrs
        grids.append(
            _FluidGrid(
                name,
                group,
                tuple(int(n) for n in h5[group]["density"].shape),
                tuple(float(v) for v in attrs["origin"]),
                tuple(float(v) for v in attrs["spacing"]),
            )
        )
    particle_count, arrays = 0, []
    if "particles" in h5:
        for name, dataset in h5["particles"].items():
            arrays.append(
                _ParticleArray(name, tuple(dataset.shape), _number_type(dataset.dtype), dataset.dtype.itemsize)
            )
        if "/xdmf/particle_vertices" in h5 and position_key in h5["particles"]:
            particle_count = int(h5["particles"][position_key].shape[0])
    return _Snapshot(
        file_name, int(h5.attrs["step"]), float(h5.attrs["time"]), tuple(grids), particle_count, tuple(arrays)
    )


# --- writing ---------------------------------------------------------------------------------------------------


def _chunk_shape(shape: tuple[int, ...], itemsize: int, spatial_dims: int) -> tuple[int, ...]:
    """Chunks of about _CHUNK_BYTES, halving the slowest spatial axes first so that a chunk holds whole x-rows."""
    chunk = [max(1, n) for n in shape]
    while int(np.prod(chunk)) * itemsize > _CHUNK_BYTES:
        axis = next((a for a in range(spatial_dims) if chunk[a] > 1), None)
        if axis is None:
            break
        chunk[axis] = (chunk[axis] + 1) // 2
    return tuple(chunk)


def _store_field(group: h5py.Group, name: str, data_xyz: np.ndarray) -> None:
    """Store an (nx, ny, nz[, 3]) array as (nz, ny, nx[, 3]) float32, chunked, shuffle + gzip."""
    order = (2, 1, 0) + tuple(range(3, data_xyz.ndim))
    data = np.ascontiguousarray(np.transpose(data_xyz, order), dtype=np.float32)
    group.create_dataset(name, data=data, chunks=_chunk_shape(data.shape, 4, 3), shuffle=True, compression="gzip")


def _store_grid(group: h5py.Group, density: np.ndarray, velocity: np.ndarray, origin: tuple, spacing: tuple) -> None:
    _store_field(group, "density", density)
    _store_field(group, "velocity", velocity)
    group.attrs["origin"] = np.asarray(origin, np.float64)
    group.attrs["spacing"] = np.asarray(spacing, np.float64)


def _store_particles(h5: h5py.File, particles: Mapping[str, np.ndarray], position_key: str) -> None:
    group = h5.create_group("particles")
    for name, values in particles.items():
        # size-0 datasets cannot be chunked, so they go uncompressed
        options = {"shuffle": True, "compression": "gzip"} if values.size else {}
        group.create_dataset(name, data=values, **options)
    positions = particles.get(position_key)
    if positions is not None and positions.shape[0] > 0:
        h5.create_dataset("xdmf/particle_vertices", data=np.arange(positions.shape[0], dtype=np.int64)[:, None])


def _checked_particles(particles: Mapping[str, Any] | None, position_key: str) -> dict[str, np.ndarray]:
    checked = {}
    for name, values in (particles or {}).items():
        array = np.asarray(values)
        if array.ndim < 1:
            raise ValueError(f"particles[{name!r}]: expected an (N, ...) array, got shape {array.shape}")
        if not name or "/" in name:
            raise ValueError(f"particles: bad array name {name!r} (non-empty, no '/')")
        checked[str(name)] = array
    positions = checked.get(position_key)
    if positions is not None and (positions.ndim != 2 or positions.shape[1] != 3):
        raise ValueError(f"particles[{position_key!r}]: expected (N, 3) positions, got shape {positions.shape}")
    return checked


def _encoded_attributes(attributes: Mapping[str, Any] | None) -> dict[str, str]:
    encoded = {}
    for key, value in (attributes or {}).items():
        if key in _RESERVED_ATTRIBUTES:
            raise ValueError(f"attributes: {key!r} is written by the snapshot series itself; choose another name")
        try:
            encoded[str(key)] = json.dumps(_jsonable(value))
        except (TypeError, ValueError) as error:
            raise ValueError(f"attributes[{key!r}]: not JSON-able ({error})") from None
    return encoded


# --- the XDMF index --------------------------------------------------------------------------------------------


def _numbers(values) -> str:
    return " ".join(repr(float(v)) if isinstance(v, float) else str(v) for v in values)


def _data_item(
    parent: ET.Element, shape: tuple[int, ...], number_type: str, precision: int, text: str, fmt: str = "HDF"
) -> ET.Element:
    item = ET.SubElement(
        parent, "DataItem", Dimensions=_numbers(shape), NumberType=number_type, Precision=str(precision), Format=fmt
    )
    item.text = text
    return item


def _fluid_grid_element(parent: ET.Element, snapshot: _Snapshot, grid: _FluidGrid) -> None:
    element = ET.SubElement(parent, "Grid", Name=f"{grid.name}_{snapshot.step:06d}", GridType="Uniform")
    ET.SubElement(element, "Time", Value=repr(snapshot.time))
    ET.SubElement(element, "Topology", TopologyType="3DCoRectMesh", Dimensions=_numbers(grid.shape_zyx))
    geometry = ET.SubElement(element, "Geometry", GeometryType="ORIGIN_DXDYDZ")
    # XDMF lists origin and spacing slowest axis first: z, y, x
    _data_item(geometry, (3,), "Float", 8, _numbers(grid.origin_xyz[::-1]), "XML").set("Name", "Origin")
    _data_item(geometry, (3,), "Float", 8, _numbers(grid.spacing_xyz[::-1]), "XML").set("Name", "Spacing")
    for name, kind, shape in (("density", "Scalar", grid.shape_zyx), ("velocity", "Vector", (*grid.shape_zyx, 3))):
        attribute = ET.SubElement(element, "Attribute", Name=name, AttributeType=kind, Center="Node")
        _data_item(attribute, shape, "Float", 4, f"{snapshot.file_name}:{_join(grid.group, name)}")


def _particle_attribute_type(shape: tuple[int, ...]) -> str | None:
    """XDMF AttributeType of an (N, ...) array; "Components" where each column becomes its own Scalar."""
    if len(shape) == 1 or (len(shape) == 2 and shape[1] == 1):
        return "Scalar"
    if len(shape) == 2:
        # readers disagree on "Matrix" (the Xdmf2 reader makes one tuple of N * k values), so e.g. quaternions
        # (N, 4) go as one Scalar per column
        return {3: "Vector", 6: "Tensor6", 9: "Tensor"}.get(shape[1], "Components")
    return None


def _column(parent: ET.Element, array: _ParticleArray, column: int, path: str) -> None:
    """A HyperSlab DataItem selecting one column of an (N, k) dataset."""
    count, width = array.shape
    slab = ET.SubElement(parent, "DataItem", ItemType="HyperSlab", Type="HyperSlab", Dimensions=f"{count} 1")
    # rows: start, stride, count of each axis
    _data_item(slab, (3, 2), "Int", 8, f"0 {column} 1 1 {count} 1", "XML")
    _data_item(slab, array.shape, array.number_type, array.precision, path)


def _particle_grid_element(parent: ET.Element, snapshot: _Snapshot, position_key: str) -> None:
    count = snapshot.particle_count
    element = ET.SubElement(parent, "Grid", Name=f"particles_{snapshot.step:06d}", GridType="Uniform")
    ET.SubElement(element, "Time", Value=repr(snapshot.time))
    topology = ET.SubElement(
        element, "Topology", TopologyType="Polyvertex", NumberOfElements=str(count), NodesPerElement="1"
    )
    _data_item(topology, (count, 1), "Int", 8, f"{snapshot.file_name}:/xdmf/particle_vertices")
    for array in snapshot.particle_arrays:
        if array.name == position_key:
            geometry = ET.SubElement(element, "Geometry", GeometryType="XYZ")
            _data_item(
                geometry,
                array.shape,
                array.number_type,
                array.precision,
                f"{snapshot.file_name}:/particles/{array.name}",
            )
    for array in snapshot.particle_arrays:
        kind = _particle_attribute_type(array.shape)
        # arrays of another length (per joint, per fibre) stay in the HDF5 file only
        if array.name == position_key or array.shape[0] != count or kind is None or array.number_type is None:
            continue
        path = f"{snapshot.file_name}:/particles/{array.name}"
        if kind == "Components":
            for column in range(array.shape[1]):
                attribute = ET.SubElement(
                    element, "Attribute", Name=f"{array.name}_{column}", AttributeType="Scalar", Center="Node"
                )
                _column(attribute, array, column, path)
        else:
            attribute = ET.SubElement(element, "Attribute", Name=array.name, AttributeType=kind, Center="Node")
            _data_item(attribute, array.shape, array.number_type, array.precision, path)


def xdmf_index(snapshots: list[_Snapshot], position_key: str = "positions") -> bytes:
    """XDMF 3 text for snapshots: one temporal collection per fluid grid kind, one for the particles."""
    root = ET.Element("Xdmf", Version="3.0")
    domain = ET.SubElement(root, "Domain")
    ordered = sorted(snapshots, key=lambda s: s.step)
    collections: dict[str, ET.Element] = {}

    def collection(name: str) -> ET.Element:
        if name not in collections:
            collections[name] = ET.SubElement(
                domain, "Grid", Name=name, GridType="Collection", CollectionType="Temporal"
            )
        return collections[name]

    for snapshot in ordered:
        for grid in snapshot.grids:
            _fluid_grid_element(collection(grid.name), snapshot, grid)
    for snapshot in ordered:
        if snapshot.particle_count:
            _particle_grid_element(collection("particles"), snapshot, position_key)
    ET.indent(root)
    return b'<?xml version="1.0" ?>\n' + ET.tostring(root, encoding="utf-8") + b"\n"


# --- the series ------------------------------------------------------------------------------------------------


class SnapshotSeries:
    """Snapshots of the fluid (and particles) every N steps, one HDF5 file each, indexed by series.xdmf.

    Args:
        folder: where the snapshots and series.xdmf go (created if missing). Snapshots already there (a resumed
            run) stay in the index; temporary files left by a killed write are removed.
        every: cadence in steps; a step is due when step % every == 0.
        fields: "full" stores every node; "slices" the mid-planes x = nx // 2, y = ny // 2, z = nz // 2 of the axes
            in slice_axes; "subsample" every subsample-th node along each axis, starting at node 0.
        subsample: node spacing of "subsample", at least 1.
        slice_axes: the axes whose mid-planes "slices" stores, some of "xyz".
        position_key: the particles entry holding sphere centre positions (N, 3), the points of the XDMF
            Polyvertex grid.
    """

    def __init__(
        self,
        folder: str | Path,
        every: int,
        fields: str = "full",
        subsample: int = 2,
        slice_axes: str = "xyz",
        *,
        position_key: str = "positions",
    ):
        if int(every) != every or every < 1:
            raise ValueError(f"every: expected a whole number of steps >= 1, got {every!r}")
        if fields not in FIELD_MODES:
            raise ValueError(f"fields: expected one of {', '.join(FIELD_MODES)}, got {fields!r}")
        if int(subsample) != subsample or subsample < 1:
            raise ValueError(f"subsample: expected a whole number of nodes >= 1, got {subsample!r}")
        if not slice_axes or set(slice_axes) - set("xyz") or len(set(slice_axes)) != len(slice_axes):
            raise ValueError(f"slice_axes: expected distinct letters of 'xyz', got {slice_axes!r}")
        self.folder = Path(folder)
        self.every = int(every)
        self.fields = fields
        self.subsample = int(subsample)
        self.slice_axes = "".join(sorted(slice_axes))
        self.position_key = position_key
        self.folder.mkdir(parents=True, exist_ok=True)
        for stale in self.folder.glob(".snapshot_*.h5.*.tmp"):  # left by a run killed mid-write
            stale.unlink(missing_ok=True)
        self._snapshots: dict[int, _Snapshot] = {}
        for path in list_snapshots(self.folder):
            with h5py.File(path, "r") as h5:
                snapshot = _describe(h5, path.name, position_key)
            self._snapshots[snapshot.step] = snapshot

    @property
    def index_path(self) -> Path:
        return self.folder / INDEX_NAME

    def due(self, step: int) -> bool:
        """Whether a snapshot is due at step (every `every` steps, step 0 included)."""
        return step % self.every == 0

    def write(
        self,
        step: int,
        time: float,
        density: np.ndarray,
        velocity: np.ndarray,
        particles: Mapping[str, np.ndarray] | None = None,
        attributes: Mapping[str, Any] | None = None,
    ) -> Path:
        """Write the snapshot of one step, then rewrite series.xdmf; returns the snapshot's path.

        Args:
            step: the time step number, the file's name.
            time: simulated time, lattice units (time steps).
            density: (nx, ny, nz) lattice density, in x, y, z index order; stored float32.
            velocity: (nx, ny, nz, 3) lattice velocity, in x, y, z index order; stored float32.
            particles: named (N, ...) arrays stored as given under /particles, e.g. positions (N, 3), radii (N,),
                velocities (N, 3), quaternions (N, 4), joint forces (J, 3). Arrays of the length of the positions
                also become point attributes of the XDMF particle grid.
            attributes: JSON-able values, each stored as a JSON string attribute.
        """
        density = np.asarray(density)
        velocity = np.asarray(velocity)
        if density.ndim != 3 or velocity.shape != (*density.shape, 3):
            raise ValueError(
                f"expected density (nx, ny, nz) and velocity (nx, ny, nz, 3), got {density.shape} and {velocity.shape}"
            )
        particles = _checked_particles(particles, self.position_key)
        encoded = _encoded_attributes(attributes)  # refuse bad attributes before any file is touched
        path = self.folder / snapshot_name(step)

        def fill(h5: h5py.File) -> _Snapshot:
            h5.attrs["step"] = np.int64(step)
            h5.attrs["time"] = np.float64(time)
            h5.attrs["units"] = UNITS
            h5.attrs["fields"] = self.fields
            h5.attrs["axes"] = AXES
            h5.attrs["grid_shape"] = np.asarray(density.shape, np.int64)
            h5.attrs["attribute_names"] = json.dumps(list(encoded))
            for key, text in encoded.items():
                h5.attrs[key] = text
            self._store_fields(h5, density, velocity)
            if particles:
                _store_particles(h5, particles, self.position_key)
            return _describe(h5, path.name, self.position_key)

        self._snapshots[int(step)] = write_h5_atomically(path, fill)
        atomic_write_bytes(self.index_path, xdmf_index(list(self._snapshots.values()), self.position_key))
        return path

    def _store_fields(self, h5: h5py.File, density: np.ndarray, velocity: np.ndarray) -> None:
        if self.fields == "full":
            _store_grid(h5, density, velocity, (0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
        elif self.fields == "subsample":
            k = self.subsample
            _store_grid(h5, density[::k, ::k, ::k], velocity[::k, ::k, ::k], (0.0, 0.0, 0.0), (k, k, k))
        else:
            for axis in self.slice_axes:
                number = _AXIS_NUMBER[axis]
                index = density.shape[number] // 2
                cut = tuple(slice(index, index + 1) if a == number else slice(None) for a in range(3))
                origin = tuple(float(index) if a == number else 0.0 for a in range(3))
                group = h5.create_group(f"slice_{axis}")
                group.attrs["index"] = np.int64(index)
                _store_grid(group, density[cut], velocity[cut], origin, (1.0, 1.0, 1.0))


# --- reading ---------------------------------------------------------------------------------------------------


def _read_field(dataset: h5py.Dataset) -> np.ndarray:
    data = dataset[()]
    return np.ascontiguousarray(np.transpose(data, (2, 1, 0) + tuple(range(3, data.ndim))))


def read_snapshot(path: str | Path) -> dict:
    """Read a snapshot back, arrays in x, y, z index order (the inverse of SnapshotSeries.write).

    Returns:
        A dict with step (int), time (float), units, fields (the mode), grid_shape (nx, ny, nz) of the simulated
        grid, attributes (the caller's dict, decoded from JSON) and particles (name -> array, as written). For
        "full" and "subsample" also density (nx', ny', nz'), velocity (nx', ny', nz', 3), origin and spacing
        (x, y, z, lattice units). For "slices", per stored axis a in x, y, z: density_a, the mid-plane with axis a
        removed (e.g. density_x is (ny, nz)), velocity_a (..., 3), and slice_index {a: node index}.
    """
    with h5py.File(path, "r") as h5:
        attrs = h5.attrs
        names = json.loads(attrs["attribute_names"])
        result: dict[str, Any] = {
            "step": int(attrs["step"]),
            "time": float(attrs["time"]),
            "units": str(attrs["units"]),
            "fields": str(attrs["fields"]),
            "grid_shape": tuple(int(n) for n in attrs["grid_shape"]),
            "attributes": {name: json.loads(attrs[name]) for name in names},
            "particles": {name: dataset[()] for name, dataset in h5["particles"].items()} if "particles" in h5 else {},
        }
        if "density" in h5:
            result["density"] = _read_field(h5["density"])
            result["velocity"] = _read_field(h5["velocity"])
            result["origin"] = np.asarray(attrs["origin"], np.float64)
            result["spacing"] = np.asarray(attrs["spacing"], np.float64)
        slice_index = {}
        for axis in "xyz":
            if f"slice_{axis}" not in h5:
                continue
            group = h5[f"slice_{axis}"]
            number = _AXIS_NUMBER[axis]
            slice_index[axis] = int(group.attrs["index"])
            result[f"density_{axis}"] = np.take(_read_field(group["density"]), 0, axis=number)
            result[f"velocity_{axis}"] = np.take(_read_field(group["velocity"]), 0, axis=number)
        if slice_index:
            result["slice_index"] = slice_index
    return result
