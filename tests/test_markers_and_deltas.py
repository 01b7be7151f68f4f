"""Delta kernels and marker patterns against their defining properties (METHOD.md §2.3-2.4)."""

import numpy as np
import pytest

from warpfibre.runtime import init_warp
from warpfibre.setup.markers import default_marker_count, fibonacci_directions, marker_volume

wp = init_warp()
from warpfibre.kernels.ibm import evaluate_deltas  # noqa: E402


def deltas(r, device):
    r_wp = wp.array(np.asarray(r, np.float32), dtype=float, device=device)
    roma, peskin = wp.zeros_like(r_wp), wp.zeros_like(r_wp)
    wp.launch(evaluate_deltas, dim=len(r), inputs=[r_wp, roma, peskin], device=device)
    return roma.numpy().astype(np.float64), peskin.numpy().astype(np.float64)


@pytest.mark.parametrize("shift", [0.0, 0.13, 0.5, 0.77])
def test_delta_partition_of_unity_and_first_moment(device, shift):
    j = np.arange(-3, 4)
    r = shift - j
    roma, peskin = deltas(r, device)
    for phi in (roma, peskin):
        assert phi.sum() == pytest.approx(1.0, abs=1e-6)
        assert (r * phi).sum() == pytest.approx(0.0, abs=1e-6)
    assert np.all(roma[np.abs(r) > 1.5] == 0) and np.all(peskin[np.abs(r) > 2.0] == 0)


def test_delta_values(device):
    roma, peskin = deltas([0.0, 0.5, 1.0, 1.5], device)
    assert roma == pytest.approx([2 / 3, (1 + np.sqrt(0.25)) / 3, 1 / 6, 0.0], abs=1e-6)
    assert peskin == pytest.approx([0.5, (2 + np.sqrt(2)) / 8, 0.25, (2 - np.sqrt(2)) / 8], abs=1e-6)


def test_marker_count_and_volume_for_the_paper_sphere():
    """a = 6, r_d = 0.3: N_L = 409 markers of dV = 1.0008 (METHOD.md §0); 453 without retraction."""
    assert default_marker_count(6.0, 0.3) == 409
    assert marker_volume(6.0, 0.3, 409) == pytest.approx(1.0008, abs=1e-4)
    assert default_marker_count(6.0, 0.0) == 453


def test_fibonacci_pattern_is_uniform():
    n = fibonacci_directions(409)
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    assert np.abs(n.mean(axis=0)).max() < 2e-3
    assert np.allclose(n.T @ n / len(n), np.eye(3) / 3, atol=1e-3)
    points = 5.7 * n
    d = np.linalg.norm(points[:, None] - points[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    nearest = d.min(axis=1)
    assert 0.8 < nearest.min() and nearest.max() < 1.05 and 0.9 < nearest.mean() < 1.0


def numpy_weights(points, shape, phi):
    """Dense (M, nx, ny, nz) interpolation weights with periodic images, float64."""
    grids = [np.arange(n) for n in shape]
    out = np.zeros((len(points), *shape))
    for m, p in enumerate(points):
        w = []
        for axis, n in enumerate(shape):
            d = grids[axis] - p[axis]
            d = (d + n / 2) % n - n / 2  # nearest periodic image
            w.append(phi(d))
        out[m] = w[0][:, None, None] * w[1][None, :, None] * w[2][None, None, :]
    return out


def roma_np(r):
    a = np.abs(r)
    inner = (1 + np.sqrt(np.clip(1 - 3 * a * a, 0, None))) / 3
    outer = (5 - 3 * a - np.sqrt(np.clip(1 - 3 * (1 - a) ** 2, 0, None))) / 6
    return np.where(a <= 0.5, inner, np.where(a <= 1.5, outer, 0.0))


def peskin_np(r):
    a = np.abs(r)
    inner = (3 - 2 * a + np.sqrt(np.clip(1 + 4 * a - 4 * a * a, 0, None))) / 8
    outer = (5 - 2 * a - np.sqrt(np.clip(-7 + 12 * a - 4 * a * a, 0, None))) / 8
    return np.where(a <= 1.0, inner, np.where(a <= 2.0, outer, 0.0))


@pytest.mark.parametrize("kernel, phi", [("roma", roma_np), ("peskin", peskin_np)])
def test_interpolation_and_spreading_match_numpy(device, kernel, phi):
    """Interpolation and spreading (with periodic wrap) against dense NumPy weights; spreading is the adjoint."""
    from warpfibre.kernels.ibm import interpolate_kernel, spread_kernel

    shape = (7, 6, 5)
    rng = np.random.default_rng(3)
    points = rng.uniform(0, 1, (9, 3)) * np.array(shape)
    points[0] = [0.2, 5.9, 4.6]  # stencil across the periodic edges
    velocity = rng.normal(size=(*shape, 3))
    forces = rng.normal(size=(9, 3))
    volume = rng.uniform(0.5, 1.5, 9)
    weights = numpy_weights(points, shape, phi)
    pos = wp.array(points.astype(np.float32), dtype=wp.vec3, device=device)
    scene = wp.zeros(9, dtype=wp.int32, device=device)
    vel = wp.array(velocity.astype(np.float32), dtype=wp.vec3, device=device)
    out = wp.zeros(9, dtype=wp.vec3, device=device)
    wp.launch(interpolate_kernel(kernel), dim=9, inputs=[pos, scene, vel, *shape, out], device=device)
    assert np.allclose(out.numpy(), np.einsum("mxyz,xyzc->mc", weights, velocity), atol=1e-5)
    field = wp.zeros(shape, dtype=wp.vec3, device=device)
    wp.launch(spread_kernel(kernel), dim=9, inputs=[pos, scene, wp.array(forces.astype(np.float32), dtype=wp.vec3,
                                                                          device=device),
                                                 wp.array(volume.astype(np.float32), dtype=wp.float32, device=device),
                                                 *shape, field], device=device)
    expected = np.einsum("mxyz,mc->xyzc", weights, forces * volume[:, None])
    assert np.allclose(field.numpy(), expected, atol=1e-5)
    # total force is the same on both sides (partition of unity)
    assert np.allclose(field.numpy().sum(axis=(0, 1, 2)), (forces * volume[:, None]).sum(0), atol=1e-5)
