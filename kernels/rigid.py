"""Rigid-body update of the spheres (METHOD.md §3.1-3.2) in float64, with the implicit marker correction.

Velocities are advanced with the immersed-boundary reaction treated implicitly in the particle
velocity: the marker forces of this step were computed for the old velocity (U, Omega); had they been
computed for the new one, each marker would have pushed the fluid by a further 2 rho_l dV_l
(dU + dOmega x r_l). Moving that term to the left-hand side gives the 6x6 system

    (M + m_c) dU - [s_c]x dOmega            = dt F
    [s_c]x dU    + (I 1 + J_c) dOmega       = dt T

with the marker coupling moments m_c, s_c, J_c (kernels.ibm.StepSums, read back with sphere_loads); the
fluid then receives the matching marker increments 2 rho_l (dU + dOmega x r_l) dV_l
(kernels.ibm.marker_correction_kernel), so momentum stays balanced.
Explicit coupling is unstable once the fluid shell the markers drive has an inertia comparable to the
particle's (small, light spheres; rotation first, since I = 2/5 M a^2 while the shell's is 2/3 m a^2);
the implicit form is not. Positions and orientations then advance with the new velocities
(semi-implicit Euler); q (body to world) by the exact rotation of angle |Omega| dt, renormalised.

Free spheres (no fibres) update and correct in one launch (update_and_correct_kernel): the block of each marker
computes its sphere's velocity change and spreads the matching marker increment (its lever arm R_L n_l does not
depend on the sphere's position, so the update may move the sphere first). In fibre scenes the particle sub-steps
update the spheres (kernels.particle_block) and kernels.ibm.marker_correction_kernel spreads the increments.
"""

import functools

import warp as wp

from .ibm import MarkerSet, internal_momentum, make_marker_correction, sphere_loads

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
        along = omega * (wp.sin(half) / rate)  # (one float64 division where omega / rate and normalize took seven)
        turned = wp.quatd(along[0], along[1], along[2], wp.cos(half)) * q
        result = turned * (wp.float64(1.0) / wp.length(turned))
    return result


@wp.func
def skew(v: wp.vec3d):
    """[v]x, the matrix of v x (.)."""
    zero = wp.float64(0.0)
    return wp.mat33d(zero, -v[2], v[1], v[2], zero, -v[0], -v[1], v[0], zero)


@wp.func
def step_loads(
    s: int,
    sums: wp.array(dtype=wp.float64),
    internal_linear_start: wp.array(dtype=wp.vec3d),
    internal_angular_start: wp.array(dtype=wp.vec3d),
    use_internal: int,
    dt: wp.float64,
):
    """Hydrodynamic load of sphere s this step, its marker coupling moments (m_c, s_c, J_c) and this step's internal
    fluid momenta (linear, angular; zero without use_internal): (F, T, m_c, s_c, J_c, linear, angular).

    The IB reaction plus, with use_internal = 1, the rate of change of the fluid momentum inside the sphere against
    last step's, read from the copies the first iteration makes at the step's start (internal_*_start). Writes
    nothing, so any thread may take any sphere's loads while each sphere's own thread keeps its momenta as the
    previous ones.
    """
    force, torque, coupling_mass, coupling_moment, coupling_inertia = sphere_loads(s, sums)
    linear = wp.vec3d()
    angular = wp.vec3d()
    if use_internal == 1:
        linear, angular = internal_momentum(s, sums)
        force += (linear - internal_linear_start[s]) / dt
        torque += (angular - internal_angular_start[s]) / dt
    return force, torque, coupling_mass, coupling_moment, coupling_inertia, linear, angular


@wp.struct
class SphereLoads:
    """What both sphere updates (free spheres, FreeSpheres; fibre spheres, SphereCoupling) read and write, per sphere
    (S,) (warpfibre.spheres builds it once): sums, kernels.ibm.StepSums (S x SPHERE_SUMS float64);
    internal_linear_previous / internal_angular_previous: last step's internal fluid momenta, then this step's;
    use_internal: 0/1; dt: the lattice step; external_force; translational_mass, rotational_inertia (scalar). Written:
    velocity_change, angular_velocity_change (for the marker correction), hydro_force, hydro_torque (the load felt,
    implicit part included)."""

    sums: wp.array(dtype=wp.float64)
    internal_linear_previous: wp.array(dtype=wp.vec3d)
    internal_angular_previous: wp.array(dtype=wp.vec3d)
    use_internal: int
    dt: wp.float64
    external_force: wp.array(dtype=wp.vec3d)
    translational_mass: wp.array(dtype=wp.float64)
    rotational_inertia: wp.array(dtype=wp.float64)
    velocity_change: wp.array(dtype=wp.vec3d)
    angular_velocity_change: wp.array(dtype=wp.vec3d)
    hydro_force: wp.array(dtype=wp.vec3d)
    hydro_torque: wp.array(dtype=wp.vec3d)


@wp.struct
class FreeSpheres:
    """What the update of spheres outside fibres reads and writes (warpfibre.spheres builds it).

    loads: SphereLoads. internal_linear_start / internal_angular_start (S,): last step's internal fluid momenta as
    the first iteration copied them before this update (read only, so that every block of the fused update_and_correct
    launch reads the same; the update writes this step's into loads.internal_*_previous); translation_mode,
    rotation_mode (S,) (FREE, FIXED, PRESCRIBED). Updated: position, orientation, velocity, angular_velocity (S,).
    """

    loads: SphereLoads
    internal_linear_start: wp.array(dtype=wp.vec3d)
    internal_angular_start: wp.array(dtype=wp.vec3d)
    translation_mode: wp.array(dtype=wp.int32)
    rotation_mode: wp.array(dtype=wp.int32)
    position: wp.array(dtype=wp.vec3d)
    orientation: wp.array(dtype=wp.quatd)
    velocity: wp.array(dtype=wp.vec3d)
    angular_velocity: wp.array(dtype=wp.vec3d)


@wp.func
def free_sphere_update(s: int, u: FreeSpheres, write: bool):
    """The velocity changes (dU, dOmega) of free, fixed or prescribed sphere s from this step's sums (implicit in the
    IB reaction, see the module docstring); with write, also the step itself.

    With use_internal = 1 (METHOD.md §2.6 (b)) the hydrodynamic load is the IB reaction plus the rate of change of
    the fluid momentum inside the sphere, with the true masses; with 0 (rigid-body approximation (a)) that term is
    left out and the masses must be the effective (rho_p - rho_f) V and (1 - rho_f/rho_p) I. write: record the
    velocity changes (for the marker correction) and the step's hydrodynamic load, its implicit part included, keep
    this step's internal momenta as the previous ones, then U += dU, Omega += dOmega, x += dt U,
    q <- exp(dt Omega / 2) (x) q. Reads nothing that it writes, so any number of threads may compute (dU, dOmega)
    while one writes."""
    ld = u.loads
    dt = ld.dt
    force, torque, coupling_mass, coupling_moment, coupling_inertia, linear, angular = step_loads(
        s, ld.sums, u.internal_linear_start, u.internal_angular_start, ld.use_internal, dt)
    if ld.use_internal == 1 and write:
        ld.internal_linear_previous[s] = linear
        ld.internal_angular_previous[s] = angular
    zero = wp.vec3d(wp.float64(0.0))
    du = zero
    dw = zero
    mass = ld.translational_mass[s] + coupling_mass
    inertia = ld.rotational_inertia[s] * wp.identity(n=3, dtype=wp.float64) + coupling_inertia
    free_t = u.translation_mode[s] == FREE
    free_r = u.rotation_mode[s] == FREE
    load = dt * (force + ld.external_force[s])
    spin = dt * torque
    if free_t and free_r:
        sk = skew(coupling_moment)
        dw = wp.inverse(inertia + sk * sk / mass) * (spin - sk * load / mass)
        du = (load + sk * dw) / mass
    elif free_t:
        du = load / mass
    elif free_r:
        dw = wp.inverse(inertia) * spin
    if write:
        v = u.velocity[s] + du
        w = u.angular_velocity[s] + dw
        if u.translation_mode[s] == FIXED:
            v = zero
        if u.rotation_mode[s] == FIXED:
            w = zero
        u.velocity[s] = v
        u.angular_velocity[s] = w
        ld.velocity_change[s] = du
        ld.angular_velocity_change[s] = dw
        # the hydrodynamic load the sphere felt, its implicit part included
        if free_t:
            ld.hydro_force[s] = du * ld.translational_mass[s] / dt - ld.external_force[s]
        else:
            ld.hydro_force[s] = force
        if free_r:
            ld.hydro_torque[s] = ld.rotational_inertia[s] * dw / dt
        else:
            ld.hydro_torque[s] = torque
        u.position[s] = u.position[s] + dt * v
        u.orientation[s] = rotate_quaternion(u.orientation[s], w, dt)
    return du, dw


@wp.kernel(enable_backward=False)
def update_spheres(u: FreeSpheres):
    """free_sphere_update of every sphere, a thread each (the reference of update_and_correct_kernel's fused
    launch). Launch dim: S."""
    free_sphere_update(wp.tid(), u, True)


@functools.cache
def update_and_correct_kernel(kernel: str = "roma", walls: int = 0):
    """The update of free spheres and the implicit marker correction in one launch: the block of each marker (lanes
    over its stencil, stencil_launch) computes its sphere's (dU, dOmega) with free_sphere_update (every block of a
    sphere the same, from the same sums), the block of the sphere's first marker also writes the step, and every
    block spreads its marker's correction 2 rho_l (dU + dOmega x r_l) dV_l (kernels.ibm.make_marker_correction) and
    zeroes the iterations' auxiliary field over its stencil.
    One launch where update_spheres and kernels.ibm.marker_correction_kernel were two: the update's float64 chain
    runs in every block instead of waiting out a launch of its own.

    Arguments: u (FreeSpheres), markers (kernels.ibm.MarkerSet), force_field (B*nx, ny, nz) vec3. Launch:
    kernels.ibm.stencil_launch(kernel, M, device). walls: the wall mask (no stencil weight beyond a wall).
    """
    correct = make_marker_correction(kernel, walls)

    @wp.kernel(enable_backward=False, module="unique")
    def update_and_correct(u: FreeSpheres, markers: MarkerSet, force_field: wp.array3d(dtype=wp.vec3)):
        m, lane = wp.tid()
        s = markers.sphere[m]
        du, dw = free_sphere_update(s, u, lane == 0 and m == markers.offset[s])
        correct(m, lane, s, du, dw, markers, force_field)

    return update_and_correct


@wp.struct
class SphereCoupling:
    """What the fibre path's loads and velocity record read and write (warpfibre.spheres builds it;
    kernels.particle_block reads it when the loads and the record run inside its launch).

    loads: SphereLoads (its velocity_change / angular_velocity_change hold the old velocities, then new - old).
    internal_linear_start / internal_angular_start (S,): last step's internal fluid momenta as the first iteration
    copied them (read only: step_loads reads any sphere's while sphere_load_and_mass writes its own previous).
    Written, per sphere (S,): load_force, load_torque (the loads held over the step), effective_mass,
    effective_inertia, effective_moment (the implicit generalised mass).
    """

    loads: SphereLoads
    internal_linear_start: wp.array(dtype=wp.vec3d)
    internal_angular_start: wp.array(dtype=wp.vec3d)
    load_force: wp.array(dtype=wp.vec3d)
    load_torque: wp.array(dtype=wp.vec3d)
    effective_mass: wp.array(dtype=wp.float64)
    effective_inertia: wp.array(dtype=wp.mat33d)
    effective_moment: wp.array(dtype=wp.vec3d)


@wp.func
def sphere_load_and_mass(s: int, c: SphereCoupling, velocity: wp.array(dtype=wp.vec3d),
                         angular_velocity: wp.array(dtype=wp.vec3d)):
    """For the fibre path: sphere s's total load (hydrodynamic + external) and the parts of its effective
    generalised mass [[(M + m_c) 1, -[s_c]x], [[s_c]x, I 1 + J_c]] of the implicit IB update; keeps this step's
    internal momenta as the previous ones and the velocities the particle sub-steps start from (in
    velocity_change, angular_velocity_change: sphere_velocity_record takes the difference)."""
    ld = c.loads
    force, torque, coupling_mass, coupling_moment, coupling_inertia, linear, angular = step_loads(
        s, ld.sums, c.internal_linear_start, c.internal_angular_start, ld.use_internal, ld.dt)
    if ld.use_internal == 1:
        ld.internal_linear_previous[s] = linear
        ld.internal_angular_previous[s] = angular
    c.load_force[s] = force + ld.external_force[s]
    c.load_torque[s] = torque
    c.effective_mass[s] = ld.translational_mass[s] + coupling_mass
    c.effective_inertia[s] = ld.rotational_inertia[s] * wp.identity(n=3, dtype=wp.float64) + coupling_inertia
    c.effective_moment[s] = coupling_moment
    ld.velocity_change[s] = velocity[s]
    ld.angular_velocity_change[s] = angular_velocity[s]


@wp.func
def sphere_velocity_record(s: int, c: SphereCoupling, velocity: wp.array(dtype=wp.vec3d),
                           angular_velocity: wp.array(dtype=wp.vec3d)):
    """After the fibre sub-steps: velocity_change held the old velocities and becomes new - old (for
    kernels.ibm.marker_correction_kernel); the recorded hydrodynamic load is the explicit one plus its implicit
    part, the reaction of the marker increments 2 rho_l dV_l (dU + dOmega x r_l): F^E - m_c dU + s_c x dOmega and
    T^E - s_c x dU - J_c dOmega."""
    ld = c.loads
    du = velocity[s] - ld.velocity_change[s]
    dw = angular_velocity[s] - ld.angular_velocity_change[s]
    ld.velocity_change[s] = du
    ld.angular_velocity_change[s] = dw
    coupling_inertia = c.effective_inertia[s] - ld.rotational_inertia[s] * wp.identity(n=3, dtype=wp.float64)
    moment = c.effective_moment[s]
    ld.hydro_force[s] = c.load_force[s] - ld.external_force[s] - (
        c.effective_mass[s] - ld.translational_mass[s]) * du + wp.cross(moment, dw)
    ld.hydro_torque[s] = c.load_torque[s] - wp.cross(moment, du) - coupling_inertia * dw


@wp.kernel(enable_backward=False)
def sphere_loads_and_masses(c: SphereCoupling, velocity: wp.array(dtype=wp.vec3d),
                            angular_velocity: wp.array(dtype=wp.vec3d)):
    """sphere_load_and_mass for every sphere. Launch dim: S."""
    sphere_load_and_mass(wp.tid(), c, velocity, angular_velocity)


@wp.kernel(enable_backward=False)
def record_velocity_changes(c: SphereCoupling, velocity: wp.array(dtype=wp.vec3d),
                            angular_velocity: wp.array(dtype=wp.vec3d)):
    """sphere_velocity_record for every sphere. Launch dim: S."""
    sphere_velocity_record(wp.tid(), c, velocity, angular_velocity)
