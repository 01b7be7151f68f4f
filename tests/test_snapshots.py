"""Snapshot series: exact round trips, an XDMF index in z, y, x order, and writes that never leave half files."""

import importlib.util
import json
import signal
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest

from conftest import ROOT
from warpfibre.io import output
from warpfibre.io.snapshots import SnapshotSeries, list_snapshots, read_snapshot, snapshot_name

SHAPE = (6, 5, 4)  # nx, ny, nz: non-cubic, so any swapped pair of axes shows
SHAPE_ZYX = SHAPE[::-1]


def fields(seed, shape=SHAPE):
    rng = np.random.default_rng(seed)
    return rng.random(shape, dtype=np.float32) + 0.5, rng.standard_normal((*shape, 3), dtype=np.float32)


def particles(seed, count=3):
    rng = np.random.default_rng(seed)
    return {
        "positions": rng.random((count, 3)) * np.array(SHAPE),  # float64
        "radii": np.full(count, 1.5),
        "velocities": rng.standard_normal((count, 3)).astype(np.float32),
        "quaternions": rng.standard_normal((count, 4)),
        "sphere_id": np.arange(count, dtype=np.int32),
        "joint_force": rng.standard_normal((count - 1, 3)),  # per joint: another length than the spheres
    }


def parse_index(folder):
    return ET.parse(folder / "series.xdmf").getroot()


def collection(root, name):
    (grid,) = [g for g in root.find("Domain").findall("Grid") if g.get("Name") == name]
    assert grid.get("GridType") == "Collection" and grid.get("CollectionType") == "Temporal"
    return grid.findall("Grid")


def dims(text):
    return tuple(int(n) for n in text.split())


def floats(text):
    return tuple(float(v) for v in text.split())


def test_full_round_trip_is_exact(tmp_path):
    density, velocity = fields(1)
    spheres = particles(2)
    attributes = {"reynolds": 12.5, "scene": {"name": "shear", "shape": list(SHAPE)}, "tags": ["a", "b"]}
    path = SnapshotSeries(tmp_path, every=10).write(120, 6.25, density, velocity, spheres, attributes)

    assert path == tmp_path / "snapshot_000120.h5" == tmp_path / snapshot_name(120)
    back = read_snapshot(path)
    assert back["step"] == 120 and back["time"] == 6.25 and back["units"] == "lattice units"
    assert back["fields"] == "full" and back["grid_shape"] == SHAPE
    assert back["attributes"] == attributes
    for name, expected in (("density", density), ("velocity", velocity)):
        assert back[name].dtype == np.float32 and back[name].shape == expected.shape
        np.testing.assert_array_equal(back[name], expected)
    np.testing.assert_array_equal(back["origin"], [0, 0, 0])
    np.testing.assert_array_equal(back["spacing"], [1, 1, 1])
    assert back["particles"].keys() == spheres.keys()
    for name, expected in spheres.items():
        assert back["particles"][name].dtype == expected.dtype
        np.testing.assert_array_equal(back["particles"][name], expected)


def test_stored_as_zyx_float32_chunked_shuffle_gzip(tmp_path):
    density, velocity = fields(3)
    path = SnapshotSeries(tmp_path, every=1).write(0, 0.0, density.astype(np.float64), velocity)
    with h5py.File(path, "r") as h5:
        assert h5["density"].shape == SHAPE_ZYX and h5["velocity"].shape == (*SHAPE_ZYX, 3)
        for name in ("density", "velocity"):
            dataset = h5[name]
            assert dataset.dtype == np.float32 and dataset.chunks is not None
            assert dataset.compression == "gzip" and dataset.shuffle
        i, j, k = 5, 1, 3
        assert h5["density"][k, j, i] == density[i, j, k]
        np.testing.assert_array_equal(h5["velocity"][k, j, i], velocity[i, j, k])
        assert h5.attrs["step"] == 0 and h5.attrs["units"] == "lattice units"


def test_slices_round_trip_the_mid_planes(tmp_path):
    density, velocity = fields(4)
    path = SnapshotSeries(tmp_path, every=1, fields="slices").write(7, 0.7, density, velocity)
    back = read_snapshot(path)
    assert back["slice_index"] == {"x": 3, "y": 2, "z": 2} and "density" not in back
    np.testing.assert_array_equal(back["density_x"], density[3, :, :])
    np.testing.assert_array_equal(back["velocity_x"], velocity[3, :, :])
    np.testing.assert_array_equal(back["density_y"], density[:, 2, :])
    np.testing.assert_array_equal(back["velocity_y"], velocity[:, 2, :])
    np.testing.assert_array_equal(back["density_z"], density[:, :, 2])
    np.testing.assert_array_equal(back["velocity_z"], velocity[:, :, 2])
    with h5py.File(path, "r") as h5:
        assert h5["slice_x/density"].shape == (4, 5, 1)
        assert h5["slice_y/density"].shape == (4, 1, 6)
        assert h5["slice_z/velocity"].shape == (1, 5, 6, 3)

    only = read_snapshot(
        SnapshotSeries(tmp_path / "xz", every=1, fields="slices", slice_axes="zx").write(7, 0.7, density, velocity)
    )
    assert only["slice_index"] == {"x": 3, "z": 2} and "density_y" not in only


@pytest.mark.parametrize("k", [2, 3])
def test_subsample_round_trip_records_spacing_and_origin(tmp_path, k):
    density, velocity = fields(5)
    back = read_snapshot(
        SnapshotSeries(tmp_path, every=1, fields="subsample", subsample=k).write(1, 1.0, density, velocity)
    )
    np.testing.assert_array_equal(back["density"], density[::k, ::k, ::k])
    np.testing.assert_array_equal(back["velocity"], velocity[::k, ::k, ::k])
    np.testing.assert_array_equal(back["spacing"], [k, k, k])
    np.testing.assert_array_equal(back["origin"], [0, 0, 0])
    assert back["grid_shape"] == SHAPE


def check_index_matches_files(folder, root):
    """Every HDF reference names a dataset of exactly its Dimensions, and every mesh has its fields' shape."""
    references = 0
    for item in root.iter("DataItem"):
        if item.get("Format") != "HDF":
            continue
        file_name, dataset = item.text.strip().split(":")
        with h5py.File(folder / file_name, "r") as h5:
            assert dims(item.get("Dimensions")) == h5[dataset].shape, dataset
        references += 1
    for grid in root.iter("Grid"):
        topology = grid.find("Topology")
        if topology is None or topology.get("TopologyType") != "3DCoRectMesh":
            continue
        for attribute in grid.findall("Attribute"):
            shape = dims(attribute.find("DataItem").get("Dimensions"))
            assert shape[:3] == dims(topology.get("Dimensions"))
    return references


@pytest.mark.parametrize(
    ("mode", "meshes"),
    [
        ("full", {"fluid": ((4, 5, 6), (0, 0, 0), (1, 1, 1))}),
        ("subsample", {"fluid": ((2, 3, 3), (0, 0, 0), (2, 2, 2))}),
        (
            "slices",
            {
                "slice_x": ((4, 5, 1), (0, 0, 3), (1, 1, 1)),
                "slice_y": ((4, 1, 6), (0, 2, 0), (1, 1, 1)),
                "slice_z": ((1, 5, 6), (2, 0, 0), (1, 1, 1)),
            },
        ),
    ],
)
def test_xdmf_lists_each_snapshot_in_zyx_order(tmp_path, mode, meshes):
    """meshes: expected Dimensions, Origin and Spacing per temporal collection, all in z, y, x order."""
    series = SnapshotSeries(tmp_path, every=10, fields=mode)
    steps, times = [0, 10, 20], [0.0, 0.5, 1.25]
    for step, time in zip(steps, times, strict=True):
        series.write(step, time, *fields(step))
        root = parse_index(tmp_path)  # valid after every write
    assert root.tag == "Xdmf" and root.get("Version") == "3.0"

    for name, (shape_zyx, origin_zyx, spacing_zyx) in meshes.items():
        grids = collection(root, name)
        assert len(grids) == len(steps)
        assert [float(g.find("Time").get("Value")) for g in grids] == times
        for grid, step in zip(grids, steps, strict=True):
            assert grid.get("GridType") == "Uniform"
            topology = grid.find("Topology")
            assert topology.get("TopologyType") == "3DCoRectMesh" and dims(topology.get("Dimensions")) == shape_zyx
            geometry = grid.find("Geometry")
            assert geometry.get("GeometryType") == "ORIGIN_DXDYDZ"
            origin, spacing = geometry.findall("DataItem")
            assert floats(origin.text) == origin_zyx and floats(spacing.text) == spacing_zyx
            attributes = {a.get("Name"): a for a in grid.findall("Attribute")}
            assert attributes["density"].get("AttributeType") == "Scalar"
            assert attributes["velocity"].get("AttributeType") == "Vector"
            group = "" if name == "fluid" else f"/{name}"
            for field, shape in (("density", shape_zyx), ("velocity", (*shape_zyx, 3))):
                item = attributes[field].find("DataItem")
                assert item.text.strip() == f"{snapshot_name(step)}:{group}/{field}"
                assert dims(item.get("Dimensions")) == shape
                assert item.get("NumberType") == "Float" and item.get("Precision") == "4"
    assert check_index_matches_files(tmp_path, root) == 2 * len(meshes) * len(steps)


def test_xdmf_particles_are_a_polyvertex_grid(tmp_path):
    series = SnapshotSeries(tmp_path, every=1)
    series.write(0, 0.0, *fields(0))  # no particles: no particle grid for this time
    spheres = particles(6, count=4)
    series.write(1, 0.5, *fields(1), particles=spheres)
    root = parse_index(tmp_path)

    (grid,) = collection(root, "particles")
    assert float(grid.find("Time").get("Value")) == 0.5
    topology = grid.find("Topology")
    assert topology.get("TopologyType") == "Polyvertex" and topology.get("NumberOfElements") == "4"
    geometry = grid.find("Geometry")
    assert geometry.get("GeometryType") == "XYZ"
    assert geometry.find("DataItem").text.strip() == "snapshot_000001.h5:/particles/positions"
    kinds = {a.get("Name"): a.get("AttributeType") for a in grid.findall("Attribute")}
    assert kinds == {
        "radii": "Scalar",
        "velocities": "Vector",
        "sphere_id": "Scalar",
        "quaternions_0": "Scalar",
        "quaternions_1": "Scalar",
        "quaternions_2": "Scalar",
        "quaternions_3": "Scalar",
    }
    check_index_matches_files(tmp_path, root)


def test_reopened_series_keeps_earlier_snapshots(tmp_path):
    SnapshotSeries(tmp_path, every=5).write(0, 0.0, *fields(0))
    resumed = SnapshotSeries(tmp_path, every=5)
    resumed.write(5, 1.0, *fields(5))
    assert list_snapshots(tmp_path) == [tmp_path / "snapshot_000000.h5", tmp_path / "snapshot_000005.h5"]
    grids = collection(parse_index(tmp_path), "fluid")
    assert [g.find("Time").get("Value") for g in grids] == ["0.0", "1.0"]


def assert_failed_write_left_nothing(folder, steps_before):
    assert list_snapshots(folder) == [folder / snapshot_name(s) for s in steps_before]
    assert sorted(p.name for p in folder.iterdir()) == sorted(
        [snapshot_name(s) for s in steps_before] + ["series.xdmf"]
    )
    for step in steps_before:
        np.testing.assert_array_equal(read_snapshot(folder / snapshot_name(step))["density"], fields(step)[0])
    grids = collection(parse_index(folder), "fluid")
    assert [int(g.get("Name").split("_")[-1]) for g in grids] == steps_before
    check_index_matches_files(folder, parse_index(folder))


def test_write_failing_at_the_rename_leaves_no_file(tmp_path, monkeypatch):
    series = SnapshotSeries(tmp_path, every=10)
    for step in (0, 10):
        series.write(step, step / 10, *fields(step))

    def refuse(source, target):
        raise OSError("disk gone")

    with monkeypatch.context() as patch:
        patch.setattr(output.os, "replace", refuse)
        with pytest.raises(OSError, match="disk gone"):
            series.write(20, 2.0, *fields(20), particles=particles(0))
    assert_failed_write_left_nothing(tmp_path, [0, 10])

    series.write(20, 2.0, *fields(20))  # the series goes on once the disk is back
    assert len(collection(parse_index(tmp_path), "fluid")) == 3


def test_write_failing_inside_h5py_leaves_no_file(tmp_path, monkeypatch):
    series = SnapshotSeries(tmp_path, every=10)
    for step in (0, 10):
        series.write(step, step / 10, *fields(step))
    create_dataset = h5py.Group.create_dataset

    def fail_at_velocity(group, name, *args, **kwargs):
        if name == "velocity":  # density is already in the temporary file by now
            raise RuntimeError("killed mid-write")
        return create_dataset(group, name, *args, **kwargs)

    monkeypatch.setattr(h5py.Group, "create_dataset", fail_at_velocity)
    with pytest.raises(RuntimeError, match="killed mid-write"):
        series.write(20, 2.0, *fields(20))
    assert_failed_write_left_nothing(tmp_path, [0, 10])


def test_killed_process_leaves_only_a_temporary_file(tmp_path):
    """SIGKILL just before the rename: no final file; the next series removes the stale temporary file."""
    script = textwrap.dedent(f"""
        import os, signal, sys
        import numpy as np
        sys.path.insert(0, {str(ROOT / "tests")!r})
        from test_snapshots import fields
        from warpfibre.io import output, snapshots
        series = snapshots.SnapshotSeries({str(tmp_path)!r}, every=1)
        series.write(0, 0.0, *fields(0))
        output.os.replace = lambda source, target: os.kill(os.getpid(), signal.SIGKILL)
        series.write(1, 1.0, *fields(1))
    """)
    done = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, timeout=60)
    assert done.returncode == -signal.SIGKILL, done.stderr.decode()
    assert not (tmp_path / snapshot_name(1)).exists()
    assert len(list(tmp_path.glob(".snapshot_000001.h5.*.tmp"))) == 1

    SnapshotSeries(tmp_path, every=1)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["series.xdmf", snapshot_name(0)]
    assert len(collection(parse_index(tmp_path), "fluid")) == 1


def test_due_every_n_steps(tmp_path):
    series = SnapshotSeries(tmp_path, every=5)
    assert [step for step in range(17) if series.due(step)] == [0, 5, 10, 15]
    assert all(SnapshotSeries(tmp_path, every=1).due(step) for step in range(4))
    for every in (0, -3, 2.5):
        with pytest.raises(ValueError, match="every"):
            SnapshotSeries(tmp_path, every=every)


def test_bad_input_is_refused_before_any_file(tmp_path):
    density, velocity = fields(0)
    with pytest.raises(ValueError, match="fields"):
        SnapshotSeries(tmp_path, every=1, fields="everything")
    with pytest.raises(ValueError, match="slice_axes"):
        SnapshotSeries(tmp_path, every=1, fields="slices", slice_axes="xw")
    series = SnapshotSeries(tmp_path, every=1)
    with pytest.raises(ValueError, match="velocity"):
        series.write(0, 0.0, density, velocity[..., :2])
    with pytest.raises(ValueError, match="written by the snapshot series"):
        series.write(0, 0.0, density, velocity, attributes={"step": 3})
    with pytest.raises(ValueError, match="JSON"):
        series.write(0, 0.0, density, velocity, attributes={"when": object()})
    with pytest.raises(ValueError, match="positions"):
        series.write(0, 0.0, density, velocity, particles={"positions": np.zeros((3, 2))})
    assert list(tmp_path.iterdir()) == []


READ_WITH_VTK = """
import json, sys
from vtkmodules.vtkCommonExecutionModel import vtkStreamingDemandDrivenPipeline
from vtkmodules.vtkIOXdmf2 import vtkXdmfReader
from vtkmodules.util.numpy_support import vtk_to_numpy

reader = vtkXdmfReader()
reader.SetFileName(sys.argv[1])
reader.UpdateInformation()
times = reader.GetOutputInformation(0).Get(vtkStreamingDemandDrivenPipeline.TIME_STEPS())
reader.UpdateTimeStep(float(sys.argv[2]))
tree = reader.GetOutputDataObject(0)
blocks = {}
for b in range(tree.GetNumberOfBlocks()):
    data = tree.GetBlock(b)
    arrays = data.GetPointData()
    block = {name: vtk_to_numpy(arrays.GetArray(name)).tolist()
             for name in (arrays.GetArrayName(a) for a in range(arrays.GetNumberOfArrays()))}
    if data.IsA("vtkImageData"):
        block.update(dimensions=data.GetDimensions(), origin=data.GetOrigin(), spacing=data.GetSpacing())
    else:
        block["points"] = vtk_to_numpy(data.GetPoints().GetData()).tolist()
    blocks[tree.GetMetaData(b).Get(tree.NAME())] = block
print(json.dumps({"times": list(times), "blocks": blocks}))
"""


@pytest.mark.skipif(importlib.util.find_spec("vtkmodules.vtkIOXdmf2") is None, reason="VTK without its XDMF reader")
@pytest.mark.parametrize("mode", ["full", "subsample"])
def test_vtk_xdmf_reader_sees_x_fastest(tmp_path, mode):
    """ParaView's XDMF reader (run apart: a VTK crash must not take pytest with it) gets nx, ny, nz and x fastest."""
    series = SnapshotSeries(tmp_path, every=1, fields=mode, subsample=2)
    series.write(0, 0.0, *fields(0))
    density, velocity = fields(1)
    spheres = particles(1)
    series.write(1, 0.5, density, velocity, particles=spheres)
    done = subprocess.run(
        [sys.executable, "-c", READ_WITH_VTK, str(tmp_path / "series.xdmf"), "0.5"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    seen = json.loads(done.stdout.splitlines()[-1])
    assert seen["times"] == [0.0, 0.5]

    k = 2 if mode == "subsample" else 1
    expected_density, expected_velocity = density[::k, ::k, ::k], velocity[::k, ::k, ::k]
    fluid = seen["blocks"]["fluid"]
    assert tuple(fluid["dimensions"]) == expected_density.shape and tuple(fluid["spacing"]) == (k, k, k)
    # VTK point ids run x fastest: the Fortran order of an (nx, ny, nz) array
    np.testing.assert_array_equal(np.float32(fluid["density"]), expected_density.ravel(order="F"))
    np.testing.assert_array_equal(np.float32(fluid["velocity"]), expected_velocity.reshape(-1, 3, order="F"))
    points = seen["blocks"]["particles"]
    np.testing.assert_array_equal(points["points"], spheres["positions"])
    np.testing.assert_array_equal(points["quaternions_2"], spheres["quaternions"][:, 2])
    np.testing.assert_array_equal(points["radii"], spheres["radii"])
