"""Rigid-body update of the spheres (METHOD.md §3.1-3.2), float64, one thread per sphere.

Velocities are advanced with the immersed-boundary reaction treated implicitly in the particle
velocity: the marker forces of this step were computed for the old velocity (U, Omega); had they been
computed for the new one, each marker would have pushed the fluid by a further 2 rho_l dV_l
(dU + dOmega x r_l). Moving that term to the left-hand side gives the 6x6 system

    (M + m_c) dU - [s_c]x dOmega            = dt F
    [s_c]x dU    + (I 1 + J_c) dOmega       = dt T

with the marker coupling moments m_c, s_c, J_c (kernels.ibm.marker_sums, read back with sphere_loads); the
fluid then receives the matching marker increments (kernels.ibm.implicit_correction_kernel), so momentum stays
balanced.
Explicit coupling is unstable once the fluid shell the markers drive has an inertia comparable to the
particle's (small, light spheres; rotation first, since I = 2/5 M a^2 while the shell's is 2/3 m a^2);
the implicit form is not. Positions and orientations then advance with the new velocities
(semi-implicit Euler); q (body to world) by the exact rotation of angle |Omega| dt, renormalised.
"""

import warp as wp

from .ibm import sphere_loads

#: Motion modes per degree-of-freedom set (translation, rotation).
FREE = 0
FIXED = 1
PRESCRIBED = 2


@wp.func
def rotate_quaternion(q: wp.quatd, omega: wp.vec3d, dt: wp.float64):
    """exp(dt Omega / 2) (x) q, renormalised."""
    rate = wp.length(omega)
    result = q
    if rate > wp.float64(0.0):
        half = wp.float64(0.5) * rate * dt
        axis = omega / rate
        sh = wp.sin(half)
        dq = wp.quatd(axis[0] * sh, axis[1] * sh, axis[2] * sh, wp.cos(half))
        result = wp.normalize(dq * q)
    return result


@wp.func
def skew(v: wp.vec3d):
    """[v]x, the matrix of v x (.)."""
    zero = wp.float64(0.0)
    return wp.mat33d(zero, -v[2], v[1], v[2], zero, -v[0], -v[1], v[0], zero)


@wp.func
def step_loads(
    s: int,
    marker_sums: wp.array(dtype=wp.float64),
    internal_linear: wp.array(dtype=wp.vec3d),
    internal_angular: wp.array(dtype=wp.vec3d),
    internal_linear_previous: wp.array(dtype=wp.vec3d),
    internal_angular_previous: wp.array(dtype=wp.vec3d),
    use_internal: int,
    dt: wp.float64,
):
    """Hydrodynamic load of sphere s this step and its marker coupling moments (m_c, s_c, J_c).

    The IB reaction plus, with use_internal = 1, the rate of change of the fluid momentum inside the sphere;
    this step's internal momenta become the previous ones and the accumulators are zeroed for the next step.
    """
    force, torque, coupling_mass, coupling_moment, coupling_inertia = sphere_loads(s, marker_sums)
    if use_internal == 1:
        force += (internal_linear[s] - internal_linear_previous[s]) / dt
        torque += (internal_angular[s] - internal_angular_previous[s]) / dt
        internal_linear_previous[s] = internal_linear[s]
        internal_angular_previous[s] = internal_angular[s]
    zero = wp.vec3d(wp.float64(0.0))
    internal_linear[s] = zero  # kernels.ibm.internal_momentum accumulates into these next step
    internal_angular[s] = zero
    return force, torque, coupling_mass, coupling_moment, coupling_inertia


@wp.kernel(enable_backward=False)
def sphere_loads_and_masses(
    marker_sums: wp.array(dtype=wp.float64),
    internal_linear: wp.array(dtype=wp.vec3d),
    internal_angular: wp.array(dtype=wp.vec3d),
    internal_linear_previous: wp.array(dtype=wp.vec3d),
    internal_angular_previous: wp.array(dtype=wp.vec3d),
    external_force: wp.array(dtype=wp.vec3d),
    translational_mass: wp.array(dtype=wp.float64),
    rotational_inertia: wp.array(dtype=wp.float64),
    use_internal: int,
    dt: wp.float64,
    load_force: wp.array(dtype=wp.vec3d),
    load_torque: wp.array(dtype=wp.vec3d),
    effective_mass: wp.array(dtype=wp.float64),
    effective_inertia: wp.array(dtype=wp.mat33d),
    effective_moment: wp.array(dtype=wp.vec3d),
):
    """For the fibre path: each sphere's total load (hydrodynamic + external) and the parts of its effective
    generalised mass [[(M + m_c) 1, -[s_c]x], [[s_c]x, I 1 + J_c]] of the implicit IB update. Launch dim: S."""
    s = wp.tid()
    force, torque, coupling_mass, coupling_moment, coupling_inertia = step_loads(
        s, marker_sums, internal_linear, internal_angular, internal_linear_previous, internal_angular_previous,
        use_internal, dt)
    load_force[s] = force + external_force[s]
    load_torque[s] = torque
    effective_mass[s] = translational_mass[s] + coupling_mass
    effective_inertia[s] = rotational_inertia[s] * wp.identity(n=3, dtype=wp.float64) + coupling_inertia
    effective_moment[s] = coupling_moment


@wp.kernel(enable_backward=False)
def update_sphere_velocities(
    marker_sums: wp.array(dtype=wp.float64),
    internal_linear: wp.array(dtype=wp.vec3d),
    internal_angular: wp.array(dtype=wp.vec3d),
    internal_linear_previous: wp.array(dtype=wp.vec3d),
    internal_angular_previous: wp.array(dtype=wp.vec3d),
    external_force: wp.array(dtype=wp.vec3d),
    translational_mass: wp.array(dtype=wp.float64),
    rotational_inertia: wp.array(dtype=wp.float64),
    translation_mode: wp.array(dtype=wp.int32),
    rotation_mode: wp.array(dtype=wp.int32),
    use_internal: int,
    dt: wp.float64,
    velocity: wp.array(dtype=wp.vec3d),
    angular_velocity: wp.array(dtype=wp.vec3d),
    velocity_change: wp.array(dtype=wp.vec3d),
    angular_velocity_change: wp.array(dtype=wp.vec3d),
    hydro_force: wp.array(dtype=wp.vec3d),
    hydro_torque: wp.array(dtype=wp.vec3d),
):
    """New sphere velocities from this step's loads (implicit in the IB reaction, see the module docstring).

    With use_internal = 1 (METHOD.md §2.6 (b)) the hydrodynamic load is the IB reaction plus the rate of
    change of the fluid momentum inside the sphere, with the true masses; with 0 (rigid-body approximation
    (a)) that term is left out and the masses must be the effective (rho_p - rho_f) V and (1 - rho_f/rho_p) I.
    The IB reaction comes from the marker sums of this step (kernels.ibm.marker_sums). Records the velocity
    changes (for the marker correction) and the step's hydrodynamic load, including its implicit part, and
    keeps this step's internal momenta as the previous ones, zeroing the accumulators for the next step.
    Launch dim: S.
    """
    s = wp.tid()
    force, torque, coupling_mass, coupling_moment, coupling_inertia = step_loads(
        s, marker_sums, internal_linear, internal_angular, internal_linear_previous, internal_angular_previous,
        use_internal, dt)
    zero = wp.vec3d(wp.float64(0.0))
    du = zero
    dw = zero
    mass = translational_mass[s] + coupling_mass
    inertia = rotational_inertia[s] * wp.identity(n=3, dtype=wp.float64) + coupling_inertia
    free_t = translation_mode[s] == FREE
    free_r = rotation_mode[s] == FREE
    load = dt * (force + external_force[s])
    spin = dt * torque
    if free_t and free_r:
        sk = skew(coupling_moment)
        dw = wp.inverse(inertia + sk * sk / mass) * (spin - sk * load / mass)
        du = (load + sk * dw) / mass
    elif free_t:
        du = load / mass
    elif free_r:
        dw = wp.inverse(inertia) * spin
    v = velocity[s] + du
    w = angular_velocity[s] + dw
    if translation_mode[s] == FIXED:
        v = zero
    if rotation_mode[s] == FIXED:
        w = zero
    velocity[s] = v
    angular_velocity[s] = w
    velocity_change[s] = du
    angular_velocity_change[s] = dw
    # the hydrodynamic load the sphere felt, its implicit part included
    if free_t:
        hydro_force[s] = du * translational_mass[s] / dt - external_force[s]
    else:
        hydro_force[s] = force
    if free_r:
        hydro_torque[s] = rotational_inertia[s] * dw / dt
    else:
        hydro_torque[s] = torque


@wp.kernel(enable_backward=False)
def move_spheres(
    velocity: wp.array(dtype=wp.vec3d),
    angular_velocity: wp.array(dtype=wp.vec3d),
    dt: wp.float64,
    position: wp.array(dtype=wp.vec3d),
    orientation: wp.array(dtype=wp.quatd),
):
    """x += dt U, q <- exp(dt Omega / 2) (x) q. Launch dim: S."""
    s = wp.tid()
    position[s] = position[s] + dt * velocity[s]
    orientation[s] = rotate_quaternion(orientation[s], angular_velocity[s], dt)


@wp.kernel(enable_backward=False)
def record_velocity_changes(
    velocity: wp.array(dtype=wp.vec3d),
    angular_velocity: wp.array(dtype=wp.vec3d),
    load_force: wp.array(dtype=wp.vec3d),
    load_torque: wp.array(dtype=wp.vec3d),
    external_force: wp.array(dtype=wp.vec3d),
    translational_mass: wp.array(dtype=wp.float64),
    rotational_inertia: wp.array(dtype=wp.float64),
    effective_mass: wp.array(dtype=wp.float64),
    effective_inertia: wp.array(dtype=wp.mat33d),
    effective_moment: wp.array(dtype=wp.vec3d),
    velocity_change: wp.array(dtype=wp.vec3d),
    angular_velocity_change: wp.array(dtype=wp.vec3d),
    hydro_force: wp.array(dtype=wp.vec3d),
    hydro_torque: wp.array(dtype=wp.vec3d),
):
    """After the fibre sub-steps: velocity_change held the old velocities and becomes new - old; the recorded
    hydrodynamic load is the explicit one plus its implicit part, the reaction of the marker increments
    2 rho_l dV_l (dU + dOmega x r_l): F^E - m_c dU + s_c x dOmega and T^E - s_c x dU - J_c dOmega. Launch: S."""
    s = wp.tid()
    du = velocity[s] - velocity_change[s]
    dw = angular_velocity[s] - angular_velocity_change[s]
    velocity_change[s] = du
    angular_velocity_change[s] = dw
    coupling_inertia = effective_inertia[s] - rotational_inertia[s] * wp.identity(n=3, dtype=wp.float64)
    moment = effective_moment[s]
    hydro_force[s] = load_force[s] - external_force[s] - (effective_mass[s] - translational_mass[s]) * du + wp.cross(
        moment, dw)
    hydro_torque[s] = load_torque[s] - wp.cross(moment, du) - coupling_inertia * dw
