"""Small NumPy references of the fluid kernels (float64), written from the formulas of METHOD.md §1."""

import numpy as np

from warpfibre.kernels.lattice import OPPOSITE, VELOCITIES, WEIGHTS

C = np.array(VELOCITIES, dtype=np.int64)
W = np.array(WEIGHTS)
OPP = np.array(OPPOSITE)


def equilibrium(rho, u):
    """f^eq, shape (19, *rho.shape)."""
    cu = np.einsum("qa,...a->q...", C, u)
    usq = (u * u).sum(-1)
    return W[:, None, None, None] * rho * (1 + 3 * cu + 4.5 * cu ** 2 - 1.5 * usq)


def stream(f_post, wall_axes=(), faces=None):
    """Pull streaming with periodic wrap and half-way bounce-back walls normal to each of wall_axes.

    faces: [axis][0 lower, 1 upper] -> (3,) face velocities. A source beyond several faces at once (an edge or a
    corner link) bounces back from the node with the mean of those faces' velocities.
    """
    faces = np.zeros((3, 2, 3)) if faces is None else np.asarray(faces, float)
    out = np.empty_like(f_post)
    n = f_post.shape[1:]
    node = np.indices(n)  # (3, nx, ny, nz)
    for i, c in enumerate(C):
        out[i] = np.roll(f_post[i], shift=tuple(c), axis=(0, 1, 2))
        crossed = np.zeros(n)
        wall_velocity = np.zeros((*n, 3))
        for axis in wall_axes:
            source = node[axis] - c[axis]
            for side, beyond in ((0, source < 0), (1, source >= n[axis])):
                crossed += beyond
                wall_velocity += beyond[..., None] * faces[axis, side]
        hit = crossed > 0
        mean = wall_velocity[hit] / crossed[hit][:, None]
        out[i][hit] = f_post[OPP[i]][hit] + 6 * W[i] * (mean @ c)
    return out


def collide(f, force, omega_plus, omega_minus):
    """TRT (BGK when the rates are equal) with the Guo source; returns (f_post, rho, u)."""
    rho = f.sum(0)
    u = (np.einsum("qa,q...->...a", C, f) + 0.5 * force) / rho[..., None]
    feq = equilibrium(rho, u)
    cu = np.einsum("qa,...a->q...", C, u)
    cf = np.einsum("qa,...a->q...", C, force)
    uf = (u * force).sum(-1)
    s = W[:, None, None, None] * (3 * cf - 3 * uf + 9 * cu * cf)
    plus = lambda a: 0.5 * (a + a[OPP])  # noqa: E731
    minus = lambda a: 0.5 * (a - a[OPP])  # noqa: E731
    post = (f - omega_plus * (plus(f) - plus(feq)) - omega_minus * (minus(f) - minus(feq))
            + (1 - omega_plus / 2) * plus(s) + (1 - omega_minus / 2) * minus(s))
    return post, rho, u
