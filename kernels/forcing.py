"""Linear forcing of homogeneous isotropic turbulence (METHOD.md §6): the per-node force, the block reductions the
fused kernel feeds, the per-scene controller update, and the statistics pass.

Force density f = rho A_eff (u - u_mean), with A_eff = A g (Rosales & Meneveau, RM) or A g k0 / k (Carroll &
Blanquart, CB: constant injected power 2 A g k0), g a slowly controlled gain (1 when nothing is held).
The fused kernel (kernels.lbm) applies it; the statistics pass over the field is there too (it shares the streaming).
The velocity shift of the Guo scheme makes u depend on f; the linear force is solved for exactly:

    rho u = m + F_other / 2 + rho A (u - u_mean) / 2   =>   u = (u* - A u_mean / 2) / (1 - A / 2),

with u* = (m + F_other / 2) / rho, so the energy budget holds without a lag in u.

Per-scene state (FORCING_STATE slots of a (B, FORCING_STATE) float64 array), updated on the device by update_forcing
once every turbulence.update_every steps (the steps between run the fused kernel without its reductions; k and the
mean change over ~10^3 steps), so the whole step stays capturable:
    A_EFF           the coefficient the next step applies
    MEAN_X..MEAN_Z  the mean velocity the next step removes
    ENERGY          k = <rho |u - u_mean|^2> / (2 <rho>) of the last step (per unit mass)
    GAIN            the controller's integral gain g (A_eff also carries its proportional part)
    INJECTED        the injected energy per unit mass summed over all steps, sum of <f.u>/<rho>
    POWER           the injected power of the last step (per unit mass and step)
    STEPS           the number of forced steps accounted for in INJECTED (up to the last update)
    SMOOTH_ENERGY   k smoothed over SMOOTHING_STEPS steps (what CB and the controller use)
Per-scene parameters ((B, FORCING_PARAMETERS) float64): A, the target k0 = 3/2 u'^2, the controller rate (1 / time
steps; 0: hold nothing), the scheme (0 RM, 1 CB), what is held (HOLD_ENERGY: k; HOLD_BOTH: the least misfit of k
and eps, which cannot both be met unless the box settles at the integral scale the two targets imply).

Reductions: the fused kernel sums, per scene, the density deviation, rho u and rho |u|^2 over a thread block with a
tile reduction (float32 within the block) and one float64 atomic add per block (METHOD.md §8 item 12); a block
must not straddle two scenes, so the fluid picks a block size that divides the node count of a scene.
"""

import warp as wp

A_EFF, MEAN_X, MEAN_Y, MEAN_Z, ENERGY, GAIN, INJECTED, POWER, STEPS, SMOOTH_ENERGY = range(10)
FORCING_STATE = 10
#: Steps over which CB's k (in A k0 / k) and the controller's k are smoothed: k of single steps carries the
#: lattice's weakly damped step-to-step oscillation, which a one-step feedback through A_eff can feed.
SMOOTHING_STEPS = 16.0
COEFFICIENT, TARGET_ENERGY, CONTROL_RATE, SCHEME, HOLD = range(5)
FORCING_PARAMETERS = 5
HOLD_ENERGY, HOLD_BOTH = 0, 1
#: hold = both weighs ln(eps / eps_target) against ln(k / k_target) by (3/8) (s_u / s_eta)^2, with the relative
#: tolerances s_u = 5 % on u' (Re_rms) and s_eta = 3 % on a / eta_K of METHOD.md §6 / the validation: the
#: controller then settles where the misfit sum (d ln u' / s_u)^2 + (d ln(a/eta) / s_eta)^2 is least.
BOTH_WEIGHT = 3.0 / 8.0 * (0.05 / 0.03) ** 2
RM, CB = 0, 1
#: Values summed per scene and step by the fused kernel: drho, rho u (3), rho |u|^2.
STEP_SUMS = 5
#: Values summed by the statistics pass: drho, rho u (3), rho u_i^2 (3), S:S.
STATISTICS_SUMS = 8
#: The controller's gain stays within [1 / GAIN_LIMIT, GAIN_LIMIT].
GAIN_LIMIT = 10.0
GAIN_FLOOR = 1.0 / GAIN_LIMIT
#: Proportional part of the energy controller: the power falls by this fraction per unit relative excess of k.
PROPORTIONAL_GAIN = 1.5

vec5f = wp.types.vector(length=STEP_SUMS, dtype=wp.float32)
vec8d = wp.types.vector(length=STATISTICS_SUMS, dtype=wp.float64)


@wp.func
def forced_velocity(u_star: wp.vec3, coefficient: float, mean: wp.vec3):
    """The shifted velocity once the linear force's own half-step share is included (see the module docstring)."""
    return (u_star - 0.5 * coefficient * mean) / (1.0 - 0.5 * coefficient)


@wp.func
def state_mean(state: wp.array2d(dtype=wp.float64), b: int):
    return wp.vec3(float(state[b, MEAN_X]), float(state[b, MEAN_Y]), float(state[b, MEAN_Z]))


@wp.func
def add_linear_force(drho: float, u_star: wp.vec3, force: wp.vec3, state: wp.array2d(dtype=wp.float64), b: int):
    """(u, F + f): the shifted velocity with the linear force's own share and the total force, for a node whose
    moments without the linear force are drho, u_star and force (scene b's coefficient and mean from state)."""
    coefficient = float(state[b, A_EFF])
    mean = state_mean(state, b)
    u = forced_velocity(u_star, coefficient, mean)
    return u, force + (1.0 + drho) * coefficient * (u - mean)


@wp.func
def reduce_step_sums(drho: float, u: wp.vec3, sums: wp.array(dtype=wp.float64), b: int):
    """Add this node's drho, rho u and rho |u|^2 to scene b's sums (cooperative: every thread of the block calls it).

    The block's partial sums are float32 (256 terms: relative error ~1e-6, while float64 partials would double the
    shared memory the reduction takes from the memory-bound kernel's occupancy); across blocks they add in float64.
    Measured on an H100 at 128^3 (docs/PERFORMANCE.md): the reduction costs the kernel ~13 %; spreading the atomics
    over 32 slots did not lower it (so it is not atomic contention) and moving the reduction after the stores raised
    it, so it stays here, one slot per scene.
    """
    rho = 1.0 + drho
    values = vec5f(drho, rho * u[0], rho * u[1], rho * u[2], rho * wp.dot(u, u))
    total = wp.tile_sum(wp.tile(values), axis=1)
    wp.tile_atomic_add(sums, wp.tile_astype(total, wp.float64), b * STEP_SUMS)


@wp.kernel(enable_backward=False)
def update_forcing(sums: wp.array(dtype=wp.float64), parameters: wp.array2d(dtype=wp.float64),
                   state: wp.array2d(dtype=wp.float64), nodes: wp.float64, every: int):
    """After a forced step that summed (one in `every` steps): the injected power, k and the mean of that step, the
    controller, A_eff and the mean for the next `every` steps; zero the sums. The injected energy of the `every`
    steps since the last update is the power interpolated linearly between the two updates (exact for every = 1).
    Launch dim: B (one thread per scene)."""
    b = wp.tid()
    o = b * STEP_SUMS
    mass = nodes + sums[o]
    momentum = wp.vec3d(sums[o + 1], sums[o + 2], sums[o + 3])
    rho_u2 = sums[o + 4]
    used_mean = wp.vec3d(state[b, MEAN_X], state[b, MEAN_Y], state[b, MEAN_Z])
    # <f.u> / <rho> with f = rho A (u - mean): the work the force did on the fluid this step
    power = state[b, A_EFF] * (rho_u2 - wp.dot(used_mean, momentum)) / mass
    mean = momentum / mass
    energy = wp.float64(0.5) * (rho_u2 - wp.dot(momentum, momentum) / mass) / mass
    interval = wp.float64(every)
    smooth = state[b, SMOOTH_ENERGY] + (energy - state[b, SMOOTH_ENERGY]) * wp.min(
        interval / wp.float64(SMOOTHING_STEPS), wp.float64(1.0))
    target = parameters[b, TARGET_ENERGY]
    # the controller (rate 0: hold nothing). hold = energy: proportional-integral on k / k0 - 1; the integral part,
    # the gain g, relaxes k to its target over 1 / rate steps, the proportional part damps the overshoot the integral
    # part alone gives when the box's own eddy time is longer than the targets' T_L. hold = both: integral only, on
    # the misfit ln(k / k0) + w ln(P / eps_target), whose P term (P follows g) also damps it; a proportional part
    # there would feed back on itself through P within a step.
    rate = parameters[b, CONTROL_RATE]
    both = parameters[b, HOLD] == wp.float64(HOLD_BOTH)
    error = smooth / target - wp.float64(1.0)
    if both:
        # 2 A k0 is the target dissipation; in a stationary state the injected power is the dissipation
        eps_target = wp.float64(2.0) * parameters[b, COEFFICIENT] * target
        error = wp.log(wp.max(smooth, wp.float64(1e-30)) / target) + wp.float64(BOTH_WEIGHT) * wp.log(
            wp.max(power, wp.float64(1e-30)) / eps_target)
    gain = state[b, GAIN] * (wp.float64(1.0) - rate * interval * error)
    gain = wp.clamp(gain, wp.float64(GAIN_FLOOR), wp.float64(GAIN_LIMIT))
    coefficient = parameters[b, COEFFICIENT] * gain
    if rate > wp.float64(0.0) and not both:
        coefficient = coefficient * wp.max(wp.float64(1.0) - wp.float64(PROPORTIONAL_GAIN) * error,
                                           wp.float64(GAIN_FLOOR))
    if parameters[b, SCHEME] == wp.float64(CB) and smooth > wp.float64(0.0):
        coefficient = coefficient * target / smooth
    state[b, A_EFF] = coefficient
    state[b, MEAN_X] = mean[0]
    state[b, MEAN_Y] = mean[1]
    state[b, MEAN_Z] = mean[2]
    state[b, ENERGY] = energy
    state[b, SMOOTH_ENERGY] = smooth
    state[b, GAIN] = gain
    previous = wp.where(state[b, STEPS] > wp.float64(0.0), state[b, POWER], power)
    # steps s - every + 1 .. s with the power linear between the updates at s - every and s
    injected = interval * previous + (power - previous) * (interval + wp.float64(1.0)) / wp.float64(2.0)
    state[b, INJECTED] = state[b, INJECTED] + injected
    state[b, POWER] = power
    state[b, STEPS] = state[b, STEPS] + interval
    for i in range(STEP_SUMS):
        sums[o + i] = wp.float64(0.0)


@wp.func
def central_derivative(velocity: wp.array3d(dtype=wp.vec3), xg: int, y: int, z: int, b: int, nx: int, ny: int,
                       nz: int, axis: int):
    """Fourth-order central difference of the velocity along one axis, periodic within scene b."""
    d = wp.vec3(0.0)
    if axis == 0:
        x = xg - b * nx
        d = (8.0 * (velocity[b * nx + (x + 1) % nx, y, z] - velocity[b * nx + (x + nx - 1) % nx, y, z])
             - (velocity[b * nx + (x + 2) % nx, y, z] - velocity[b * nx + (x + nx - 2) % nx, y, z])) / 12.0
    elif axis == 1:
        d = (8.0 * (velocity[xg, (y + 1) % ny, z] - velocity[xg, (y + ny - 1) % ny, z])
             - (velocity[xg, (y + 2) % ny, z] - velocity[xg, (y + ny - 2) % ny, z])) / 12.0
    else:
        d = (8.0 * (velocity[xg, y, (z + 1) % nz] - velocity[xg, y, (z + nz - 1) % nz])
             - (velocity[xg, y, (z + 2) % nz] - velocity[xg, y, (z + nz - 2) % nz])) / 12.0
    return d


@wp.kernel(enable_backward=False)
def strain_square_sums(velocity: wp.array3d(dtype=wp.vec3), nx: int, ny: int, nz: int,
                       sums: wp.array(dtype=wp.float64)):
    """Per-scene sum of S:S from fourth-order central differences of a periodic velocity field (an estimate of eps
    = 2 nu <S:S> independent of the populations; its truncation error is about (k dx)^4 / 30 at wavenumber k).

    velocity: (B*nx, ny, nz) vec3; sums: (B,) float64, accumulated (zero it first).
    Launch dim: (B, nx, ny, nz) with a block size that divides nx*ny*nz.
    """
    b, x, y, z = wp.tid()
    xg = b * nx + x
    grad = wp.mat33(0.0)  # grad[i, j] = d u_i / d x_j
    for j in range(3):
        d = central_derivative(velocity, xg, y, z, b, nx, ny, nz, j)
        for i in range(3):
            grad[i, j] = d[i]
    strain = 0.5 * (grad + wp.transpose(grad))
    total = wp.tile_sum(wp.tile(wp.float64(wp.ddot(strain, strain))))
    wp.tile_atomic_add(sums, total, b)
