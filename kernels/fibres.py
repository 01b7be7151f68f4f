"""Fibre sub-steps on the device: one thread per fibre runs the same algorithm as warpfibre.fibres.advance_chains
(bending torques, prediction, block-Thomas joint solve with 6x6 blocks, impulses, integration, projection),
so that the whole particle update stays inside a captured CUDA graph (no host round trip per step). The
kernel comes in two variants (advance_fibres_kernel): without contacts, and with a per-sphere contact force
added to the loads (launched once per sub-step, kernels.contact computing the force in between).

Per-joint scratch (J = all joints of all fibres): the Jacobian blocks ja, jb, the Thomas diagonal and
right-hand side, the coupling block; per sphere a 6-vector of velocities. Float64 throughout.
"""

import functools

import warp as wp

from .rigid import rotate_quaternion, skew

mat66d = wp.types.matrix(shape=(6, 6), dtype=wp.float64)
vec6d = wp.types.vector(length=6, dtype=wp.float64)

BENDING = 1
STIFF = 2


@wp.func
def cholesky_solve(a: mat66d, b: vec6d):
    """Solve a x = b for symmetric positive definite a (Cholesky, no pivoting)."""
    lower = mat66d()
    for i in range(6):
        for j in range(i + 1):
            total = a[i, j]
            for k in range(j):
                total -= lower[i, k] * lower[j, k]
            if i == j:
                lower[i, i] = wp.sqrt(total)
            else:
                lower[i, j] = total / lower[j, j]
    y = vec6d()
    for i in range(6):
        total = b[i]
        for k in range(i):
            total -= lower[i, k] * y[k]
        y[i] = total / lower[i, i]
    x = vec6d()
    for ii in range(6):
        i = 5 - ii
        total = y[i]
        for k in range(i + 1, 6):
            total -= lower[k, i] * x[k]
        x[i] = total / lower[i, i]
    return x


@wp.func
def solve_columns(a: mat66d, b: mat66d):
    """a^-1 b, column by column."""
    out = mat66d()
    for c in range(6):
        col = vec6d()
        for r in range(6):
            col[r] = b[r, c]
        x = cholesky_solve(a, col)
        for r in range(6):
            out[r, c] = x[r]
    return out


@wp.func
def inverse_mass(mass: wp.float64, inertia: wp.mat33d, moment: wp.vec3d):
    """Inverse of the generalised mass [[M 1, -[s]x], [[s]x, I]] (s: the markers' first moment, kernels.rigid)."""
    full = mat66d()
    sk = skew(moment)
    for i in range(3):
        full[i, i] = mass
        for j in range(3):
            full[3 + i, 3 + j] = inertia[i, j]
            full[i, 3 + j] = -sk[i, j]
            full[3 + i, j] = sk[i, j]
    identity = mat66d()
    for i in range(6):
        identity[i, i] = wp.float64(1.0)
    return solve_columns(full, identity)


@wp.func
def joint_blocks(bp: wp.vec3d, bm: wp.vec3d, weld: int):
    """Jacobian blocks of a joint on its two spheres: rows 0-2 ball (U + Omega x b), rows 3-5 weld (Omega)."""
    ja = mat66d()
    jb = mat66d()
    sa = skew(bp)
    sb = skew(bm)
    for i in range(3):
        ja[i, i] = wp.float64(1.0)
        jb[i, i] = wp.float64(-1.0)
        for j in range(3):
            ja[i, 3 + j] = -sa[i, j]
            jb[i, 3 + j] = sb[i, j]
        if weld == 1:
            ja[3 + i, 3 + i] = wp.float64(1.0)
            jb[3 + i, 3 + i] = wp.float64(-1.0)
    return ja, jb


@wp.func
def switch_off_rotation(m: mat66d, rows: int, cols: int, diagonal: int):
    """Zero the weld rows (rows = 1) and/or columns (cols = 1); put 1 on their diagonal when diagonal = 1."""
    out = m
    for i in range(3, 6):
        for j in range(6):
            if rows == 1:
                out[i, j] = wp.float64(0.0)
            if cols == 1:
                out[j, i] = wp.float64(0.0)
        if diagonal == 1:
            out[i, i] = wp.float64(1.0)
    return out


@wp.func
def to6(a: wp.vec3d, b: wp.vec3d):
    return vec6d(a[0], a[1], a[2], b[0], b[1], b[2])


@wp.func
def orientation_error(qa: wp.quatd, qb: wp.quatd, rel0: wp.quatd):
    """2 sign(w) vec(q_b (x) conj(q_a (x) rel0)): the weld's orientation drift."""
    e = qb * wp.quat_inverse(qa * rel0)
    sign = wp.float64(1.0)
    if e[3] < wp.float64(0.0):
        sign = wp.float64(-1.0)
    return wp.vec3d(wp.float64(2.0) * sign * e[0], wp.float64(2.0) * sign * e[1], wp.float64(2.0) * sign * e[2])


@wp.func
def solve_fibre(
    f: int,
    start: int,
    joints: int,
    joint0: int,
    weld: int,
    rhs_kind: int,
    dt: wp.float64,
    beta: wp.float64,
    position: wp.array(dtype=wp.vec3d),
    orientation: wp.array(dtype=wp.quatd),
    b_plus0: wp.array(dtype=wp.vec3d),
    b_minus0: wp.array(dtype=wp.vec3d),
    rel0: wp.array(dtype=wp.quatd),
    w: wp.array(dtype=mat66d),
    v: wp.array(dtype=vec6d),
    ja_s: wp.array(dtype=mat66d),
    jb_s: wp.array(dtype=mat66d),
    d_s: wp.array(dtype=mat66d),
    up_s: wp.array(dtype=mat66d),
    y_s: wp.array(dtype=vec6d),
    lam_s: wp.array(dtype=vec6d),
):
    """Joint impulses of one fibre: (J W J^T) lambda = rhs, with rhs = -J v - beta g / dt (rhs_kind 0, velocity
    level) or -error (rhs_kind 1, position projection). Writes lam_s for the fibre's joints."""
    for k in range(joints):
        a = start + k
        bp = wp.quat_rotate(orientation[a], b_plus0[a])
        bm = wp.quat_rotate(orientation[a + 1], b_minus0[a + 1])
        ja, jb = joint_blocks(bp, bm, weld)
        ja_s[joint0 + k] = ja
        jb_s[joint0 + k] = jb
        gap = position[a] + bp - position[a + 1] - bm
        err = wp.vec3d(wp.float64(0.0))
        if weld == 1:
            err = -orientation_error(orientation[a], orientation[a + 1], rel0[a])
        drift = to6(gap, err)
        r = vec6d()
        if rhs_kind == 0:
            r = -(ja * v[a] + jb * v[a + 1]) - beta * drift / dt
        else:
            r = -drift
        diag = ja * w[a] * wp.transpose(ja) + jb * w[a + 1] * wp.transpose(jb)
        if weld == 0:
            diag = switch_off_rotation(diag, 1, 1, 1)
            for i in range(3, 6):
                r[i] = wp.float64(0.0)
        d_s[joint0 + k] = diag
        y_s[joint0 + k] = r
        if k + 1 < joints:
            bp1 = wp.quat_rotate(orientation[a + 1], b_plus0[a + 1])
            bm1 = wp.quat_rotate(orientation[a + 2], b_minus0[a + 2])
            ja1, jb1 = joint_blocks(bp1, bm1, weld)
            up = jb * w[a + 1] * wp.transpose(ja1)
            if weld == 0:
                up = switch_off_rotation(up, 1, 1, 0)
            up_s[joint0 + k] = up
    # block Thomas: forward elimination, back substitution
    for k in range(1, joints):
        up = up_s[joint0 + k - 1]
        x = solve_columns(d_s[joint0 + k - 1], up)
        d_s[joint0 + k] = d_s[joint0 + k] - wp.transpose(up) * x
        y_s[joint0 + k] = y_s[joint0 + k] - wp.transpose(up) * cholesky_solve(d_s[joint0 + k - 1], y_s[joint0 + k - 1])
    for kk in range(joints):
        k = joints - 1 - kk
        rhs = y_s[joint0 + k]
        if k + 1 < joints:
            rhs = rhs - up_s[joint0 + k] * lam_s[joint0 + k + 1]
        lam = cholesky_solve(d_s[joint0 + k], rhs)
        if weld == 0:
            for i in range(3, 6):
                lam[i] = wp.float64(0.0)
        lam_s[joint0 + k] = lam


@wp.func
def apply_impulses(
    start: int,
    joints: int,
    joint0: int,
    w: wp.array(dtype=mat66d),
    ja_s: wp.array(dtype=mat66d),
    jb_s: wp.array(dtype=mat66d),
    lam_s: wp.array(dtype=vec6d),
    v: wp.array(dtype=vec6d),
):
    """v += W J^T lambda for the fibre's spheres."""
    for k in range(joints):
        a = start + k
        lam = lam_s[joint0 + k]
        v[a] = v[a] + w[a] * (wp.transpose(ja_s[joint0 + k]) * lam)
        v[a + 1] = v[a + 1] + w[a + 1] * (wp.transpose(jb_s[joint0 + k]) * lam)


@functools.cache
def advance_fibres_kernel(contacts: bool):
    """The fibre sub-step kernel; with contacts it adds a per-sphere contact force to the loads (kernels.contact)."""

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
        position: wp.array(dtype=wp.vec3d),
        velocity: wp.array(dtype=wp.vec3d),
        angular_velocity: wp.array(dtype=wp.vec3d),
        orientation: wp.array(dtype=wp.quatd),
        w: wp.array(dtype=mat66d),
        v: wp.array(dtype=vec6d),
        ja_s: wp.array(dtype=mat66d),
        jb_s: wp.array(dtype=mat66d),
        d_s: wp.array(dtype=mat66d),
        up_s: wp.array(dtype=mat66d),
        y_s: wp.array(dtype=vec6d),
        lam_s: wp.array(dtype=vec6d),
        joint_force: wp.array(dtype=vec6d),
    ):
        """Advance the spheres of each fibre by dt in `substeps` symplectic-Euler sub-steps with the joints enforced.

        Same algorithm and arguments as warpfibre.fibres.advance_chains (loads held over the step, effective masses,
        Baumgarte beta, optional projection). joint_force (J,) receives lambda / (dt_s average_over) for each
        sub-step, after being zeroed when reset = 1: one launch of all sub-steps (average_over = substeps) or one
        launch per sub-step (substeps = 1, average_over = the sub-steps of the lattice step, reset on the first)
        both give the average over the lattice step. contact_force (S,): added to load_force in the contacts
        variant, not read otherwise. Launch dim: F.
        """
        f = wp.tid()
        s0 = start[f]
        n = length[f]
        joints = n - 1
        j0 = joint_offset[f]
        weld = int(0)
        if joint_type[f] == STIFF:
            weld = 1
        dts = dt / wp.float64(substeps)
        for m in range(n):
            w[s0 + m] = inverse_mass(mass[s0 + m], inertia[s0 + m], moment[s0 + m])
        if reset == 1:
            for k in range(joints):
                joint_force[j0 + k] = vec6d()
        for _sub in range(substeps):
            # bending torques and the unconstrained prediction
            for m in range(n):
                a = s0 + m
                torque = load_torque[a]
                if joint_type[f] == BENDING:
                    j = rod_length[f]
                    if m + 1 < n:
                        e1 = wp.quat_rotate(orientation[a], b_plus0[a]) / j
                        e2 = -wp.quat_rotate(orientation[a + 1], b_minus0[a + 1]) / j
                        torque += bending_stiffness[f] * wp.cross(e1, e2)
                    if m > 0:
                        e1 = wp.quat_rotate(orientation[a - 1], b_plus0[a - 1]) / j
                        e2 = -wp.quat_rotate(orientation[a], b_minus0[a]) / j
                        torque -= bending_stiffness[f] * wp.cross(e1, e2)
                force = load_force[a]
                if wp.static(contacts):
                    force += contact_force[a]
                v[a] = to6(velocity[a], angular_velocity[a]) + dts * (w[a] * to6(force, torque))
            if joints > 0:
                solve_fibre(
                    f,
                    s0,
                    joints,
                    j0,
                    weld,
                    0,
                    dts,
                    beta,
                    position,
                    orientation,
                    b_plus0,
                    b_minus0,
                    rel0,
                    w,
                    v,
                    ja_s,
                    jb_s,
                    d_s,
                    up_s,
                    y_s,
                    lam_s,
                )
                apply_impulses(s0, joints, j0, w, ja_s, jb_s, lam_s, v)
                for k in range(joints):
                    joint_force[j0 + k] = joint_force[j0 + k] + lam_s[j0 + k] / (dts * wp.float64(average_over))
            for m in range(n):
                a = s0 + m
                u = wp.vec3d(v[a][0], v[a][1], v[a][2])
                om = wp.vec3d(v[a][3], v[a][4], v[a][5])
                velocity[a] = u
                angular_velocity[a] = om
                position[a] = position[a] + dts * u
                orientation[a] = rotate_quaternion(orientation[a], om, dts)
            if projection == 1 and joints > 0:
                solve_fibre(
                    f,
                    s0,
                    joints,
                    j0,
                    weld,
                    1,
                    dts,
                    beta,
                    position,
                    orientation,
                    b_plus0,
                    b_minus0,
                    rel0,
                    w,
                    v,
                    ja_s,
                    jb_s,
                    d_s,
                    up_s,
                    y_s,
                    lam_s,
                )
                for m in range(n):
                    v[s0 + m] = vec6d()
                apply_impulses(s0, joints, j0, w, ja_s, jb_s, lam_s, v)
                for m in range(n):
                    a = s0 + m
                    position[a] = position[a] + wp.vec3d(v[a][0], v[a][1], v[a][2])
                    spin = wp.vec3d(v[a][3], v[a][4], v[a][5])
                    orientation[a] = rotate_quaternion(orientation[a], spin, wp.float64(1.0))

    return advance_fibres
