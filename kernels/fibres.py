"""Fibre sub-steps on the device: one thread per fibre runs the same algorithm as warpfibre.fibres.advance_chains
(bending torques, prediction, block-Thomas joint solve, impulses, integration, projection), so that the whole
particle update stays inside a captured CUDA graph (no host round trip per step).

One thread per fibre makes the step a latency problem (a fibre of six spheres is one serial chain of float64
work), so the solver is written for short dependency chains rather than generality:

* Ball joints (flexible, bending) have three active rows; their blocks are 3x3 throughout (Jacobian rows
  [1, -[b]x] on each side), and each Thomas pivot is inverted once in closed form (symmetric adjugate). The NumPy
  reference carries 6x6 blocks with the rotational rows switched off; in exact arithmetic the two are the same.
* Welds (stiff) keep 6x6 blocks; each pivot is inverted once, by its 3x3 blocks (spd_inverse6), and the inverse
  serves the coupling block, the right-hand side and the back substitution.
* The forward elimination carries the previous pivot, coupling block and right-hand side in registers; only
  what the back substitution needs is written to the per-joint scratch. The back substitution applies each
  sphere's impulse and (velocity level) integrates the sphere as soon as both of its joints are solved.
* The inverse generalised mass is built in 3x3 blocks by a Schur complement on the mass (inverse_mass_blocks).

advance_fibres_kernel(contacts, ball, weld) compiles only the joint kinds a fibre set has (wp.static); with
contacts it adds a per-sphere contact force to the loads (launched once per sub-step, kernels.contact computing
the force in between). Float64 throughout.
"""

import functools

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


# --- the joint solves (one fibre, one thread) -------------------------------------------------------------------


@wp.func
def solve_ball_chain(
    start: int,
    joints: int,
    joint0: int,
    rhs_kind: int,
    dt: wp.float64,
    beta: wp.float64,
    force_scale: wp.float64,
    b_plus0: wp.array(dtype=wp.vec3d),
    b_minus0: wp.array(dtype=wp.vec3d),
    w: InverseMass,
    scratch: JointScratch,
    position: wp.array(dtype=wp.vec3d),
    velocity: wp.array(dtype=wp.vec3d),
    angular_velocity: wp.array(dtype=wp.vec3d),
    orientation: wp.array(dtype=wp.quatd),
    joint_force: wp.array(dtype=vec6d),
):
    """Ball-joint chain (joints >= 1): solve (J W J^T) lambda = rhs with 3x3 blocks, apply, move the spheres.

    rhs = -J U - beta g / dt (rhs_kind 0, U the predicted velocities in velocity/angular_velocity; adds
    force_scale lambda to joint_force) or -g (rhs_kind 1, the position projection). g: the joint gaps
    x_k + b+_k - x_{k+1} - b-_{k+1}. Thomas: D'_k = D_k - U_{k-1}^T D'_{k-1}^-1 U_{k-1}, y_k likewise.
    """
    a = start
    bp = wp.quat_rotate(orientation[a], b_plus0[a])
    lin_a = w.lin[a]
    mix_a = w.mix[a]
    rot_a = w.rot[a]
    x_a = position[a]
    u_a = velocity[a]
    om_a = angular_velocity[a]
    # the previous joint's pivot inverse, coupling block and right-hand side (registers)
    pivot_prev = wp.mat33d()
    upper_prev = wp.mat33d()
    y_prev = wp.vec3d()
    for k in range(joints):
        a = start + k
        b = a + 1
        # every load of the iteration before its first store: the stores may alias later loads, so the compiler
        # keeps that order, and grouped loads cost one memory latency per joint instead of several
        q_b = orientation[b]
        bp0_b = b_plus0[b]
        bm = wp.quat_rotate(q_b, b_minus0[b])
        lin_b = w.lin[b]
        mix_b = w.mix[b]
        rot_b = w.rot[b]
        x_b = position[b]
        u_b = velocity[b]
        om_b = angular_velocity[b]
        sp = skew(bp)
        sm = skew(bm)
        gap = x_a + bp - x_b - bm
        r = -gap
        if rhs_kind == 0:
            r = -((u_a + wp.cross(om_a, bp)) - (u_b + wp.cross(om_b, bm))) - beta * gap / dt
        diag = ball_block(lin_a, mix_a, rot_a, sp, sp) + ball_block(lin_b, mix_b, rot_b, sm, sm)
        if k > 0:
            x = pivot_prev * upper_prev  # D'_{k-1}^-1 U_{k-1}
            diag = diag - wp.transpose(upper_prev) * x
            r = r - wp.transpose(x) * y_prev
        pivot = spd_inverse3(diag)
        j = joint0 + k
        scratch.rod_plus[j] = bp
        scratch.rod_minus[j] = bm
        scratch.ball_pivot[j] = pivot
        scratch.ball_rhs[j] = r
        bp_next = wp.vec3d()
        upper = wp.mat33d()
        if k + 1 < joints:
            # coupling to joint k+1 through sphere b: J_b,k W_b J_a,k+1^T with J_b = -[1, -[b-]x]
            bp_next = wp.quat_rotate(q_b, bp0_b)
            upper = -ball_block(lin_b, mix_b, rot_b, sm, skew(bp_next))
            scratch.ball_upper[j] = upper
        pivot_prev = pivot
        upper_prev = upper
        y_prev = r
        bp = bp_next
        lin_a = lin_b
        mix_a = mix_b
        rot_a = rot_b
        x_a = x_b
        u_a = u_b
        om_a = om_b
    # back substitution; sphere k+1 is final once lambda_k and lambda_{k+1} are known:
    # J^T lambda there = [1; [b+]x] lambda_{k+1} - [1; [b-]x] lambda_k
    lam_next = wp.vec3d()
    bp_next = wp.vec3d()
    for kk in range(joints):
        k = joints - 1 - kk
        j = joint0 + k
        # loads first; finish_sphere loads before it stores and the joint force is stored last (see above)
        rhs = scratch.ball_rhs[j]
        pivot = scratch.ball_pivot[j]
        bm = scratch.rod_minus[j]
        bp = scratch.rod_plus[j]
        if k + 1 < joints:
            rhs = rhs - scratch.ball_upper[j] * lam_next
        lam = pivot * rhs
        p_lin = -lam
        p_ang = -wp.cross(bm, lam)
        if k + 1 < joints:
            p_lin = lam_next - lam
            p_ang = wp.cross(bp_next, lam_next) - wp.cross(bm, lam)
        finish_sphere(start + k + 1, p_lin, p_ang, rhs_kind, dt, w, position, velocity, angular_velocity, orientation)
        if rhs_kind == 0:
            joint_force[j] = joint_force[j] + to6(lam, wp.vec3d()) * force_scale
        lam_next = lam
        bp_next = bp
    finish_sphere(start, lam_next, wp.cross(bp_next, lam_next), rhs_kind, dt, w, position, velocity,
                  angular_velocity, orientation)


@wp.func
def solve_weld_chain(
    start: int,
    joints: int,
    joint0: int,
    rhs_kind: int,
    dt: wp.float64,
    beta: wp.float64,
    force_scale: wp.float64,
    b_plus0: wp.array(dtype=wp.vec3d),
    b_minus0: wp.array(dtype=wp.vec3d),
    rel0: wp.array(dtype=wp.quatd),
    w: InverseMass,
    scratch: JointScratch,
    position: wp.array(dtype=wp.vec3d),
    velocity: wp.array(dtype=wp.vec3d),
    angular_velocity: wp.array(dtype=wp.vec3d),
    orientation: wp.array(dtype=wp.quatd),
    joint_force: wp.array(dtype=vec6d),
):
    """Welded chain (joints >= 1): as solve_ball_chain with 6x6 blocks, rows 3-5 the weld Omega_k = Omega_{k+1}
    with the orientation error as drift. Each pivot is inverted once (spd_inverse6)."""
    a = start
    bp = wp.quat_rotate(orientation[a], b_plus0[a])
    lin_a = w.lin[a]
    mix_a = w.mix[a]
    rot_a = w.rot[a]
    x_a = position[a]
    u_a = velocity[a]
    om_a = angular_velocity[a]
    q_a = orientation[a]
    pivot_prev = mat66d()
    upper_prev = mat66d()
    y_prev = vec6d()
    for k in range(joints):
        a = start + k
        b = a + 1
        q_b = orientation[b]  # loads first, as in solve_ball_chain
        bp0_b = b_plus0[b]
        bm = wp.quat_rotate(q_b, b_minus0[b])
        lin_b = w.lin[b]
        mix_b = w.mix[b]
        rot_b = w.rot[b]
        x_b = position[b]
        u_b = velocity[b]
        om_b = angular_velocity[b]
        sp = skew(bp)
        sm = skew(bm)
        drift = to6(x_a + bp - x_b - bm, -orientation_error(q_a, q_b, rel0[a]))
        r = -drift
        if rhs_kind == 0:
            r = -to6((u_a + wp.cross(om_a, bp)) - (u_b + wp.cross(om_b, bm)), om_a - om_b) - beta * drift / dt
        diag = weld_block(lin_a, mix_a, rot_a, sp, sp) + weld_block(lin_b, mix_b, rot_b, sm, sm)
        if k > 0:
            x = pivot_prev * upper_prev  # D'_{k-1}^-1 U_{k-1}
            diag = diag - wp.transpose(upper_prev) * x
            r = r - wp.transpose(x) * y_prev
        pivot = spd_inverse6(diag)
        j = joint0 + k
        scratch.rod_plus[j] = bp
        scratch.rod_minus[j] = bm
        scratch.weld_pivot[j] = pivot
        scratch.weld_rhs[j] = r
        bp_next = wp.vec3d()
        upper = mat66d()
        if k + 1 < joints:
            bp_next = wp.quat_rotate(q_b, bp0_b)
            upper = -weld_block(lin_b, mix_b, rot_b, sm, skew(bp_next))
            scratch.weld_upper[j] = upper
        pivot_prev = pivot
        upper_prev = upper
        y_prev = r
        bp = bp_next
        lin_a = lin_b
        mix_a = mix_b
        rot_a = rot_b
        x_a = x_b
        u_a = u_b
        om_a = om_b
        q_a = q_b
    # back substitution; J^T lambda on sphere k+1 = [[1, 0], [[b+]x, 1]] lambda_{k+1} - [[1, 0], [[b-]x, 1]] lambda_k
    lam_next = vec6d()
    bp_next = wp.vec3d()
    for kk in range(joints):
        k = joints - 1 - kk
        j = joint0 + k
        rhs = scratch.weld_rhs[j]  # loads first, as in solve_ball_chain
        pivot = scratch.weld_pivot[j]
        bm = scratch.rod_minus[j]
        bp = scratch.rod_plus[j]
        if k + 1 < joints:
            rhs = rhs - scratch.weld_upper[j] * lam_next
        lam = pivot * rhs
        f = head(lam)
        p_lin = -f
        p_ang = -(wp.cross(bm, f) + tail(lam))
        if k + 1 < joints:
            f_next = head(lam_next)
            p_lin = f_next - f
            p_ang = (wp.cross(bp_next, f_next) + tail(lam_next)) - (wp.cross(bm, f) + tail(lam))
        finish_sphere(start + k + 1, p_lin, p_ang, rhs_kind, dt, w, position, velocity, angular_velocity, orientation)
        if rhs_kind == 0:
            joint_force[j] = joint_force[j] + lam * force_scale
        lam_next = lam
        bp_next = bp
    f0 = head(lam_next)
    finish_sphere(start, f0, wp.cross(bp_next, f0) + tail(lam_next), rhs_kind, dt, w, position, velocity,
                  angular_velocity, orientation)


# --- the kernel -------------------------------------------------------------------------------------------------


@wp.func
def joint_bending_torque(scale: wp.float64, a: int, orientation: wp.array(dtype=wp.quatd),
                         b_plus0: wp.array(dtype=wp.vec3d), b_minus0: wp.array(dtype=wp.vec3d)):
    """The bending torque gamma e1 x e2 of the joint between spheres a and a + 1 on sphere a (its opposite acts on
    a + 1), e1, e2 their unit rods to the joint (the paper's Eq. 1), as scale j1 x j2 with scale = gamma / j^2: one
    float64 division per fibre, not six per joint."""
    return scale * wp.cross(wp.quat_rotate(orientation[a], b_plus0[a]), -wp.quat_rotate(orientation[a + 1],
                                                                                        b_minus0[a + 1]))


@wp.func
def project_now(projection: int, substep: int, substeps: int):
    """1 if sub-step `substep` (0-based) of a lattice step of `substeps` ends with the position projection, else 0:
    projection 1 after every sub-step, 2 after the last only, 0 never (warpfibre.fibres.projects_after)."""
    return wp.where(projection == 1 or (projection == 2 and substep == substeps - 1), 1, 0)


@functools.cache
def advance_fibres_kernel(contacts: bool, ball: bool = True, weld: bool = True):
    """The fibre sub-step kernel.

    contacts: add a per-sphere contact force to the loads (kernels.contact). ball / weld: compile the solver of
    ball-joint fibres (flexible, bending; also joint-less single spheres) / of welded (stiff) fibres; a fibre of
    a kind not compiled is left unsolved, so pass both for a mixed set (warpfibre.fibre_device picks).
    """

    @wp.kernel(enable_backward=False, module="unique")
    def advance_fibres(
        start: wp.array(dtype=wp.int32),
        length: wp.array(dtype=wp.int32),
        joint_offset: wp.array(dtype=wp.int32),
        joint_type: wp.array(dtype=wp.int32),
        bending_stiffness: wp.array(dtype=wp.float64),
        rod_length: wp.array(dtype=wp.float64),
        b_plus0: wp.array(dtype=wp.vec3d),
        b_minus0: wp.array(dtype=wp.vec3d),
        rel0: wp.array(dtype=wp.quatd),
        load_force: wp.array(dtype=wp.vec3d),
        load_torque: wp.array(dtype=wp.vec3d),
        contact_force: wp.array(dtype=wp.vec3d),
        mass: wp.array(dtype=wp.float64),
        inertia: wp.array(dtype=wp.mat33d),
        moment: wp.array(dtype=wp.vec3d),
        substeps: int,
        dt: wp.float64,
        beta: wp.float64,
        projection: int,
        average_over: int,
        reset: int,
        schedule: wp.array(dtype=wp.int32),
        sphere_scene: wp.array(dtype=wp.int32),
        sub_index: int,
        position: wp.array(dtype=wp.vec3d),
        velocity: wp.array(dtype=wp.vec3d),
        angular_velocity: wp.array(dtype=wp.vec3d),
        orientation: wp.array(dtype=wp.quatd),
        w: InverseMass,
        scratch: JointScratch,
        joint_force: wp.array(dtype=vec6d),
    ):
        """Advance the spheres of each fibre by dt in `substeps` symplectic-Euler sub-steps with the joints enforced.

        Same algorithm and arguments as warpfibre.fibres.advance_chains (loads held over the step, effective masses,
        Baumgarte beta, projection: 0 none, 1 every sub-step, 2 after the lattice step's last one (project_now)).
        joint_force (J,) receives lambda / (dt_s average_over) for each
        sub-step, after being zeroed when reset = 1: one launch of all sub-steps (average_over = substeps) or one
        launch per sub-step (substeps = 1, average_over = the sub-steps of the lattice step, reset on the first;
        not with projection 2, whose last sub-step such a launch cannot tell)
        both give the average over the lattice step. contact_force (S,): added to load_force in the contacts
        variant, not read otherwise. w (S,) and scratch (J,): solver scratch. Within a sub-step velocity and
        angular_velocity first hold the unconstrained prediction. Launch dim: F.

        The contacts variant runs one sub-step per launch, sub-step sub_index of the lattice step dt cut into
        schedule[b] sub-steps, b = sphere_scene[start[f]] the fibre's scene in a batch (kernels.contact.plan_substeps;
        substeps and average_over are then not read, and nothing happens when sub_index >= schedule[b]). schedule
        and sphere_scene are not read otherwise.
        """
        f = wp.tid()
        # (the casts take fresh variables: Warp 1.19 mistypes a cast of a variable reassigned in a branch)
        steps = substeps
        dts = dt / wp.float64(substeps)
        force_scale = wp.float64(1.0) / (dts * wp.float64(average_over))
        first_sub = int(0)  # the launch's first sub-step and the lattice step's count (the projection's last one)
        step_subs = substeps
        if wp.static(contacts):
            planned = schedule[sphere_scene[start[f]]]
            if sub_index >= planned:
                return
            steps = 1
            dts = dt / wp.float64(planned)
            force_scale = wp.float64(1.0) / (dts * wp.float64(planned))
            first_sub = sub_index
            step_subs = planned
        s0 = start[f]
        n = length[f]
        joints = n - 1
        j0 = joint_offset[f]
        welded = joint_type[f] == STIFF
        bending = joint_type[f] == BENDING
        for m in range(n):
            lin, mix, rot = inverse_mass_blocks(mass[s0 + m], inertia[s0 + m], moment[s0 + m])
            w.lin[s0 + m] = lin
            w.mix[s0 + m] = mix
            w.rot[s0 + m] = rot
        if reset == 1:
            for k in range(joints):
                joint_force[j0 + k] = vec6d()
        rod = rod_length[f]
        bending_scale = bending_stiffness[f] / (rod * rod)
        for sub in range(steps):
            # bending torques (joint k: gamma e1 x e2 on sphere k, its opposite on k+1) and the prediction
            bend_prev = wp.vec3d()
            for m in range(n):
                a = s0 + m
                bend = wp.vec3d()
                bend_next = wp.vec3d()
                if bending and m + 1 < n:
                    bend_next = joint_bending_torque(bending_scale, a, orientation, b_plus0, b_minus0)
                    bend = bend_next
                if bending and m > 0:
                    bend = bend - bend_prev
                bend_prev = bend_next
                force = load_force[a]
                if wp.static(contacts):
                    force += contact_force[a]
                du, dom = apply_inverse_mass(w, a, force, load_torque[a] + bend)
                velocity[a] = velocity[a] + dts * du
                angular_velocity[a] = angular_velocity[a] + dts * dom
            if joints == 0:
                for m in range(n):
                    finish_sphere(s0 + m, wp.vec3d(), wp.vec3d(), 0, dts, w, position, velocity, angular_velocity,
                                  orientation)
                continue
            for rhs_kind in range(1 + project_now(projection, first_sub + sub, step_subs)):
                if wp.static(weld):
                    if welded:
                        solve_weld_chain(s0, joints, j0, rhs_kind, dts, beta, force_scale, b_plus0, b_minus0, rel0, w,
                                         scratch, position, velocity, angular_velocity, orientation, joint_force)
                if wp.static(ball):
                    if not welded:
                        solve_ball_chain(s0, joints, j0, rhs_kind, dts, beta, force_scale, b_plus0, b_minus0, w,
                                         scratch, position, velocity, angular_velocity, orientation, joint_force)

    return advance_fibres
