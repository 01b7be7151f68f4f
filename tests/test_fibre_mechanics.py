"""Fibre joints without fluid (METHOD.md §4, §7.5): the constraint solve, bending, stiff welds, drift."""

import numpy as np
import pytest

from warpfibre.core.fibres import (
    ChainState,
    advance_chains,
    build_fibres,
    joint_angles,
    joint_gaps,
    orientation_errors,
    quat_rotate,
)
from warpfibre.setup.layout import straight_chain

A, RHO = 6.0, 3.0
MASS = RHO * 4 / 3 * np.pi * A ** 3
INERTIA = 0.4 * MASS * A ** 2


def make(chains, joint_type="flexible", gamma=0.0, rod=1.2 * A, velocity=None, omega=None):
    fibres = build_fibres(chains, [joint_type] * len(chains), [gamma] * len(chains), [rod] * len(chains))
    x = np.concatenate([c for c, _ in chains])
    n = len(x)
    state = ChainState(position=x.copy(), velocity=np.zeros((n, 3)) if velocity is None else velocity,
                       angular_velocity=np.zeros((n, 3)) if omega is None else omega,
                       orientation=np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)))
    return fibres, state, np.full(n, MASS), np.tile(np.eye(3) * INERTIA, (n, 1, 1))


def momenta(state, mass, inertia):
    linear = (mass[:, None] * state.velocity).sum(0)
    angular = (np.cross(state.position, mass[:, None] * state.velocity)
               + (inertia @ state.angular_velocity[..., None])[..., 0]).sum(0)
    return linear, angular


def test_axial_pull_of_a_doublet():
    """F on sphere 1 only: the joint force on sphere 1 is -F/2 and both spheres accelerate at F/(2M)."""
    fibres, state, mass, inertia = make([straight_chain([0, 0, 0], [1, 0, 0], 2, 1.2 * A)])
    force = np.zeros((2, 3))
    force[0] = [1e-3, 0, 0]
    result = advance_chains(fibres, state, force, np.zeros((2, 3)), mass, inertia, projection=False)
    assert result.joint_force[0, 0] == pytest.approx([-0.5e-3, 0, 0], abs=1e-12)
    assert state.velocity == pytest.approx(np.tile([1e-3 / (2 * MASS), 0, 0], (2, 1)), rel=1e-10)


@pytest.mark.parametrize("substeps", [1, 3])
def test_free_chain_under_random_forces_keeps_joints_and_conserves_momenta(substeps):
    """Six-sphere flexible chain, random forces and torques summing to zero: joints stay closed (|g| < 1e-8 a)
    and total linear and angular momentum stay what the loads give (zero net load: constant), with the position
    projection after every sub-step, one or three of them per lattice step.
    The projection moves spheres by the (tiny) joint drift, which changes the angular momentum at the 1e-8 level.
    (With sub-steps the spheres move within the step, so the loads' torque about the origin, zeroed at the step's
    start, is not zero throughout: the angular momentum is checked at one sub-step.)"""
    rng = np.random.default_rng(0)
    fibres, state, mass, inertia = make([straight_chain([0, 0, 0], [1, 0.3, 0.1], 6, 1.2 * A)])
    p0, l0 = momenta(state, mass, inertia)
    for _ in range(2000):
        force = rng.normal(0, 1e-2, (6, 3))
        force -= force.mean(0)
        torque = rng.normal(0, 1e-1, (6, 3))
        torque -= torque.mean(0)
        torque -= np.cross(state.position, force).sum(0) / 6  # zero net torque about the origin
        advance_chains(fibres, state, force, torque, mass, inertia, substeps=substeps)
    p1, l1 = momenta(state, mass, inertia)
    assert np.abs(joint_gaps(fibres, state.position, state.orientation)).max() < 1e-8 * A
    assert np.abs(p1 - p0).max() < 1e-12
    scale = np.abs(np.cross(state.position, mass[:, None] * state.velocity)).sum() + np.abs(
        INERTIA * state.angular_velocity).sum()
    assert substeps > 1 or np.abs(l1 - l0).max() < 1e-7 * scale
    assert np.nanmax(joint_angles(fibres, state.orientation)) > 0.05  # it did bend


def test_bent_doublet_oscillates_at_the_bending_frequency():
    """A doublet bent by 0.1 rad with stiffness gamma oscillates at omega_b = sqrt(2 gamma / I) (METHOD.md §8: the
    spheres counter-rotate about fixed centres while the massless joint slides sideways, so the bend angle has
    inertia I/2) and conserves bending + kinetic energy (symplectic sub-steps, Baumgarte drift control). The
    position projection, off here, closes joints to round-off at the price of a slight dissipation (0.3 % over
    twelve periods at four sub-steps)."""
    gamma = 50.0
    chain = straight_chain([0, 0, 0], [1, 0, 0], 2, 1.2 * A, bend_angle=0.1, bend_axis=[0, 0, 1])
    fibres, state, mass, inertia = make([chain], "bending", gamma)
    signed, energies = [], []
    for _ in range(1500):
        result = advance_chains(fibres, state, np.zeros((2, 3)), np.zeros((2, 3)), mass, inertia, substeps=4,
                                projection=False)
        e1 = quat_rotate(state.orientation[0], fibres.b_plus0[0])
        e2 = -quat_rotate(state.orientation[1], fibres.b_minus0[1])
        signed.append(np.cross(e1, e2)[2] / (1.2 * A) ** 2)
        kinetic = 0.5 * (mass[:, None] * state.velocity ** 2).sum() + 0.5 * INERTIA * (
            state.angular_velocity ** 2).sum()
        energies.append(kinetic + result.bending_energy[0])
    crossings = np.nonzero(np.diff(np.sign(signed)) > 0)[0]
    period = np.diff(crossings).mean()
    assert period == pytest.approx(2 * np.pi / np.sqrt(2 * gamma / INERTIA), rel=0.02)
    energies = np.array(energies)
    # symplectic Euler: a bounded O(omega dt) energy oscillation, no drift
    assert np.abs(energies - energies[0]).max() < 0.015 * energies[0]
    at_same_phase = energies[crossings]  # every upward zero crossing of the bend angle, twelve periods
    assert np.ptp(at_same_phase) < 1e-3 * at_same_phase[0]
    assert np.abs(joint_gaps(fibres, state.position, state.orientation)).max() < 1e-6 * A


def test_stiff_fibre_moves_as_one_rigid_body():
    """Welded joints: under random loads the fibre's shape is frozen (joint gaps and orientation errors ~ 0, bend
    angles constant) and its centre of mass moves with the net force."""
    rng = np.random.default_rng(1)
    chain = straight_chain([0, 0, 0], [1, 0, 0], 4, 1.2 * A, bend_angle=0.2, bend_axis=[0, 1, 0])
    fibres, state, mass, inertia = make([chain], "stiff")
    psi0 = joint_angles(fibres, state.orientation).copy()
    shape0 = state.position - state.position.mean(0)
    com0 = state.position.mean(0)
    net = np.zeros(3)
    for _ in range(500):
        force = rng.normal(0, 1e-2, (4, 3))
        torque = rng.normal(0, 1e-1, (4, 3))
        net += force.sum(0)
        advance_chains(fibres, state, force, torque, mass, inertia)
    assert np.abs(joint_angles(fibres, state.orientation) - psi0).max() < 1e-8
    assert np.abs(orientation_errors(fibres, state.orientation)).max() < 1e-8
    shape1 = state.position - state.position.mean(0)
    assert np.linalg.norm(shape1, axis=1) == pytest.approx(np.linalg.norm(shape0, axis=1), abs=1e-8)
    # centre of mass: Newton for the assembly, semi-implicit Euler over unit steps
    assert np.linalg.norm((mass[:, None] * state.velocity).sum(0) - net) < 1e-10
    assert np.all(np.isfinite(state.position)) and not np.allclose(state.position.mean(0), com0)


def test_rods_follow_the_sphere_orientation():
    chain = straight_chain([0, 0, 0], [1, 0, 0], 2, 7.2)
    fibres, state, *_ = make([chain])
    q = np.array([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])  # 90 degrees about z
    assert quat_rotate(q, fibres.b_plus0[0]) == pytest.approx([0, 7.2, 0], abs=1e-12)
