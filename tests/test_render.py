"""Rendering with a real off-screen renderer (.ci/run installs libegl1 and libgl1-mesa-dri): the spheres appear
where they are, and a fibre's picture shows its bend through its rods and joints. Renders run in a subprocess,
since VTK crashes instead of raising without OpenGL."""

import math
import subprocess
import sys
import textwrap
import warnings

import h5py
import matplotlib.image as mpimg
import numpy as np
import pytest

from conftest import DEVICE, ROOT
from warpfibre.io.render import JOINT_COLOUR, ROD_COLOUR, SPHERE_COLOUR, WALL_COLOUR, plot_series, rendering_works
from warpfibre.io.snapshots import SnapshotSeries, list_snapshots, read_snapshot
from warpfibre.setup.layout import straight_chain


def snapshot_with_sphere(folder, centre, shape=(40, 20, 30), radius=3.0, walls="none"):
    series = SnapshotSeries(folder, every=1)
    velocity = np.zeros((*shape, 3), np.float32)
    velocity[..., 0] = np.linspace(-0.01, 0.01, shape[2])[None, None, :]
    return series.write(5, 5.0, np.ones(shape, np.float32), velocity,
                        particles={"positions": np.array([centre], float), "radius": np.array([radius])},
                        attributes={"scene": {"domain": {"shape": list(shape), "walls": walls}}})


def sphere_pixels(png, half):
    image = mpimg.imread(png)[..., :3]
    width = image.shape[1] // 2
    panel = image[:, :width] if half == 0 else image[:, width:]
    red = (panel[..., 0] > 0.45) & (panel[..., 1] < 0.3) & (panel[..., 2] < 0.3)
    dark = panel.sum(axis=-1) < 0.3  # the black domain outline
    return red, dark


def test_renderer_is_installed():
    ok, reason = rendering_works()
    assert ok, reason


@pytest.mark.parametrize("centre", [[8.0, 10.0, 20.0], [30.0, 10.0, 8.0]])
def test_fibre_view_shows_the_sphere_where_it_is(tmp_path, centre):
    path = snapshot_with_sphere(tmp_path / "snap", centre)
    out = tmp_path / "picture.png"
    result = subprocess.run([sys.executable, "-m", "warpfibre", "render", str(path), "--out", str(out)],
                            capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, result.stderr[-2000:]
    red, dark = sphere_pixels(tmp_path / "picture-fibres.png", half=0)  # side view along y: x right, z up
    # the outline: the rows and columns that are dark over a large part of the panel (not the title text)
    rows = np.nonzero(dark.sum(axis=1) > 0.3 * dark.shape[1])[0]
    cols = np.nonzero(dark.sum(axis=0) > 0.3 * dark.shape[0])[0]
    left, right, top, bottom = cols.min(), cols.max(), rows.min(), rows.max()
    ys, xs = np.nonzero(red)
    assert len(xs) > 50
    # the sphere's centre, as a fraction of the outlined box (-0.5 .. n-0.5), within 3 % of the box
    fx = (xs.mean() - left) / (right - left)
    fz = (bottom - ys.mean()) / (bottom - top)
    assert fx == pytest.approx((centre[0] + 0.5) / 40, abs=0.03)
    assert fz == pytest.approx((centre[2] + 0.5) / 30, abs=0.03)
    assert (tmp_path / "picture-section.png").exists()
    assert SPHERE_COLOUR[0] > 0.45 and max(SPHERE_COLOUR[1:]) < 0.3  # the colour the pixel test looks for


@pytest.mark.parametrize("walls, horizontal, vertical", [("z", True, False), ("x", False, True), ("xz", True, True),
                                                          ("y", False, False)])
def test_the_walls_seen_edge_on_are_drawn_outside_the_outline(tmp_path, walls, horizontal, vertical):
    """Side view along y: walls normal to z are grey bands above and below the outlined box, walls normal to x bands
    left and right of it; walls normal to y (seen face-on) are not drawn."""
    path = snapshot_with_sphere(tmp_path / "snap", [20.0, 10.0, 15.0], walls=walls)
    out = tmp_path / "picture.png"
    result = subprocess.run([sys.executable, "-m", "warpfibre", "render", str(path), "--out", str(out)],
                            capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, result.stderr[-2000:]
    panel = mpimg.imread(tmp_path / "picture-fibres.png")[..., :3]
    panel = panel[:, :panel.shape[1] // 2]
    grey = (np.abs(panel - WALL_COLOUR[0]).max(axis=-1) < 0.08)
    dark = panel.sum(axis=-1) < 0.3
    rows = np.nonzero(dark.sum(axis=1) > 0.3 * dark.shape[1])[0]
    cols = np.nonzero(dark.sum(axis=0) > 0.3 * dark.shape[0])[0]
    left, right, top, bottom = cols.min(), cols.max(), rows.min(), rows.max()
    inner = slice(left + 5, right - 5), slice(top + 5, bottom - 5)
    # a slab one spacing thick is about 10 pixels wide here, 3 to 4 pixels out (the gap); the outline's anti-aliased
    # edge (grey too) lies within 2 pixels of it, the panels' grey divider farther out than 30
    near, edge = 30, 3
    above, below = grey[top - near:top - edge, inner[0]].sum(), grey[bottom + edge:bottom + near, inner[0]].sum()
    beside = grey[inner[1], left - near:left - edge].sum() + grey[inner[1], right + edge:right + near].sum()
    band = 0.5 * (right - left)  # a slab one spacing thick over the box's width: some hundreds of pixels
    assert (above > band and below > band) == horizontal, (above, below)
    assert (beside > band) == vertical, beside


# --- fibres: the bend shows in the rods and joints -----------------------------------------------------------------

QUICKSTART_SHAPE = (48, 24, 32)
QUICKSTART_CENTRE = np.array([23.5, 11.5, 15.5])
QUICKSTART_AXIS = np.array([0.6, 0.0, 0.8])
RADIUS, ROD = 4.0, 4.8  # the quickstart's a and j = rod_ratio * a
BEND_DEG = 40.0
OFF_CHORD = 1.0  # lattice units: beyond the half-width of a rod line and the radius (0.2 a) of a joint's dot


def fibre_marks(png):
    """The side view along y (left panel) of a fibre picture: the rod and joint pixels as (column, row) points,
    and the outlined domain box (left, right, top, bottom) in pixels."""
    panel = mpimg.imread(png)[..., :3]
    panel = panel[:, : panel.shape[1] // 2]
    r, g, b = panel[..., 0], panel[..., 1], panel[..., 2]
    # blue, also where a semi-transparent sphere lies over the rod (about (0.27, 0.25, 0.7) there)
    rod = (b > r + 0.25) & (b > g + 0.25)
    joint = (r > 0.8) & (g > 0.45) & (g < 0.85) & (b < 0.35)  # amber
    dark = panel.sum(axis=-1) < 0.3
    rows = np.nonzero(dark.sum(axis=1) > 0.3 * dark.shape[1])[0]
    cols = np.nonzero(dark.sum(axis=0) > 0.3 * dark.shape[0])[0]
    box = cols.min(), cols.max(), rows.min(), rows.max()
    points = lambda mask: np.column_stack(np.nonzero(mask)[::-1]).astype(float)  # noqa: E731
    return points(rod), points(joint), box


def off_chord_pixels(pixels, centres, box, shape=QUICKSTART_SHAPE):
    """How many of the pixels lie more than OFF_CHORD from the polyline through the sphere centres (x-z plane).

    A straight fibre's rods lie on that line; at a bent joint the two rods meet j sin(psi / 2) off the chord between
    the two centres (the rods are j long), which the spheres alone do not show."""
    left, right, top, bottom = box
    scale = (right - left) / shape[0]  # pixels per lattice unit (parallel projection: the same along z)
    # lattice x, z of every pixel; the outline runs from -0.5 to n - 0.5
    x = (pixels[:, 0] - left) / scale - 0.5
    z = (bottom - pixels[:, 1]) / scale - 0.5
    points = np.column_stack([x, z])
    ends = np.asarray(centres)[:, [0, 2]]
    distance = np.full(len(points), np.inf)
    for a, b in zip(ends[:-1], ends[1:], strict=True):
        t = np.clip((points - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
        distance = np.minimum(distance, np.linalg.norm(points - (a + t[:, None] * (b - a)), axis=1))
    return int((distance > OFF_CHORD).sum())


def fibre_snapshot(folder, centres, joints, step=1):
    """A snapshot of one fibre as write_snapshot stores it: centres (3, 3), joints (2, 3), identity orientations."""
    series = SnapshotSeries(folder, every=1)
    centres, joints = np.asarray(centres, float), np.asarray(joints, float)
    plus, minus = np.zeros_like(centres), np.zeros_like(centres)
    plus[:-1], minus[1:] = joints - centres[:-1], joints - centres[1:]
    psi = [math.acos(np.clip(plus[k] @ -minus[k + 1] / ROD**2, -1, 1)) for k in range(len(joints))]
    return series.write(step, float(step), np.ones(QUICKSTART_SHAPE, np.float32),
                        np.zeros((*QUICKSTART_SHAPE, 3), np.float32),
                        particles={"positions": centres, "radius": np.full(len(centres), RADIUS),
                                   "orientation": np.tile([0.0, 0.0, 0.0, 1.0], (len(centres), 1)),
                                   "fibre_start": np.array([0]), "fibre_length": np.array([len(centres)]),
                                   "rod_plus": plus, "rod_minus": minus, "joint_angle": np.array(psi)})


@pytest.fixture(scope="module")
def fibre_pictures(tmp_path_factory):
    """Fibre pictures, all rendered in one subprocess (one start of VTK): the quickstart run one step with its joints
    bent by 40 degrees in the x-z plane ("quickstart"); and snapshots built here: the quickstart's fibre straight,
    bent by 40 degrees at both joints with its centres in line, and straight without rods (as written before they
    were stored). Returns name -> (PNG, the snapshot read back)."""
    folder = tmp_path_factory.mktemp("fibres")
    result = subprocess.run([sys.executable, "-m", "warpfibre", "run", str(ROOT / "scenarios" / "quickstart.toml"),
                             "--device", DEVICE, "--out", str(folder / "quickstart"), "--quiet",
                             "--set", "run.steps=1", "--set", "output.render=false",
                             "--set", f"fibres.bend_angle={BEND_DEG}", "--set", "fibres.bend_axis=[0,1,0]"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    snapshots = {"quickstart": list_snapshots(folder / "quickstart" / "snapshots")[-1]}

    straight = straight_chain(QUICKSTART_CENTRE, QUICKSTART_AXIS, 3, ROD)
    axis = QUICKSTART_AXIS / np.linalg.norm(QUICKSTART_AXIS)
    normal = np.cross([0.0, 1.0, 0.0], axis)  # in the x-z plane, across the axis
    half = math.radians(BEND_DEG) / 2
    spacing = 2 * ROD * math.cos(half)  # centre to centre: the rods meet j sin(psi / 2) off the line
    in_line = QUICKSTART_CENTRE + np.outer([-1.0, 0.0, 1.0], spacing * axis)
    joints = 0.5 * (in_line[:-1] + in_line[1:]) + ROD * math.sin(half) * normal
    snapshots["straight"] = fibre_snapshot(folder / "straight", *straight)
    snapshots["in_line"] = fibre_snapshot(folder / "in_line", in_line, joints)
    snapshots["old"] = fibre_snapshot(folder / "old", *straight)
    with h5py.File(snapshots["old"], "a") as h5:
        del h5["particles/rod_plus"], h5["particles/rod_minus"]

    script = textwrap.dedent(f"""
        from warpfibre.io.render import render
        for name, path in {({k: str(v) for k, v in snapshots.items()})!r}.items():
            render(path, r"{folder}/" + name + ".png", kinds=("fibres",))
    """)
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, result.stderr[-2000:]
    return {name: (folder / f"{name}-fibres.png", read_snapshot(path)) for name, path in snapshots.items()}


def test_the_colours_the_pixel_tests_look_for():
    assert ROD_COLOUR[2] > ROD_COLOUR[0] + 0.25 and ROD_COLOUR[2] > ROD_COLOUR[1] + 0.25
    assert JOINT_COLOUR[0] > 0.8 and 0.45 < JOINT_COLOUR[1] < 0.85 and JOINT_COLOUR[2] < 0.35


def test_a_bent_fibre_shows_its_rods_off_the_line_of_its_centres(fibre_pictures):
    png, snapshot = fibre_pictures["quickstart"]
    particles = snapshot["particles"]
    assert particles["rod_plus"].shape == particles["rod_minus"].shape == (3, 3)  # write_snapshot stores the rods
    assert np.degrees(particles["joint_angle"]) == pytest.approx([BEND_DEG, BEND_DEG], abs=1.0)
    rods, joints, box = fibre_marks(png)
    bent = off_chord_pixels(np.concatenate([rods, joints]), particles["positions"], box)

    straight_png, straight_snapshot = fibre_pictures["straight"]
    s_rods, s_joints, s_box = fibre_marks(straight_png)
    straight = off_chord_pixels(np.concatenate([s_rods, s_joints]), straight_snapshot["particles"]["positions"], s_box)
    print(f"pixels off the chords: bent {bent} (of {len(rods)} rod, {len(joints)} joint pixels), "
          f"straight {straight} (of {len(s_rods)} rod, {len(s_joints)} joint pixels)")
    # both fibres drawn with their rods and joints ...
    assert min(len(rods), len(s_rods)) > 150 and min(len(joints), len(s_joints)) > 100
    # ... on the line through the centres where the fibre is straight, off it where it bends
    assert straight < 20
    assert bent > 200


def test_a_bend_with_the_centres_in_line_shows_in_the_rods(fibre_pictures):
    """Ball joints let the rods bend while the centres stay in line: spheres alone would look straight."""
    png, snapshot = fibre_pictures["in_line"]
    rods, joints, box = fibre_marks(png)
    off = off_chord_pixels(np.concatenate([rods, joints]), snapshot["particles"]["positions"], box)
    print(f"pixels off the line of the centres: {off} (of {len(rods)} rod, {len(joints)} joint pixels)")
    assert len(rods) > 150 and len(joints) > 100
    assert off > 200


def test_a_snapshot_without_rods_draws_the_spheres_alone(fibre_pictures):
    png, snapshot = fibre_pictures["old"]
    assert "rod_plus" not in snapshot["particles"]
    rods, joints, _ = fibre_marks(png)
    assert len(rods) == 0 and len(joints) == 0
    red, _ = sphere_pixels(png, half=0)
    assert red.sum() > 1000  # the spheres, opaque


# --- matplotlib figures: no legend of nothing ----------------------------------------------------------------------


def test_figures_without_labelled_lines_warn_nothing(tmp_path):
    from warpfibre.apps.runner import plot_profile

    rows = [{"distance_from_lower_wall": s, "u_x": 0.0, "u_y": 0.0, "u_z": 0.0} for s in (0.5, 1.5)]
    (tmp_path / "fibres.csv").write_text("step,fibre,psi_mean_deg,psi_largest_deg,psi_max_deg\n0,0,1,1,60\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # "No artists with labels found to put in legend" among them
        assert plot_profile(rows, tmp_path / "profile.png", "a fluid at rest")
        assert plot_series(tmp_path, tmp_path / "series.png")


def test_the_fibres_of_a_suspension_are_coloured_each_their_own():
    """Several fibres: each fibre's spheres one colour, different from fibre to fibre (a qualitative map), free
    spheres red; one fibre keeps the red the pixel tests look for."""
    from warpfibre.io.render import sphere_colours

    particles = {"positions": np.zeros((7, 3)), "fibre_start": np.array([0, 3, 6]),
                 "fibre_length": np.array([3, 3, 1])}
    colours = sphere_colours({"particles": particles})
    assert colours[0] == colours[1] == colours[2] and colours[3] == colours[4] == colours[5]
    assert colours[0] != colours[3] and colours[6] == SPHERE_COLOUR
    one = {"positions": np.zeros((3, 3)), "fibre_start": np.array([0]), "fibre_length": np.array([3])}
    assert sphere_colours({"particles": one}) == [SPHERE_COLOUR] * 3
