"""The fibre joint algebra on the device, in float64: the structs and wp.funcs of the one-block particle step
(kernels.particle_block), which runs the algorithm of warpfibre.fibres.advance_chains (bending torques, prediction,
block-Thomas joint solve, impulses, integration, projection) inside the captured step.

* Ball joints (flexible, bending) have three active rows; their blocks are 3x3 throughout (Jacobian rows
  [1, -[b]x] on each side), and each Thomas pivot is inverted once in closed form (symmetric adjugate). The NumPy
  reference carries 6x6 blocks with the rotational rows switched off; in exact arithmetic the two are the same.
* Welds (stiff) keep 6x6 blocks; each pivot is inverted once, by its 3x3 blocks (spd_inverse6), and the inverse
  serves the coupling block, the right-hand side and the back substitution.
* The inverse generalised mass is built in 3x3 blocks by a Schur complement on the mass (inverse_mass_blocks).
"""

import warp as wp

from .rigid import rotate_quaternion, skew

mat66d = wp.types.matrix(shape=(6, 6), dtype=wp.float64)
vec6d = wp.types.vector(length=6, dtype=wp.float64)

BENDING = 1
STIFF = 2


@wp.struct
class InverseMass:
    """Per sphere (S,) the blocks of the inverse generalised mass W = [[lin, mix], [mix^T, rot]] (kernels.rigid:
    lin acts on forces, rot on torques; lattice units, 1 / mass and 1 / (mass length^2))."""

    lin: wp.array(dtype=wp.mat33d)
    mix: wp.array(dtype=wp.mat33d)
    rot: wp.array(dtype=wp.mat33d)


@wp.struct
class JointScratch:
    """Per joint (J,) what the forward elimination leaves for the back substitution.

    rod_plus, rod_minus: world rods b+ of the joint's first sphere and b- of its second (lattice lengths).
    Ball joints: ball_pivot the inverse Thomas pivot D'^-1, ball_upper the coupling block to the next joint,
    ball_rhs the eliminated right-hand side (3x3, 3x3, 3). Welds: weld_pivot, weld_upper and weld_rhs likewise
    (6x6, 6x6, 6). Arrays of a joint kind a fibre set lacks
    may have length 1.
    """

    rod_plus: wp.array(dtype=wp.vec3d)
    rod_minus: wp.array(dtype=wp.vec3d)
    ball_pivot: wp.array(dtype=wp.mat33d)
    ball_upper: wp.array(dtype=wp.mat33d)
    ball_rhs: wp.array(dtype=wp.vec3d)
    weld_pivot: wp.array(dtype=mat66d)
    weld_upper: wp.array(dtype=mat66d)
    weld_rhs: wp.array(dtype=vec6d)


# --- small dense algebra ----------------------------------------------------------------------------------------


@wp.func
def spd_inverse3(a: wp.mat33d):
    """Inverse of a symmetric 3x3 matrix by its adjugate (reads the upper triangle; one division, short chains)."""
    c00 = a[1, 1] * a[2, 2] - a[1, 2] * a[1, 2]
    c01 = a[0, 2] * a[1, 2] - a[0, 1] * a[2, 2]
    c02 = a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1]
    c11 = a[0, 0] * a[2, 2] - a[0, 2] * a[0, 2]
    c12 = a[0, 1] * a[0, 2] - a[0, 0] * a[1, 2]
    c22 = a[0, 0] * a[1, 1] - a[0, 1] * a[0, 1]
    r = wp.float64(1.0) / (a[0, 0] * c00 + a[0, 1] * c01 + a[0, 2] * c02)
    return wp.mat33d(c00 * r, c01 * r, c02 * r, c01 * r, c11 * r, c12 * r, c02 * r, c12 * r, c22 * r)


@wp.func
def spd_inverse6(a: mat66d):
    """Inverse of a symmetric positive definite 6x6 matrix [[P, Q], [Q^T, R]] by its 3x3 blocks (Schur complement
    on R): with T = Q R^-1 and S = P - T Q^T, a^-1 = [[S^-1, -S^-1 T], [-(S^-1 T)^T, R^-1 + T^T S^-1 T]]. Two
    closed-form 3x3 inverses and independent 3x3 products: shorter dependency chains than a 6x6 Cholesky."""
    p = wp.mat33d()
    q = wp.mat33d()
    r = wp.mat33d()
    for i in range(3):
        for j in range(3):
            p[i, j] = a[i, j]
            q[i, j] = a[i, 3 + j]
            r[i, j] = a[3 + i, 3 + j]
    r_inv = spd_inverse3(r)
    t = q * r_inv
    s_inv = spd_inverse3(p - t * wp.transpose(q))
    st = -(s_inv * t)
    return from_blocks(s_inv, st, wp.transpose(st), r_inv - wp.transpose(t) * st)


@wp.func
def to6(a: wp.vec3d, b: wp.vec3d):
    return vec6d(a[0], a[1], a[2], b[0], b[1], b[2])


@wp.func
def head(v: vec6d):
    return wp.vec3d(v[0], v[1], v[2])


@wp.func
def tail(v: vec6d):
    return wp.vec3d(v[3], v[4], v[5])


@wp.func
def from_blocks(tl: wp.mat33d, tr: wp.mat33d, bl: wp.mat33d, br: wp.mat33d):
    """The 6x6 matrix [[tl, tr], [bl, br]]."""
    out = mat66d()
    for i in range(3):
        for j in range(3):
            out[i, j] = tl[i, j]
            out[i, 3 + j] = tr[i, j]
            out[3 + i, j] = bl[i, j]
            out[3 + i, 3 + j] = br[i, j]
    return out


# --- the generalised inverse mass -------------------------------------------------------------------------------


@wp.func
def inverse_mass_blocks(mass: wp.float64, inertia: wp.mat33d, moment: wp.vec3d):
    """Blocks (lin, mix, rot) of W = [[M 1, -[s]x], [[s]x, I]]^-1 (s: the markers' first moment, kernels.rigid).

    Schur complement on the (scalar) mass: rot = (I + [s]x [s]x / M)^-1, mix = [s]x rot / M,
    lin = 1 / M - [s]x rot [s]x / M^2: one symmetric 3x3 inverse instead of a 6x6 one.
    """
    s = skew(moment)
    inv_m = wp.float64(1.0) / mass
    rot = spd_inverse3(inertia + s * s * inv_m)
    sr = s * rot
    lin = wp.identity(n=3, dtype=wp.float64) * inv_m - sr * s * (inv_m * inv_m)
    return lin, sr * inv_m, rot


@wp.func
def apply_inverse_mass(w: InverseMass, a: int, lin_part: wp.vec3d, ang_part: wp.vec3d):
    """W of sphere a times the generalised vector (lin_part, ang_part); returns (linear, angular)."""
    mix = w.mix[a]
    return w.lin[a] * lin_part + mix * ang_part, wp.transpose(mix) * lin_part + w.rot[a] * ang_part


@wp.func
def ball_block(lin: wp.mat33d, mix: wp.mat33d, rot: wp.mat33d, s1: wp.mat33d, s2: wp.mat33d):
    """J1 W J2^T for ball rows J1 = [1, -S1], J2 = [1, -S2] on one sphere (S = [b]x of the rod): 3x3."""
    return lin + mix * s2 - s1 * wp.transpose(mix) - s1 * (rot * s2)


@wp.func
def weld_block(lin: wp.mat33d, mix: wp.mat33d, rot: wp.mat33d, s1: wp.mat33d, s2: wp.mat33d):
    """J1 W J2^T for weld rows J1 = [[1, -S1], [0, 1]], J2 = [[1, -S2], [0, 1]] on one sphere: 6x6."""
    return from_blocks(ball_block(lin, mix, rot, s1, s2), mix - s1 * rot, wp.transpose(mix) + rot * s2, rot)


@wp.func
def orientation_error(qa: wp.quatd, qb: wp.quatd, rel0: wp.quatd):
    """2 sign(w) vec(q_b (x) conj(q_a (x) rel0)): the weld's orientation drift."""
    e = qb * wp.quat_inverse(qa * rel0)
    sign = wp.float64(1.0)
    if e[3] < wp.float64(0.0):
        sign = wp.float64(-1.0)
    return wp.vec3d(wp.float64(2.0) * sign * e[0], wp.float64(2.0) * sign * e[1], wp.float64(2.0) * sign * e[2])


@wp.func
def finish_sphere(
    a: int,
    impulse_lin: wp.vec3d,
    impulse_ang: wp.vec3d,
    rhs_kind: int,
    dt: wp.float64,
    w: InverseMass,
    position: wp.array(dtype=wp.vec3d),
    velocity: wp.array(dtype=wp.vec3d),
    angular_velocity: wp.array(dtype=wp.vec3d),
    orientation: wp.array(dtype=wp.quatd),
):
    """Apply the generalised joint impulse J^T lambda of sphere a and move it.

    rhs_kind 0 (velocity level): velocity holds the prediction; U += W J^T lambda, then x += dt U and q by dt
    Omega. rhs_kind 1 (projection): x and q move by W J^T mu (one unit of time).
    """
    du, dom = apply_inverse_mass(w, a, impulse_lin, impulse_ang)
    if rhs_kind == 0:
        u = velocity[a] + du
        om = angular_velocity[a] + dom
        velocity[a] = u
        angular_velocity[a] = om
        position[a] = position[a] + dt * u
        orientation[a] = rotate_quaternion(orientation[a], om, dt)
    else:
        position[a] = position[a] + du
        orientation[a] = rotate_quaternion(orientation[a], dom, wp.float64(1.0))


@wp.func
def joint_bending_torque(scale: wp.float64, a: int, orientation: wp.array(dtype=wp.quatd),
                         b_plus0: wp.array(dtype=wp.vec3d), b_minus0: wp.array(dtype=wp.vec3d)):
    """The bending torque gamma e1 x e2 of the joint between spheres a and a + 1 on sphere a (its opposite acts on
    a + 1), e1, e2 their unit rods to the joint (the paper's Eq. 1), as scale j1 x j2 with scale = gamma / j^2: one
    float64 division per fibre, not six per joint."""
    return scale * wp.cross(wp.quat_rotate(orientation[a], b_plus0[a]), -wp.quat_rotate(orientation[a + 1],
                                                                                        b_minus0[a + 1]))
