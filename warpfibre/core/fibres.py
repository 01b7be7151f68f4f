"""Fibres as chains of spheres joined by ball joints: geometry, bending, and the joint constraint solve
(METHOD.md §4; the paper's "Definition of Fibres"). NumPy, float64, vectorised over all fibres at once:
this is the reference and the CPU path of the particle sub-steps.

Notation (per fibre, spheres m = 0..N-1, joints k = 0..N-2 linking spheres k and k+1):
    b_plus[m]  rod from the centre of m to joint m (body frame, fixed), |b| = j
    b_minus[m] rod from the centre of m to joint m-1
    ball joint  g_k = x_k + R_k b_plus_k - x_{k+1} - R_{k+1} b_minus_{k+1} = 0
    weld joint  (stiff) also Omega_k = Omega_{k+1}, with the orientation error of q_k^-1 q_{k+1} against its
                initial value as drift term
The velocity-level constraints J V = rhs give per fibre a block-tridiagonal, symmetric positive definite
system (J W J^T) lambda = -J V~ - beta g / dt for the joint impulses lambda, W the inverse (effective)
mass of each sphere. Blocks are 6x6 for every joint; a ball joint's rotational rows are switched off
(identity, zero right-hand side), so one solver serves all joint types. Solved by block Thomas. (The device
kernel, kernels.fibres, solves ball joints with 3x3 blocks instead: the same system in exact arithmetic.)

Arrays: S spheres in total, fibre f owns spheres start[f] .. start[f] + length[f] - 1; F fibres; K = the
largest joint count; quaternions are (x, y, z, w), body to world.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

JOINT_TYPES = ("flexible", "bending", "stiff")


# --- small vector helpers (batched over leading axes) ------------------------------------------------------------


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for (..., 3) vectors (broadcast), the same arithmetic as np.cross without its axis handling, which
    dominates on the few-sphere arrays of a step (a diagnostics round of five scenes: 5.6 of 7.2 ms)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(q) v for quaternions (..., 4) (x, y, z, w) and vectors (..., 3)."""
    u, w = q[..., :3], q[..., 3:4]
    t = 2.0 * cross(u, v)
    return v + w * t + cross(u, t)


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a (x) b for (..., 4) quaternions (x, y, z, w)."""
    av, aw = a[..., :3], a[..., 3:4]
    bv, bw = b[..., :3], b[..., 3:4]
    return np.concatenate([aw * bv + bw * av + cross(av, bv), aw * bw - (av * bv).sum(-1, keepdims=True)], -1)


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    return np.concatenate([-q[..., :3], q[..., 3:4]], -1)


def quat_integrate(q: np.ndarray, omega: np.ndarray, dt: float) -> np.ndarray:
    """exp(dt Omega / 2) (x) q, renormalised (the exact rotation of angle |Omega| dt)."""
    rate = np.linalg.norm(omega, axis=-1, keepdims=True)
    half = 0.5 * rate * dt
    axis = np.divide(omega, rate, out=np.zeros_like(omega), where=rate > 0)
    dq = np.concatenate([axis * np.sin(half), np.cos(half)], -1)
    out = quat_multiply(dq, q)
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def quat_from_rotation_vector(theta: np.ndarray) -> np.ndarray:
    """Quaternion of the rotation by |theta| about theta (..., 3)."""
    return quat_integrate(np.broadcast_to([0.0, 0.0, 0.0, 1.0], theta.shape[:-1] + (4,)).copy(), theta, 1.0)


def skew(v: np.ndarray) -> np.ndarray:
    """[v]x for (..., 3) -> (..., 3, 3)."""
    z = np.zeros(v.shape[:-1])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1), np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


# --- fibre topology ----------------------------------------------------------------------------------------------


@dataclass
class FibreSet:
    """The fixed structure of all fibres of a simulation.

    Attributes:
        start, length: (F,) first sphere and sphere count of each fibre.
        joint_type: (F,) index into JOINT_TYPES.
        bending_stiffness: (F,) gamma (lattice units: torque per unit of 1 - cos theta).
        b_plus0, b_minus0: (S, 3) body-frame rods (zero where a sphere has no such joint).
        relative_orientation0: (S, 4) q_k^-1 (x) q_{k+1} at set-up, per joint k stored at its first sphere (welds).
        rod_length: (F,) j.
    """

    start: np.ndarray
    length: np.ndarray
    joint_type: np.ndarray
    bending_stiffness: np.ndarray
    rod_length: np.ndarray
    b_plus0: np.ndarray
    b_minus0: np.ndarray
    relative_orientation0: np.ndarray
    joint_sphere: np.ndarray = field(init=False)  # (F, K) first sphere of each joint, -1 where padded
    joint_fibre: np.ndarray = field(init=False)

    def __post_init__(self):
        joints = np.maximum(self.length - 1, 0)
        self.max_joints = int(joints.max()) if len(joints) else 0
        k = np.arange(self.max_joints)
        self.joint_sphere = np.where(k[None, :] < joints[:, None], self.start[:, None] + k[None, :], -1)
        self.joint_fibre = np.repeat(np.arange(len(self.start)), joints)

    def sphere_fibre(self, sphere_count: int) -> np.ndarray:
        """(sphere_count,) int32: each sphere's fibre, -1 for a sphere in none."""
        out = np.full(sphere_count, -1, np.int32)
        for f, (first, n) in enumerate(zip(self.start, self.length, strict=True)):
            out[first : first + n] = f
        return out

    @property
    def count(self) -> int:
        return len(self.start)

    @property
    def active(self) -> np.ndarray:
        """(F, K) mask of real joints."""
        return self.joint_sphere >= 0


def fibre_subset(fibres: FibreSet, first: int, stop: int) -> FibreSet:
    """Fibres first .. stop - 1 as a FibreSet of their own, sphere indices counted from their first sphere (the
    fibres of one scene of a batch: contiguous, with contiguous spheres)."""
    if stop <= first:
        return FibreSet(start=np.zeros(0, int), length=np.zeros(0, int), joint_type=np.zeros(0, int),
                        bending_stiffness=np.zeros(0), rod_length=np.zeros(0), b_plus0=np.zeros((0, 3)),
                        b_minus0=np.zeros((0, 3)), relative_orientation0=np.zeros((0, 4)))
    s0 = int(fibres.start[first])
    s1 = int(fibres.start[stop - 1] + fibres.length[stop - 1])
    f = slice(first, stop)
    return FibreSet(start=fibres.start[f] - s0, length=fibres.length[f], joint_type=fibres.joint_type[f],
                    bending_stiffness=fibres.bending_stiffness[f], rod_length=fibres.rod_length[f],
                    b_plus0=fibres.b_plus0[s0:s1], b_minus0=fibres.b_minus0[s0:s1],
                    relative_orientation0=fibres.relative_orientation0[s0:s1])


def build_fibres(chains: list[tuple[np.ndarray, np.ndarray]], joint_types: list[str], stiffness: list[float],
                 rod: list[float], orientations: np.ndarray | None = None, offset: int = 0) -> FibreSet:
    """Fibre structure from chains of sphere centres and joint positions (setup.layout.straight_chain).

    The rods are stored in the body frame of the given orientations (identity if None), so the joints close
    exactly at set-up. offset: index of the first fibre sphere among all spheres of the simulation.
    """
    lengths = np.array([len(c) for c, _ in chains], int)
    total = offset + int(lengths.sum())
    starts = offset + np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(int)
    b_plus, b_minus = np.zeros((total, 3)), np.zeros((total, 3))
    q = np.tile([0.0, 0.0, 0.0, 1.0], (total, 1)) if orientations is None else np.asarray(orientations, float)
    rel = np.tile([0.0, 0.0, 0.0, 1.0], (total, 1))
    for f, (centres, joints) in enumerate(chains):
        for m, joint in enumerate(joints):
            a = starts[f] + m
            for side, centre in ((0, centres[m]), (1, centres[m + 1])):
                if abs(np.linalg.norm(joint - centre) - rod[f]) > 1e-9 * max(rod[f], 1.0):
                    raise ValueError(f"fibre {f}: joint {m} is not at the rod length {rod[f]} from sphere {m + side}")
            b_plus[a] = quat_rotate(quat_conjugate(q[a]), joint - centres[m])
            b_minus[a + 1] = quat_rotate(quat_conjugate(q[a + 1]), joint - centres[m + 1])
            rel[a] = quat_multiply(quat_conjugate(q[a]), q[a + 1])
    types = np.array([JOINT_TYPES.index(t) for t in joint_types], int)
    return FibreSet(start=starts, length=lengths, joint_type=types, bending_stiffness=np.asarray(stiffness, float),
                    rod_length=np.asarray(rod, float), b_plus0=b_plus, b_minus0=b_minus, relative_orientation0=rel)


# --- the joint system ------------------------------------------------------------------------------------------


def world_rods(fibres: FibreSet, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """b_plus, b_minus in the world frame, (S, 3) each."""
    return quat_rotate(q, fibres.b_plus0), quat_rotate(q, fibres.b_minus0)


def joint_gaps(fibres: FibreSet, x: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Position error g_k of every joint, (F, K, 3) (zero where padded)."""
    bp, bm = world_rods(fibres, q)
    k0 = np.maximum(fibres.joint_sphere, 0)
    g = x[k0] + bp[k0] - x[k0 + 1] - bm[k0 + 1]
    return np.where(fibres.active[..., None], g, 0.0)


def orientation_errors(fibres: FibreSet, q: np.ndarray) -> np.ndarray:
    """Weld orientation error theta_err of every joint, (F, K, 3): 2 sign(w) vec(q_{k+1} (x) conj(q_k (x) q_rel0))."""
    k0 = np.maximum(fibres.joint_sphere, 0)
    target = quat_multiply(q[k0], fibres.relative_orientation0[k0])
    err = quat_multiply(q[k0 + 1], quat_conjugate(target))
    theta = 2.0 * np.sign(err[..., 3:4] + 1e-300) * err[..., :3]
    return np.where(fibres.active[..., None], theta, 0.0)


def _jacobian_blocks(fibres: FibreSet, bp: np.ndarray, bm: np.ndarray):
    """Per joint the 6x6 Jacobian blocks on its two spheres, (F, K, 6, 6) each; rows 0-2 ball, 3-5 weld."""
    k0 = np.maximum(fibres.joint_sphere, 0)
    shape = k0.shape
    eye = np.broadcast_to(np.eye(3), shape + (3, 3))
    zero = np.zeros(shape + (3, 3))
    ja = np.block([[eye, -skew(bp[k0])], [zero, eye]])  # on sphere k: U + Omega x b+ ; Omega
    jb = np.block([[-eye, skew(bm[k0 + 1])], [zero, -eye]])  # on sphere k+1: -(U + Omega x b-) ; -Omega
    weld = (fibres.joint_type == JOINT_TYPES.index("stiff"))[:, None] & fibres.active
    rot_off = ~weld
    ja[rot_off, 3:, :] = 0.0
    jb[rot_off, 3:, :] = 0.0
    ja[~fibres.active] = 0.0
    jb[~fibres.active] = 0.0
    return ja, jb, weld


def solve_joint_impulses(fibres: FibreSet, inverse_mass: np.ndarray, rhs: np.ndarray, ja: np.ndarray,
                         jb: np.ndarray, weld: np.ndarray) -> np.ndarray:
    """Block Thomas solve of (J W J^T) lambda = rhs for all fibres at once.

    Args:
        inverse_mass: (S, 6, 6) W of each sphere (block diagonal 1/M, I_eff^-1).
        rhs: (F, K, 6); ja, jb: (F, K, 6, 6) Jacobian blocks; weld: (F, K) joints with rotational rows.
    Returns:
        lambda (F, K, 6) impulses (zero on padded joints and on switched-off rows).
    """
    n_f, n_k = fibres.joint_sphere.shape
    if n_k == 0:
        return np.zeros((n_f, 0, 6))
    k0 = np.maximum(fibres.joint_sphere, 0)
    wa, wb = inverse_mass[k0], inverse_mass[k0 + 1]
    jt = lambda m: np.swapaxes(m, -1, -2)  # noqa: E731
    diag = ja @ wa @ jt(ja) + jb @ wb @ jt(jb)
    # coupling of joint k with joint k+1 through their shared sphere k+1 (b-side of k, a-side of k+1)
    upper = np.zeros_like(diag)
    upper[:, :-1] = jb[:, :-1] @ wb[:, :-1] @ jt(ja[:, 1:])
    upper[:, :-1] *= (fibres.active[:, 1:])[..., None, None]
    # switched-off rows: identity on the diagonal, zero right-hand side, decoupled
    off = np.zeros(diag.shape[:2] + (6,), bool)
    off[..., 3:] = ~weld[..., None]
    off[~fibres.active] = True
    diag = np.where(off[..., :, None] | off[..., None, :], 0.0, diag)
    idx = np.nonzero(off)
    diag[idx[0], idx[1], idx[2], idx[2]] = 1.0
    upper = np.where(off[..., :, None], 0.0, upper)
    upper[:, :-1] = np.where(off[:, 1:, None, :], 0.0, upper[:, :-1])
    rhs = np.where(off, 0.0, rhs)
    # forward elimination
    d = diag.copy()
    y = rhs.copy()
    for k in range(1, n_k):
        lower = jt(upper[:, k - 1])
        factor = np.linalg.solve(jt(d[:, k - 1]), jt(lower))  # L = S_{k,k-1} D_{k-1}^-1, solved transposed
        factor = jt(factor)
        d[:, k] = d[:, k] - factor @ upper[:, k - 1]
        y[:, k] = y[:, k] - (factor @ y[:, k - 1][..., None])[..., 0]
    lam = np.zeros_like(y)
    lam[:, -1] = np.linalg.solve(d[:, -1], y[:, -1][..., None])[..., 0]
    for k in range(n_k - 2, -1, -1):
        lam[:, k] = np.linalg.solve(d[:, k], (y[:, k] - (upper[:, k] @ lam[:, k + 1][..., None])[..., 0])[..., None])[
            ..., 0]
    return np.where(off, 0.0, lam)


def apply_impulses(fibres: FibreSet, lam: np.ndarray, ja: np.ndarray, jb: np.ndarray, sphere_count: int) -> np.ndarray:
    """Generalised impulses J^T lambda on every sphere, (S, 6) (linear, angular)."""
    out = np.zeros((sphere_count, 6))
    k0 = fibres.joint_sphere
    mask = k0 >= 0
    ga = (np.swapaxes(ja, -1, -2) @ lam[..., None])[..., 0]
    gb = (np.swapaxes(jb, -1, -2) @ lam[..., None])[..., 0]
    np.add.at(out, k0[mask], ga[mask])
    np.add.at(out, k0[mask] + 1, gb[mask])
    return out


def bending_torques(fibres: FibreSet, q: np.ndarray, sphere_count: int) -> tuple[np.ndarray, np.ndarray]:
    """Bending torques of `bending` joints on every sphere, (S, 3), and the bending energy per fibre, (F,).

    Joint k: e1 = b+_k / j, e2 = -b-_{k+1} / j, E = gamma (1 - e1.e2), torque gamma e1 x e2 on sphere k and
    its opposite on k+1 (METHOD.md §4.4; the paper's Eq. 1).
    """
    bp, bm = world_rods(fibres, q)
    torque = np.zeros((sphere_count, 3))
    energy = np.zeros(fibres.count)
    bending = (fibres.joint_type == JOINT_TYPES.index("bending"))[:, None] & fibres.active
    if not bending.any():
        return torque, energy
    k0 = fibres.joint_sphere[bending]
    f = np.nonzero(bending)[0]
    j = fibres.rod_length[f][:, None]
    e1, e2 = bp[k0] / j, -bm[k0 + 1] / j
    gamma = fibres.bending_stiffness[f][:, None]
    t = gamma * cross(e1, e2)
    np.add.at(torque, k0, t)
    np.add.at(torque, k0 + 1, -t)
    np.add.at(energy, f, gamma[:, 0] * (1.0 - (e1 * e2).sum(-1)))
    return torque, energy


def joint_angles(fibres: FibreSet, q: np.ndarray) -> np.ndarray:
    """Bend angle psi of every joint (radians; 0 = straight), (F, K), NaN where padded."""
    bp, bm = world_rods(fibres, q)
    k0 = np.maximum(fibres.joint_sphere, 0)
    j = fibres.rod_length[:, None, None]
    cos = np.clip((bp[k0] / j * (-bm[k0 + 1]) / j).sum(-1), -1.0, 1.0)
    return np.where(fibres.active, np.arccos(cos), np.nan)


@dataclass
class ChainState:
    """Rigid-body state of all spheres, float64: x, U, Omega (S, 3); q (S, 4) (x, y, z, w)."""

    position: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray
    orientation: np.ndarray


@dataclass
class StepResult:
    """Per fibre step output: joint forces / torques (F, K, 3) averaged over the sub-steps, bending energy (F,)."""

    joint_force: np.ndarray
    joint_torque: np.ndarray
    bending_energy: np.ndarray


def inverse_mass_matrices(mass: np.ndarray, inertia: np.ndarray, moment: np.ndarray | None = None) -> np.ndarray:
    """(S, 6, 6) inverses of the generalised masses [[M 1, -[s]x], [[s]x, I]] from masses (S,), world inertia
    tensors (S, 3, 3) and first moments s (S, 3) (None: zero, plain rigid bodies)."""
    full = np.zeros((len(mass), 6, 6))
    full[:, :3, :3] = np.eye(3) * mass[:, None, None]
    full[:, 3:, 3:] = inertia
    if moment is not None:
        full[:, :3, 3:] = -skew(moment)
        full[:, 3:, :3] = skew(moment)
    return np.linalg.inv(full)


def advance_chains(fibres: FibreSet, state: ChainState, force: np.ndarray, torque: np.ndarray, mass: np.ndarray,
                   inertia: np.ndarray, dt: float = 1.0, substeps: int = 1, baumgarte: float = 0.2,
                   projection: bool = True, moment: np.ndarray | None = None,
                   contacts: Callable[[ChainState, float], np.ndarray | tuple] | None = None) -> StepResult:
    """Advance every sphere by dt in `substeps` symplectic-Euler sub-steps with the fibre joints enforced.

    Args:
        force, torque: (S, 3) loads held fixed over the step (hydrodynamic + external).
        mass: (S,) translational (effective) masses; inertia: (S, 3, 3) (effective) world inertia tensors.
        baumgarte: beta of the velocity-level drift term -beta g / dt_s.
        projection: project the positions back onto the joints (one Newton pass) after every position update.
        moment: (S, 3) first moments coupling translation and rotation in the generalised mass (the implicit
            immersed-boundary update, kernels.rigid); None for plain rigid bodies.
        contacts: contacts(state, dt_s) -> (S, 3) contact forces (warpfibre.contacts.contact_forces), or a tuple of
            forces and torques (with friction), evaluated at the start of every sub-step and added to the loads;
            None: no contacts.
    Returns:
        StepResult with the joint forces lambda/dt_s (on the first sphere of each joint) averaged over sub-steps.
    """
    s_count = len(mass)
    dts = dt / substeps
    w = inverse_mass_matrices(mass, inertia, moment)
    force_sum = np.zeros((fibres.count, fibres.max_joints, 6))
    energy = np.zeros(fibres.count)
    for _ in range(substeps):
        bend, energy = bending_torques(fibres, state.orientation, s_count)
        total, contact_torque = force, 0.0
        if contacts is not None:
            loads = contacts(state, dts)
            contact_force, contact_torque = loads if isinstance(loads, tuple) else (loads, 0.0)
            total = force + contact_force
        load = np.concatenate([total, torque + bend + contact_torque], axis=1)
        v = np.concatenate([state.velocity, state.angular_velocity], axis=1)
        v = v + dts * (w @ load[..., None])[..., 0]
        lam = np.zeros((fibres.count, fibres.max_joints, 6))
        if fibres.max_joints:
            bp, bm = world_rods(fibres, state.orientation)
            ja, jb, weld = _jacobian_blocks(fibres, bp, bm)
            k0 = np.maximum(fibres.joint_sphere, 0)
            velocity_error = (ja @ v[k0][..., None])[..., 0] + (jb @ v[k0 + 1][..., None])[..., 0]
            drift = np.concatenate([joint_gaps(fibres, state.position, state.orientation),
                                    -orientation_errors(fibres, state.orientation)], axis=-1)
            lam = solve_joint_impulses(fibres, w, -velocity_error - baumgarte * drift / dts, ja, jb, weld)
            v = v + (w @ apply_impulses(fibres, lam, ja, jb, s_count)[..., None])[..., 0]
        state.velocity, state.angular_velocity = v[:, :3].copy(), v[:, 3:].copy()
        state.position = state.position + dts * state.velocity
        state.orientation = quat_integrate(state.orientation, state.angular_velocity, dts)
        if projection and fibres.max_joints:
            project_positions(fibres, state, w)
        force_sum += lam / dts
    mean = force_sum / substeps
    return StepResult(joint_force=mean[..., :3], joint_torque=mean[..., 3:], bending_energy=energy)


def project_positions(fibres: FibreSet, state: ChainState, w: np.ndarray, passes: int = 1) -> None:
    """Post-stabilisation: mass-weighted position/orientation corrections that close the joints (METHOD.md §4.5)."""
    s_count = len(w)
    for _ in range(passes):
        bp, bm = world_rods(fibres, state.orientation)
        ja, jb, weld = _jacobian_blocks(fibres, bp, bm)
        error = np.concatenate([joint_gaps(fibres, state.position, state.orientation),
                                -orientation_errors(fibres, state.orientation)], axis=-1)
        mu = solve_joint_impulses(fibres, w, -error, ja, jb, weld)
        delta = (w @ apply_impulses(fibres, mu, ja, jb, s_count)[..., None])[..., 0]
        state.position = state.position + delta[:, :3]
        state.orientation = quat_integrate(state.orientation, delta[:, 3:], 1.0)


def joint_table(fibres: FibreSet, q: np.ndarray, result: StepResult | None) -> dict[str, np.ndarray]:
    """Per joint (F, K): bend angle psi, joint force F_jm (on the first sphere) and torque T_jm with magnitudes.

    T_jm is the torque the joint passes from sphere k+1 to sphere k: the bending torque gamma e1 x e2 of bending
    joints, the weld's constraint torque of stiff joints, zero for flexible ones (the paper's Eq. 1 and Fig. 6).
    """
    psi = joint_angles(fibres, q)
    force = np.zeros(psi.shape + (3,)) if result is None else result.joint_force
    torque = np.zeros(psi.shape + (3,)) if result is None else result.joint_torque.copy()
    bending = (fibres.joint_type == JOINT_TYPES.index("bending"))[:, None] & fibres.active
    if bending.any():
        bp, bm = world_rods(fibres, q)
        k0 = fibres.joint_sphere[bending]
        j = fibres.rod_length[np.nonzero(bending)[0]][:, None]
        gamma = fibres.bending_stiffness[np.nonzero(bending)[0]][:, None]
        torque[bending] = gamma * cross(bp[k0] / j, -bm[k0 + 1] / j)
    active = fibres.active
    return {"psi": psi, "force": np.where(active[..., None], force, np.nan),
            "torque": np.where(active[..., None], torque, np.nan),
            "force_magnitude": np.where(active, np.linalg.norm(force, axis=-1), np.nan),
            "torque_magnitude": np.where(active, np.linalg.norm(torque, axis=-1), np.nan)}
