"""All particle sub-steps of a lattice step in one launch of one thread block: contacts, bending, the joint
solve and the integration of every sphere (the same algorithm as kernels.fibres and kernels.contact, reordered).

Why one block. A fibre sub-step is a short chain of dependent float64 work; run as one thread per fibre
(kernels.fibres) it costs ~30 us of one thread's latency on an H100/H200, and with contacts the sub-steps
were two launches each (the contact forces need every sphere's sub-step start, the joint solve every contact
force). Here the block's threads share the work of each phase and meet at a barrier (block_sync) between
phases, so a lattice step is one launch and each phase costs the latency of its longest item:

    first (fluid scenes): the loads and masses from the IB sums (sphere; kernels.rigid.sphere_load_and_mass)
    once:          inverse generalised masses (sphere); joint forces zeroed
    per sub-step:  contacts: repulsion and lubrication-partner count (sphere) | lubrication (sphere)
                   prediction: loads, contact force, bending torques (sphere)
                   per solve (velocity level, then the projection if on): the blocks of each joint (joint) |
                     the block Thomas elimination (fibre) | the impulses and the move (sphere), joint forces (joint)
    last (fluid scenes): the velocity changes for the IB correction (sphere; kernels.rigid.sphere_velocity_record)

Ball joints (flexible, bending) have 3x3 blocks, welds (stiff) 6x6 blocks with the orientation rows, as in
kernels.fibres. The heavy products of a joint's blocks (three ball_block or weld_block calls) run in parallel
over the joints; only the Schur updates and pivot inversions stay serial per fibre, software-pipelined. A block
holds at most a few hundred threads; they stride over the items, so any count works (large sets serialise on
one multiprocessor: the price of a single launch, measured to win up to 100 fibres, docs/PERFORMANCE.md). On the CPU
the block is one thread that runs every phase over all items in order and the barriers are no-ops, unless Warp's CPU
blocks are on (kernels.blocks): then its threads are fibers and the barriers theirs.

Global memory written by a block's threads is visible to all of them after __syncthreads, so the phases pass
their results through the solver scratch (kernels.fibres.JointScratch) and the state arrays. Float64 throughout.
"""

import functools
from typing import Any

import warp as wp

from .contact import ContactSet, contact_repulsion, contact_total, pair_engaged
from .fibres import (
    BENDING,
    STIFF,
    InverseMass,
    JointScratch,
    apply_inverse_mass,
    ball_block,
    finish_sphere,
    head,
    inverse_mass_blocks,
    joint_bending_torque,
    mat66d,
    orientation_error,
    spd_inverse3,
    spd_inverse6,
    tail,
    to6,
    vec6d,
    weld_block,
)
from .rigid import SphereCoupling, skew, sphere_load_and_mass, sphere_velocity_record

_BARRIER = """
#if defined(__CUDA_ARCH__)
    __syncthreads();
#else
    WP_TILE_SYNC();
#endif
"""


@wp.func_native(_BARRIER)
def block_sync():
    """Barrier of the block's threads; their global stores before it are visible to all of them after it. On the CPU
    a no-op where a block is one thread, and with Warp's CPU blocks (kernels.blocks) the fibers' barrier that its
    tile operations use."""
    ...


@wp.struct
class FibreTopology:
    """The fibre structure as the block kernel reads it (warpfibre.fibre_device builds it).

    Per fibre (F,): start (first sphere), length (spheres), joint_offset (first joint), joint_type (0 flexible,
    BENDING, STIFF), bending_stiffness gamma, rod_length j. Per sphere (S,): b_plus0, b_minus0 (body-frame rods to
    the next and previous joint), rel0 (the weld's rest relative orientation), sphere_fibre (its fibre, -1: none).
    Per joint (J,): joint_fibre. joints: J (the arrays have length >= 1).
    """

    start: wp.array(dtype=wp.int32)
    length: wp.array(dtype=wp.int32)
    joint_offset: wp.array(dtype=wp.int32)
    joint_type: wp.array(dtype=wp.int32)
    bending_stiffness: wp.array(dtype=wp.float64)
    rod_length: wp.array(dtype=wp.float64)
    b_plus0: wp.array(dtype=wp.vec3d)
    b_minus0: wp.array(dtype=wp.vec3d)
    rel0: wp.array(dtype=wp.quatd)
    sphere_fibre: wp.array(dtype=wp.int32)
    joint_fibre: wp.array(dtype=wp.int32)
    joints: int


@wp.func
def scene_live(c: ContactSet, s: int, sub: int, dt: wp.float64):
    """Sub-steps of a batch whose scenes run their own counts (particle_block_kernel's per_scene): the count n of
    sphere s's scene (c.schedule[c.scene[s]]), 1 if its sub-step `sub` runs (sub below n) else 0, and the scene's
    sub-step dt / n."""
    steps = c.schedule[c.scene[s]]
    return steps, wp.where(sub < steps, 1, 0), dt / wp.float64(steps)


@wp.func
def bending_torque(topo: FibreTopology, f: int, k: int, orientation: wp.array(dtype=wp.quatd)):
    """The bending torque of joint k of fibre f on its first sphere (kernels.fibres.joint_bending_torque)."""
    rod = topo.rod_length[f]
    return joint_bending_torque(topo.bending_stiffness[f] / (rod * rod), topo.start[f] + k, orientation, topo.b_plus0,
                                topo.b_minus0)


@wp.func
def joint_frame(j: int, topo: FibreTopology, orientation: wp.array(dtype=wp.quatd)):
    """Joint j: its fibre f, its index k there, its spheres a and b = a + 1, their orientations q_a, q_b and the
    world rods b+ of a and b- of b (lattice lengths)."""
    f = topo.joint_fibre[j]
    k = j - topo.joint_offset[f]
    a = topo.start[f] + k
    b = a + 1
    q_a = orientation[a]
    q_b = orientation[b]
    return f, k, a, b, q_a, q_b, wp.quat_rotate(q_a, topo.b_plus0[a]), wp.quat_rotate(q_b, topo.b_minus0[b])


@wp.func
def joint_velocity(a: int, b: int, bp: wp.vec3d, bm: wp.vec3d, velocity: wp.array(dtype=wp.vec3d),
                   angular_velocity: wp.array(dtype=wp.vec3d)):
    """The rate of the joint gap: (U_a + Omega_a x b+) - (U_b + Omega_b x b-)."""
    return (velocity[a] + wp.cross(angular_velocity[a], bp)) - (velocity[b] + wp.cross(angular_velocity[b], bm))


@wp.func
def assemble_ball_joint(
    j: int,
    rhs_kind: int,
    dt: wp.float64,
    beta: wp.float64,
    topo: FibreTopology,
    w: InverseMass,
    scratch: JointScratch,
    position: wp.array(dtype=wp.vec3d),
    velocity: wp.array(dtype=wp.vec3d),
    angular_velocity: wp.array(dtype=wp.vec3d),
    orientation: wp.array(dtype=wp.quatd),
):
    """Joint j's row of the ball-chain system (the forward loop of kernels.fibres.solve_ball_chain before its
    elimination): rods b+ and b-, the diagonal block J W J^T into ball_pivot, the coupling block to the next joint
    into ball_upper (zero at the fibre's last joint), the right-hand side into ball_rhs."""
    f, k, a, b, q_a, q_b, bp, bm = joint_frame(j, topo, orientation)
    sp = skew(bp)
    sm = skew(bm)
    gap = position[a] + bp - position[b] - bm
    r = -gap
    if rhs_kind == 0:
        r = -joint_velocity(a, b, bp, bm, velocity, angular_velocity) - beta * gap / dt
    lin_b = w.lin[b]
    mix_b = w.mix[b]
    rot_b = w.rot[b]
    diag = ball_block(w.lin[a], w.mix[a], w.rot[a], sp, sp) + ball_block(lin_b, mix_b, rot_b, sm, sm)
    upper = wp.mat33d()
    if k + 2 < topo.length[f]:
        # coupling to joint k+1 through sphere b: J_b,k W_b J_b,k+1^T with J_b = -[1, -[b-]x]
        upper = -ball_block(lin_b, mix_b, rot_b, sm, skew(wp.quat_rotate(q_b, topo.b_plus0[b])))
    scratch.rod_plus[j] = bp
    scratch.rod_minus[j] = bm
    scratch.ball_pivot[j] = diag
    scratch.ball_upper[j] = upper
    scratch.ball_rhs[j] = r


@wp.func
def spd_inverse(a: wp.mat33d):
    """The pivot inverse of a ball joint's 3x3 block."""
    return spd_inverse3(a)


@wp.func
def spd_inverse(a: mat66d):  # noqa: F811 (a Warp overload by argument type)
    """The pivot inverse of a weld's 6x6 block."""
    return spd_inverse6(a)


@wp.func
def eliminate_chain(j0: int, joints: int, pivot: wp.array(dtype=Any), upper: wp.array(dtype=Any),
                    rhs: wp.array(dtype=Any)):
    """Block Thomas on one fibre's assembled rows (assemble_ball_joint into the ball_* scratch, 3x3 blocks, or
    assemble_weld_joint into the weld_* scratch, 6x6): D'_k = D_k - U_{k-1}^T D'_{k-1}^-1 U_{k-1} and y_k likewise
    forward, then lambda_k = D'_k^-1 (y_k - U_k lambda_{k+1}) backward, written over rhs (pivot ends holding the
    pivot inverses).

    Software-pipelined: each iteration loads the next joint's row before it stores its own results. The stores may
    alias later loads as far as the compiler knows, so in the plain order every joint would wait out a memory
    latency; this way the next row is in flight while the current one is computed."""
    diag = pivot[j0]
    r = rhs[j0]
    coupling = upper[j0]
    pivot_prev = diag  # (the previous joint's values; not read at the first joint)
    upper_prev = coupling
    y_prev = r
    for k in range(joints):
        j = j0 + k
        diag_next = diag
        r_next = r
        coupling_next = coupling
        if k + 1 < joints:
            diag_next = pivot[j + 1]
            r_next = rhs[j + 1]
            coupling_next = upper[j + 1]
        if k > 0:
            x = pivot_prev * upper_prev  # D'_{k-1}^-1 U_{k-1}
            diag = diag - wp.transpose(upper_prev) * x
            r = r - wp.transpose(x) * y_prev
        inverse = spd_inverse(diag)
        pivot[j] = inverse
        rhs[j] = r
        pivot_prev = inverse
        upper_prev = coupling
        y_prev = r
        diag = diag_next
        r = r_next
        coupling = coupling_next
    # backward, pipelined the same way; the last joint's pivot and rhs are still in registers
    last = j0 + joints - 1
    lam = pivot_prev * y_prev
    row_rhs = y_prev
    row_upper = upper_prev
    row_pivot = pivot_prev
    if joints > 1:
        row_rhs = rhs[last - 1]
        row_upper = upper[last - 1]
        row_pivot = pivot[last - 1]
    rhs[last] = lam
    for kk in range(1, joints):
        j = last - kk
        next_rhs = row_rhs
        next_upper = row_upper
        next_pivot = row_pivot
        if kk + 1 < joints:
            next_rhs = rhs[j - 1]
            next_upper = upper[j - 1]
            next_pivot = pivot[j - 1]
        lam = row_pivot * (row_rhs - row_upper * lam)
        rhs[j] = lam
        row_rhs = next_rhs
        row_upper = next_upper
        row_pivot = next_pivot


@wp.func
def ball_impulse(s: int, f: int, topo: FibreTopology, scratch: JointScratch):
    """The generalised joint impulse J^T lambda on sphere s of ball fibre f, lambda in ball_rhs: +[1; [b+]x]
    lambda of the joint it starts, -[1; [b-]x] lambda of the joint it ends."""
    m = s - topo.start[f]
    j0 = topo.joint_offset[f]
    p_lin = wp.vec3d()
    p_ang = wp.vec3d()
    if m + 1 < topo.length[f]:
        lam = scratch.ball_rhs[j0 + m]
        p_lin = p_lin + lam
        p_ang = p_ang + wp.cross(scratch.rod_plus[j0 + m], lam)
    if m > 0:
        lam = scratch.ball_rhs[j0 + m - 1]
        p_lin = p_lin - lam
        p_ang = p_ang - wp.cross(scratch.rod_minus[j0 + m - 1], lam)
    return p_lin, p_ang


@wp.func
def assemble_weld_joint(
    j: int,
    rhs_kind: int,
    dt: wp.float64,
    beta: wp.float64,
    topo: FibreTopology,
    w: InverseMass,
    scratch: JointScratch,
    position: wp.array(dtype=wp.vec3d),
    velocity: wp.array(dtype=wp.vec3d),
    angular_velocity: wp.array(dtype=wp.vec3d),
    orientation: wp.array(dtype=wp.quatd),
):
    """Weld j's row (the forward loop of kernels.fibres.solve_weld_chain before its elimination): 6x6 blocks, rows
    3-5 the weld Omega_a = Omega_b with the orientation error as drift; into rod_plus, rod_minus, weld_pivot (the
    diagonal block), weld_upper and weld_rhs."""
    f, k, a, b, q_a, q_b, bp, bm = joint_frame(j, topo, orientation)
    sp = skew(bp)
    sm = skew(bm)
    drift = to6(position[a] + bp - position[b] - bm, -orientation_error(q_a, q_b, topo.rel0[a]))
    r = -drift
    if rhs_kind == 0:
        r = -to6(joint_velocity(a, b, bp, bm, velocity, angular_velocity),
                 angular_velocity[a] - angular_velocity[b]) - beta * drift / dt
    lin_b = w.lin[b]
    mix_b = w.mix[b]
    rot_b = w.rot[b]
    diag = weld_block(w.lin[a], w.mix[a], w.rot[a], sp, sp) + weld_block(lin_b, mix_b, rot_b, sm, sm)
    upper = mat66d()
    if k + 2 < topo.length[f]:
        upper = -weld_block(lin_b, mix_b, rot_b, sm, skew(wp.quat_rotate(q_b, topo.b_plus0[b])))
    scratch.rod_plus[j] = bp
    scratch.rod_minus[j] = bm
    scratch.weld_pivot[j] = diag
    scratch.weld_upper[j] = upper
    scratch.weld_rhs[j] = r


@wp.func
def weld_impulse(s: int, f: int, topo: FibreTopology, scratch: JointScratch):
    """J^T lambda on sphere s of welded fibre f, lambda = (force, torque) in weld_rhs: [[1, 0], [[b+]x, 1]] lambda of
    the joint it starts, minus [[1, 0], [[b-]x, 1]] lambda of the joint it ends."""
    m = s - topo.start[f]
    j0 = topo.joint_offset[f]
    p_lin = wp.vec3d()
    p_ang = wp.vec3d()
    if m + 1 < topo.length[f]:
        lam = scratch.weld_rhs[j0 + m]
        force = head(lam)
        p_lin = p_lin + force
        p_ang = p_ang + (wp.cross(scratch.rod_plus[j0 + m], force) + tail(lam))
    if m > 0:
        lam = scratch.weld_rhs[j0 + m - 1]
        force = head(lam)
        p_lin = p_lin - force
        p_ang = p_ang - (wp.cross(scratch.rod_minus[j0 + m - 1], force) + tail(lam))
    return p_lin, p_ang


@functools.cache
def particle_block_kernel(contacts: bool, coupled: bool = False, ball: bool = True, weld: bool = True,
                          per_scene: bool = False):
    """The one-block particle step. contacts: compute and add the contact forces every sub-step. coupled: first the
    loads and masses from the IB sums, at the end the velocity record (kernels.rigid.SphereCoupling). ball / weld:
    compile the ball-joint (flexible, bending; also joint-less spheres) / weld (stiff) solvers; a fibre of a kind
    not compiled is left unsolved, so pass both for a mixed set (warpfibre.fibre_device picks).

    per_scene (contacts with the adaptive sub-steps, a batch of several scenes): each scene plans its own count
    (contact.schedule[b]) and runs it, so a scene of a batch takes the sub-steps it takes alone; the block loops the
    most of them, and every item (sphere, joint, fibre) of a scene past its count sits out (scene_live). Without it
    one count serves every sphere."""

    @wp.kernel(enable_backward=False, module="unique")
    def particle_block(
        topo: FibreTopology,
        contact: ContactSet,
        coupling: SphereCoupling,
        load_force: wp.array(dtype=wp.vec3d),
        load_torque: wp.array(dtype=wp.vec3d),
        mass: wp.array(dtype=wp.float64),
        inertia: wp.array(dtype=wp.mat33d),
        moment: wp.array(dtype=wp.vec3d),
        substeps: int,
        quiet_substeps: int,
        dt: wp.float64,
        beta: wp.float64,
        projection: int,
        position: wp.array(dtype=wp.vec3d),
        velocity: wp.array(dtype=wp.vec3d),
        angular_velocity: wp.array(dtype=wp.vec3d),
        orientation: wp.array(dtype=wp.quatd),
        w: InverseMass,
        scratch: JointScratch,
        joint_force: wp.array(dtype=vec6d),
    ):
        """Advance every sphere by dt in `substeps` symplectic-Euler sub-steps with the joints enforced and (contacts)
        the contact forces: warpfibre.fibres.advance_chains with its contacts callback, as one launch.

        Loads (S,) held over the step; mass, inertia, moment (S,): the effective generalised mass (kernels.rigid);
        beta: Baumgarte; projection: 1 to project the positions back onto the joints after every sub-step, 0 not.
        joint_force (J,): lambda / dt averaged over the sub-steps. quiet_substeps < substeps (contacts only): the
        adaptive sub-steps, `substeps` only if a listed pair is within contact.engage_gap at the start, else
        quiet_substeps. contact: not read without contacts. coupled: load_force, load_torque, mass, inertia and moment
        are coupling's arrays, filled here first (kernels.rigid.sphere_load_and_mass), and the velocity changes are
        recorded at the end (sphere_velocity_record); coupling is not read otherwise. Launch: dim = block_dim = the
        block's threads (one block).
        """
        lane = wp.tid()
        threads = wp.block_dim()
        spheres = position.shape[0]
        fibres = topo.start.shape[0]
        joints = topo.joints
        if wp.static(coupled):
            for s in range(lane, spheres, threads):
                sphere_load_and_mass(s, coupling, velocity, angular_velocity)
            block_sync()
        # (the casts take fresh variables: Warp 1.19 mistypes a cast of a variable reassigned in a branch)
        steps = substeps
        dts = dt / wp.float64(substeps)
        force_scale = wp.float64(1.0) / (dts * wp.float64(substeps))
        if wp.static(contacts and per_scene):
            # every scene its own count (the NumPy reference plans per scene too); the loop runs the most of them
            # (dts and force_scale then serve no item: each takes its scene's)
            for b in range(lane, contact.scenes, threads):
                contact.schedule[b] = wp.min(quiet_substeps, substeps)
            block_sync()
            if quiet_substeps < substeps:
                for s in range(lane, spheres, threads):
                    if pair_engaged(s, contact.partner_start, contact.degree, contact.partner, position,
                                    contact.radius, contact.box, contact.walls, contact.engage_gap) == 1:
                        wp.atomic_max(contact.schedule, contact.scene[s], substeps)
            block_sync()
            most = int(0)
            for b in range(contact.scenes):
                most = wp.max(most, contact.schedule[b])
            steps = most
        elif wp.static(contacts):
            if quiet_substeps < substeps:  # adaptive: the repulsion's count only with a pair near enough
                if lane == 0:
                    contact.schedule[0] = quiet_substeps
                block_sync()
                for s in range(lane, spheres, threads):
                    if pair_engaged(s, contact.partner_start, contact.degree, contact.partner, position,
                                    contact.radius, contact.box, contact.walls, contact.engage_gap) == 1:
                        wp.atomic_max(contact.schedule, 0, substeps)
                block_sync()
                planned = contact.schedule[0]
                steps = planned
                dts = dt / wp.float64(planned)
                force_scale = wp.float64(1.0) / (dts * wp.float64(planned))
            elif lane == 0:
                contact.schedule[0] = substeps
        for s in range(lane, spheres, threads):
            lin, mix, rot = inverse_mass_blocks(mass[s], inertia[s], moment[s])
            w.lin[s] = lin
            w.mix[s] = mix
            w.rot[s] = rot
        for j in range(lane, joints, threads):
            joint_force[j] = vec6d()
        block_sync()
        for sub in range(steps):
            if wp.static(contacts):
                for s in range(lane, spheres, threads):
                    dts_s = dts
                    if wp.static(per_scene):
                        n_s, live, dts_s = scene_live(contact, s, sub, dt)
                        if live == 0:
                            continue
                    contact_repulsion(s, contact, position, velocity, angular_velocity, mass, dts_s)
                block_sync()
                for s in range(lane, spheres, threads):
                    dts_s = dts
                    if wp.static(per_scene):
                        n_s, live, dts_s = scene_live(contact, s, sub, dt)
                        if live == 0:
                            continue
                    contact_total(s, contact, position, velocity, load_force, mass, dts_s)
                block_sync()
            # the prediction: loads, contact force and bending torques (joint k: gamma e1 x e2 on sphere k, its
            # opposite on k+1)
            for s in range(lane, spheres, threads):
                f = topo.sphere_fibre[s]
                if f < 0:
                    continue
                dts_s = dts
                if wp.static(per_scene):
                    n_s, live, dts_s = scene_live(contact, s, sub, dt)
                    if live == 0:
                        continue
                m = s - topo.start[f]
                bend = wp.vec3d()
                if topo.joint_type[f] == BENDING:
                    if m + 1 < topo.length[f]:
                        bend = bending_torque(topo, f, m, orientation)
                    if m > 0:
                        bend = bend - bending_torque(topo, f, m - 1, orientation)
                force = load_force[s]
                torque = load_torque[s] + bend
                if wp.static(contacts):
                    force += contact.force[s]
                    if contact.friction > wp.float64(0.0):
                        torque += contact.torque[s]
                du, dom = apply_inverse_mass(w, s, force, torque)
                velocity[s] = velocity[s] + dts_s * du
                angular_velocity[s] = angular_velocity[s] + dts_s * dom
            block_sync()
            for rhs_kind in range(1 + projection):
                for j in range(lane, joints, threads):
                    dts_j = dts
                    if wp.static(per_scene):
                        n_j, live, dts_j = scene_live(contact, topo.start[topo.joint_fibre[j]], sub, dt)
                        if live == 0:
                            continue
                    if topo.joint_type[topo.joint_fibre[j]] == STIFF:
                        if wp.static(weld):
                            assemble_weld_joint(j, rhs_kind, dts_j, beta, topo, w, scratch, position, velocity,
                                                angular_velocity, orientation)
                    elif wp.static(ball):
                        assemble_ball_joint(j, rhs_kind, dts_j, beta, topo, w, scratch, position, velocity,
                                            angular_velocity, orientation)
                block_sync()
                for f in range(lane, fibres, threads):
                    n = topo.length[f]
                    if n < 2:
                        continue
                    if wp.static(per_scene):
                        n_f, live, dts_f = scene_live(contact, topo.start[f], sub, dt)
                        if live == 0:
                            continue
                    if topo.joint_type[f] == STIFF:
                        if wp.static(weld):
                            eliminate_chain(topo.joint_offset[f], n - 1, scratch.weld_pivot, scratch.weld_upper,
                                            scratch.weld_rhs)
                    elif wp.static(ball):
                        eliminate_chain(topo.joint_offset[f], n - 1, scratch.ball_pivot, scratch.ball_upper,
                                        scratch.ball_rhs)
                block_sync()
                for s in range(lane, spheres, threads):
                    f = topo.sphere_fibre[s]
                    if f < 0:
                        continue
                    dts_s = dts
                    if wp.static(per_scene):
                        n_s, live, dts_s = scene_live(contact, s, sub, dt)
                        if live == 0:
                            continue
                    n = topo.length[f]
                    if n == 1:  # joint-less spheres move at the velocity level only
                        if rhs_kind == 0:
                            finish_sphere(s, wp.vec3d(), wp.vec3d(), 0, dts_s, w, position, velocity,
                                          angular_velocity, orientation)
                        continue
                    p_lin = wp.vec3d()
                    p_ang = wp.vec3d()
                    if topo.joint_type[f] == STIFF:
                        if wp.static(weld):
                            p_lin, p_ang = weld_impulse(s, f, topo, scratch)
                    elif wp.static(ball):
                        p_lin, p_ang = ball_impulse(s, f, topo, scratch)
                    finish_sphere(s, p_lin, p_ang, rhs_kind, dts_s, w, position, velocity, angular_velocity,
                                  orientation)
                if rhs_kind == 0:
                    for j in range(lane, joints, threads):
                        scale_j = force_scale
                        if wp.static(per_scene):
                            n_j, live, dts_j = scene_live(contact, topo.start[topo.joint_fibre[j]], sub, dt)
                            if live == 0:
                                continue
                            scale_j = wp.float64(1.0) / (dts_j * wp.float64(n_j))
                        if topo.joint_type[topo.joint_fibre[j]] == STIFF:
                            if wp.static(weld):
                                joint_force[j] = joint_force[j] + scratch.weld_rhs[j] * scale_j
                        elif wp.static(ball):
                            joint_force[j] = joint_force[j] + to6(scratch.ball_rhs[j], wp.vec3d()) * scale_j
                block_sync()
        if wp.static(coupled):
            for s in range(lane, spheres, threads):
                sphere_velocity_record(s, coupling, velocity, angular_velocity)

    return particle_block
