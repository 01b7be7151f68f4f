"""D3Q19 lattice: velocity and weight tables, and the per-node physics shared by every fluid kernel.

The tables are plain Python tuples so that the host side (tests, NumPy references) reads the very
same numbers the kernels are compiled with. Directions are ordered so that the opposite of an odd
direction ``i`` is ``i + 1``: TRT works on those nine pairs plus the rest population.

Populations are stored as deviations from the rest weights, ``g_i = f_i - w_i`` (rest density 1),
which keeps float32 round-off in the equilibrium-dominated populations small (METHOD.md §1.4).
"""

import warp as wp

Q = 19

#: Lattice velocities c_i, as (cx, cy, cz) per direction.
VELOCITIES = (
    (0, 0, 0),
    (1, 0, 0), (-1, 0, 0),
    (0, 1, 0), (0, -1, 0),
    (0, 0, 1), (0, 0, -1),
    (1, 1, 0), (-1, -1, 0),
    (1, -1, 0), (-1, 1, 0),
    (1, 0, 1), (-1, 0, -1),
    (1, 0, -1), (-1, 0, 1),
    (0, 1, 1), (0, -1, -1),
    (0, 1, -1), (0, -1, 1),
)  # fmt: skip

#: Weights w_i: 1/3 at rest, 1/18 along the axes, 1/36 along the face diagonals.
WEIGHTS = tuple(1.0 / 3.0 if sum(map(abs, c)) == 0 else (1.0 / 18.0 if sum(map(abs, c)) == 1 else 1.0 / 36.0)
                for c in VELOCITIES)

#: Index of the direction opposite to each direction.
OPPOSITE = tuple(VELOCITIES.index(tuple(-v for v in c)) for c in VELOCITIES)

#: Squared speed of sound.
CS2 = 1.0 / 3.0

#: Bytes moved per node and step by a two-buffer float32 D3Q19 update (19 reads + 19 writes).
BYTES_PER_NODE = 2 * Q * 4
#: Extra bytes per node and step when the kernel reads a per-node float32 force field.
FORCE_FIELD_BYTES_PER_NODE = 3 * 4

populations_vector = wp.types.vector(length=Q, dtype=wp.float32)


@wp.func
def node_moments(g: populations_vector, force: wp.vec3):
    """Density and velocity of one node with the Guo velocity shift (METHOD.md §1.3).

    Args:
        g: the node's pre-collision populations as deviations from the weights.
        force: total force density on the node (lattice units).

    Returns:
        (drho, u): the density deviation drho = sum g_i (rho = 1 + drho) and u with rho u = sum f_i c_i + F/2.
        drho is returned on its own because 1 + drho in float32 would round away the deviation that mass
        conservation rests on.
    """
    drho = float(0.0)
    momentum = wp.vec3(0.0)
    for i in range(Q):
        drho += g[i]
        momentum += g[i] * wp.vec3(float(wp.static(VELOCITIES[i][0])), float(wp.static(VELOCITIES[i][1])),
                                   float(wp.static(VELOCITIES[i][2])))
    u = (momentum + 0.5 * force) / (1.0 + drho)
    return drho, u


@wp.func
def equilibrium_deviation(w: float, c: wp.vec3, drho: float, u: wp.vec3):
    """Second-order equilibrium minus the rest weight, f_i^eq - w_i, for density 1 + drho."""
    cu = wp.dot(c, u)
    return w * (drho + (1.0 + drho) * (3.0 * cu + 4.5 * cu * cu - 1.5 * wp.dot(u, u)))


@wp.func
def collide_trt(g: populations_vector, drho: float, u: wp.vec3, force: wp.vec3, omega_plus: float,
                omega_minus: float):
    """TRT collision with the Guo source split into its even and odd parts (METHOD.md §1.2-1.3).

    BGK is the special case omega_minus == omega_plus. The odd source part carries the factor
    (1 - omega_minus/2), the even part (1 - omega_plus/2): only then does each step add exactly F
    to the momentum.

    Args:
        g: pre-collision populations (deviations from the weights).
        drho, u: the node's density deviation and shifted velocity (node_moments).
        force: total force density on the node.
        omega_plus, omega_minus: even and odd relaxation rates.

    Returns:
        Post-collision populations, as deviations from the weights.
    """
    out = populations_vector()
    rho = 1.0 + drho
    usq = wp.dot(u, u)
    uf = wp.dot(u, force)
    # rest population: only even parts
    w0 = float(wp.static(WEIGHTS[0]))
    eq0 = w0 * (drho - 1.5 * rho * usq)
    out[0] = g[0] - omega_plus * (g[0] - eq0) + (1.0 - 0.5 * omega_plus) * (-3.0 * w0 * uf)
    for p in range(9):
        i = wp.static(2 * p + 1)
        j = wp.static(2 * p + 2)
        w = float(wp.static(WEIGHTS[2 * p + 1]))
        c = wp.vec3(float(wp.static(VELOCITIES[2 * p + 1][0])), float(wp.static(VELOCITIES[2 * p + 1][1])),
                    float(wp.static(VELOCITIES[2 * p + 1][2])))
        cu = wp.dot(c, u)
        cf = wp.dot(c, force)
        eq_even = w * (drho + rho * (4.5 * cu * cu - 1.5 * usq))
        eq_odd = 3.0 * w * rho * cu
        src_even = w * (9.0 * cu * cf - 3.0 * uf)
        src_odd = 3.0 * w * cf
        even = 0.5 * (g[i] + g[j])
        odd = 0.5 * (g[i] - g[j])
        d_even = -omega_plus * (even - eq_even) + (1.0 - 0.5 * omega_plus) * src_even
        d_odd = -omega_minus * (odd - eq_odd) + (1.0 - 0.5 * omega_minus) * src_odd
        out[i] = g[i] + d_even + d_odd
        out[j] = g[j] + d_even - d_odd
    return out

