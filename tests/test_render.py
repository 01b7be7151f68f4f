"""Rendering with a real off-screen renderer (.ci/run installs libegl1 and libgl1-mesa-dri): the spheres appear
where they are. Renders run in a subprocess, since VTK crashes instead of raising without OpenGL."""

import subprocess
import sys

import matplotlib.image as mpimg
import numpy as np
import pytest

from warpfibre.io.render import SPHERE_COLOUR, rendering_works
from warpfibre.io.snapshots import SnapshotSeries


def snapshot_with_sphere(folder, centre, shape=(40, 20, 30), radius=3.0):
    series = SnapshotSeries(folder, every=1)
    velocity = np.zeros((*shape, 3), np.float32)
    velocity[..., 0] = np.linspace(-0.01, 0.01, shape[2])[None, None, :]
    return series.write(5, 5.0, np.ones(shape, np.float32), velocity,
                        particles={"positions": np.array([centre], float), "radius": np.array([radius])})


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
