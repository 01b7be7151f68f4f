"""Statistics of homogeneous isotropic turbulence in the periodic box (METHOD.md §6.3, §6.4), host side.

NumPy only: these functions reduce a velocity field copied from the device every K steps (or a synthetic one), in
float64 whatever the input precision (METHOD.md §8, item 12). Lattice units throughout: node spacing 1, so a box of
n nodes per side has length L = n, and Fourier mode number m along an axis has the wavenumber k = 2 pi m / L in
radians per lattice spacing.

Conventions (METHOD.md §6.4):
    u_hat(m) = FFT(u)(m) / N^3 with N^3 the node count, so that sum over modes |u_hat|^2 = <u.u> (Parseval);
    E(kappa) = 1/2 sum of |u_hat(m)|^2 over the shell kappa - 1/2 < |m| <= kappa + 1/2, with kappa = 0, 1, 2, ...
    in units of 2 pi / L; the wavenumber of shell kappa is k = 2 pi kappa / L radians per lattice spacing;
    u' is the rms of ONE velocity component and k = 3/2 u'^2 (METHOD.md §6.3).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

#: TRT magic parameter the tau_minus of target_parameters is quoted for (METHOD.md §6.3 table).
DEFAULT_MAGIC = 3.0 / 16.0


def _as_velocity(velocity: np.ndarray) -> np.ndarray:
    """The velocity as float64 (nx, ny, nz, 3); refuses any other shape."""
    u = np.asarray(velocity, dtype=np.float64)
    if u.ndim != 4 or u.shape[-1] != 3:
        raise ValueError(f"velocity must be shaped (nx, ny, nz, 3); got {u.shape}")
    return u


def _cube_side(shape: tuple[int, ...], what: str) -> int:
    """The side n of a cubic (n, n, n) grid; the spectrum's shells need a single box length."""
    n = shape[0]
    if tuple(shape) != (n, n, n):
        raise ValueError(f"{what} needs a cubic box (n, n, n); got {tuple(shape)}")
    return n


def _mode_numbers(shape: tuple[int, int, int]) -> list[np.ndarray]:
    """Integer Fourier mode numbers m in [-n/2, n/2) along each axis, shaped to broadcast over the grid."""
    return [np.fft.fftfreq(n, d=1.0 / n).reshape([n if axis == i else 1 for i in range(3)])
            for axis, n in enumerate(shape)]


def _derivative_wavenumbers(shape: tuple[int, int, int]) -> list[np.ndarray]:
    """Wavenumbers 2 pi m / n (radians per lattice spacing) for first derivatives, broadcastable over the grid.

    The Nyquist mode m = -n/2 of an even axis is (-1)^x on the nodes: its sine partner vanishes there, so its
    derivative is not defined by the samples. It is set to zero, the usual choice that keeps derivatives of a real
    field real.
    """
    wavenumbers = []
    for n, m in zip(shape, _mode_numbers(shape), strict=True):
        k = 2.0 * np.pi * m / n
        if n % 2 == 0:
            k[m == -n // 2] = 0.0
        wavenumbers.append(k)
    return wavenumbers


def energy_spectrum(velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shell-summed kinetic-energy spectrum of a periodic velocity field (METHOD.md §6.4).

    Every Fourier mode is counted in exactly one shell (|m|^2 is an integer, so |m| never sits on a half-integer
    shell edge), hence sum(E) = 1/2 <u.u> exactly, the mean flow included (it is shell 0). Shells above n/2 reach
    into the corners of the cube and are incomplete; they hold only the aliased tail of a resolved field.

    Args:
        velocity: (n, n, n, 3) velocity on a cubic periodic lattice of spacing 1 (lattice units).

    Returns:
        (kappa, E): kappa, (K,) int, the shell index 0, 1, ..., round(sqrt(3) n / 2), in units of 2 pi / L, i.e.
        the shell wavenumber is 2 pi kappa / n radians per lattice spacing; E, (K,) float64, the energy per unit
        mass in each shell (lattice velocity squared). E[0] is the energy of the mean flow; plot from kappa = 1.
    """
    u = _as_velocity(velocity)
    n = _cube_side(u.shape[:3], "energy_spectrum")
    u_hat = np.fft.fftn(u, axes=(0, 1, 2)) / n ** 3
    mode_energy = 0.5 * np.sum(u_hat.real ** 2 + u_hat.imag ** 2, axis=-1)
    mx, my, mz = _mode_numbers(u.shape[:3])
    shell = np.rint(np.sqrt(mx ** 2 + my ** 2 + mz ** 2)).astype(np.intp)
    spectrum = np.bincount(shell.ravel(), weights=mode_energy.ravel())
    return np.arange(spectrum.size), spectrum


def dissipation_from_spectrum(kappa: np.ndarray, spectrum: np.ndarray, viscosity: float, box_length: float) -> float:
    """Dissipation rate eps = 2 nu sum k^2 E(k), k = 2 pi kappa / L (METHOD.md §6.4).

    This weights a whole shell with its centre kappa^2, while each mode in it dissipates with its own |m|^2. The
    shell sum is exact only when the energy sits on integer |m| (axis-aligned modes); at low kappa it can be far off
    (the modes (1, 1, 0) of a Taylor-Green vortex have |m| = sqrt 2, fall in shell 1 and are counted with half their
    dissipation). For a broadband spectrum whose dissipation lies at kappa >> 1 the bias is small;
    dissipation_from_gradients is exact.

    Args:
        kappa: (K,) shell index in units of 2 pi / L, as energy_spectrum returns it.
        spectrum: (K,) shell energy E(kappa) per unit mass.
        viscosity: kinematic viscosity nu (lattice units).
        box_length: side L of the periodic box (lattice spacings).

    Returns:
        eps, energy dissipated per unit mass and time step (lattice units).
    """
    k = 2.0 * np.pi * np.asarray(kappa, dtype=np.float64) / box_length
    return float(2.0 * viscosity * np.sum(k * k * np.asarray(spectrum, dtype=np.float64)))


def _strain_square_spectral(u: np.ndarray) -> float:
    """<S_ij S_ij> from spectral derivatives, summed in Fourier space by Parseval (no inverse transforms)."""
    u_hat = np.fft.fftn(u, axes=(0, 1, 2)) / u[..., 0].size
    k = _derivative_wavenumbers(u.shape[:3])
    total = 0.0
    for i in range(3):
        for j in range(i, 3):
            # S_hat_ij = i/2 (k_j u_hat_i + k_i u_hat_j); the off-diagonal pairs appear twice in S_ij S_ij
            strain_hat = 0.5 * (k[j] * u_hat[..., i] + k[i] * u_hat[..., j])
            total += (1.0 if i == j else 2.0) * np.sum(strain_hat.real ** 2 + strain_hat.imag ** 2)
    return float(total)


def _strain_square_central(u: np.ndarray) -> float:
    """<S_ij S_ij> from second-order central differences on the periodic lattice."""

    def derivative(f: np.ndarray, axis: int) -> np.ndarray:
        return 0.5 * (np.roll(f, -1, axis=axis) - np.roll(f, 1, axis=axis))

    gradient = [[derivative(u[..., i], j) for j in range(3)] for i in range(3)]  # gradient[i][j] = d u_i / d x_j
    total = 0.0
    for i in range(3):
        for j in range(i, 3):
            strain = 0.5 * (gradient[i][j] + gradient[j][i])
            total += (1.0 if i == j else 2.0) * np.mean(strain * strain)
    return float(total)


def dissipation_from_gradients(velocity: np.ndarray, viscosity: float, method: str = "spectral") -> float:
    """Dissipation rate eps = 2 nu <S_ij S_ij>, S_ij = (d_j u_i + d_i u_j)/2, averaged over all nodes (METHOD.md §6.4).

    'spectral' (default) differentiates in Fourier space: exact for the trigonometric interpolant of a periodic
    field, so it equals nu sum over modes |k|^2 |u_hat|^2 for a solenoidal field, with no shell binning. 'central'
    uses (u(x+1) - u(x-1))/2, the cross-check METHOD.md §6.4 names; it sees a mode of wavenumber k with the factor
    (sin k / k)^2, so it reads low for under-resolved fields.

    Args:
        velocity: (nx, ny, nz, 3) velocity on a periodic lattice of spacing 1 (need not be cubic).
        viscosity: kinematic viscosity nu (lattice units).
        method: 'spectral' or 'central'.

    Returns:
        eps, energy dissipated per unit mass and time step (lattice units).
    """
    u = _as_velocity(velocity)
    if method == "spectral":
        strain_square = _strain_square_spectral(u)
    elif method == "central":
        strain_square = _strain_square_central(u)
    else:
        raise ValueError(f"method must be 'spectral' or 'central'; got {method!r}")
    return 2.0 * viscosity * strain_square


def random_solenoidal_field(shape: tuple[int, int, int] | int, rms: float, peak_wavenumber: float,
                            seed: int | None = None) -> np.ndarray:
    """A random divergence-free periodic velocity field with the spectrum E(k) ~ k^4 exp(-2 (k / k_p)^2).

    Gaussian white noise is filtered in Fourier space to the mode amplitude |u_hat(m)|^2 ~ E(|m|) / (4 pi |m|^2),
    projected onto the plane normal to m (so the spectral divergence vanishes to round-off), and truncated to
    0 < |m| < n/2: that removes the mean and the Nyquist planes, whose projection would break the Hermitian symmetry
    of a real field. The spectrum peaks at k = k_p (dE/dk = 0 there). The central-difference divergence is not zero;
    it is of order (k / 2)^2 of the velocity gradient, as for any smooth field.

    Args:
        shape: n or (n, n, n), the cubic periodic box.
        rms: u', the rms of ONE velocity component (METHOD.md §6.3): the field is scaled so that
            sqrt(<u.u> / 3) = rms exactly. The components differ from it by the sampling scatter only.
        peak_wavenumber: kappa_p, where E peaks, in units of 2 pi / L (1 <= kappa_p < n/2 to be resolved).
        seed: seed of numpy.random.default_rng; the same seed gives the same field.

    Returns:
        (n, n, n, 3) float64 velocity with zero mean (lattice units).
    """
    shape = (shape,) * 3 if isinstance(shape, int) else tuple(shape)
    n = _cube_side(shape, "random_solenoidal_field")
    if rms <= 0.0 or peak_wavenumber <= 0.0:
        raise ValueError(f"rms and peak_wavenumber must be positive; got {rms}, {peak_wavenumber}")
    rng = np.random.default_rng(seed)
    u_hat = np.fft.fftn(rng.standard_normal(shape + (3,)), axes=(0, 1, 2))
    m = _mode_numbers(shape)
    radius2 = m[0] ** 2 + m[1] ** 2 + m[2] ** 2
    radius = np.sqrt(radius2)
    kept = (radius2 > 0) & (radius < 0.5 * n)
    if not kept.any():
        raise ValueError(f"a {n}^3 box has no mode with 0 < |m| < n/2")
    # white noise has a flat mode spectrum; |m| exp(-(|m|/k_p)^2) squared gives E ~ 4 pi |m|^2 * |m|^2 exp(-2 ...)
    amplitude = np.where(kept, radius * np.exp(-radius2 / peak_wavenumber ** 2), 0.0)
    u_hat *= amplitude[..., None]
    along = (m[0] * u_hat[..., 0] + m[1] * u_hat[..., 1] + m[2] * u_hat[..., 2]) / np.where(kept, radius2, 1.0)
    for i in range(3):
        u_hat[..., i] -= m[i] * along
    u = np.fft.ifftn(u_hat, axes=(0, 1, 2)).real
    u -= u.mean(axis=(0, 1, 2))  # already zero to round-off: shell 0 was removed
    u *= rms / math.sqrt(np.mean(np.sum(u * u, axis=-1)) / 3.0)
    return u


@dataclass(frozen=True)
class TurbulenceStatistics:
    """One-point statistics of a velocity field (lattice units; METHOD.md §6.3 definitions).

    Attributes:
        mean_velocity: (3,) the volume-averaged velocity; all other numbers are of the fluctuation u - mean.
        component_rms: (3,) rms of each fluctuating component.
        rms_velocity: u' = sqrt(<u.u> / 3), the rms of one component.
        kinetic_energy: k = 3/2 u'^2 per unit mass.
        dissipation: eps = 2 nu <S:S> from spectral derivatives (dissipation_from_gradients), no shell binning.
        kolmogorov_length: eta = (nu^3 / eps)^(1/4).
        kolmogorov_time: tau_eta = (nu / eps)^(1/2).
        resolution: k_max eta = pi eta, the lattice Nyquist wavenumber times eta (> 1 means well resolved).
        taylor_microscale: lambda = sqrt(15 nu u'^2 / eps).
        reynolds_lambda: Re_lambda = u' lambda / nu.
        integral_scale: l = u'^3 / eps, the estimate METHOD.md §6.3 uses.
        eddy_turnover_time: T_L = l / u'.
        isotropy_ratio: max / min of component_rms (1 for an isotropic field).
    """

    mean_velocity: tuple[float, float, float]
    component_rms: tuple[float, float, float]
    rms_velocity: float
    kinetic_energy: float
    dissipation: float
    kolmogorov_length: float
    kolmogorov_time: float
    resolution: float
    taylor_microscale: float
    reynolds_lambda: float
    integral_scale: float
    eddy_turnover_time: float
    isotropy_ratio: float

    def to_dict(self) -> dict:
        return asdict(self)


def turbulence_statistics(velocity: np.ndarray, viscosity: float) -> TurbulenceStatistics:
    """u', k, eps, the Kolmogorov and Taylor scales, Re_lambda, l and the isotropy of a velocity field.

    A field without gradients (eps = 0) gives infinite or NaN scales rather than an error, so a diagnostic taken at
    rest does not stop a run.

    Args:
        velocity: (nx, ny, nz, 3) velocity on a periodic lattice of spacing 1 (lattice units).
        viscosity: kinematic viscosity nu (lattice units).

    Returns:
        The statistics, see TurbulenceStatistics.
    """
    u = _as_velocity(velocity)
    mean = u.mean(axis=(0, 1, 2))
    fluctuation = u - mean
    component_rms = np.sqrt(np.mean(fluctuation ** 2, axis=(0, 1, 2)))
    u_rms = math.sqrt(np.mean(component_rms ** 2))
    eps = dissipation_from_gradients(u, viscosity, "spectral")  # the mean has no gradient
    nu = viscosity
    with np.errstate(divide="ignore", invalid="ignore"):
        eps64 = np.float64(eps)
        eta = float((nu ** 3 / eps64) ** 0.25)
        taylor = float(np.sqrt(15.0 * nu * u_rms ** 2 / eps64))
        integral = float(u_rms ** 3 / eps64)
        isotropy = float(component_rms.max() / component_rms.min())
        return TurbulenceStatistics(
            mean_velocity=tuple(float(v) for v in mean),
            component_rms=tuple(float(v) for v in component_rms),
            rms_velocity=u_rms,
            kinetic_energy=1.5 * u_rms ** 2,
            dissipation=eps,
            kolmogorov_length=eta,
            kolmogorov_time=float(np.sqrt(nu / eps64)),
            resolution=math.pi * eta,
            taylor_microscale=taylor,
            reynolds_lambda=u_rms * taylor / nu,
            integral_scale=integral,
            eddy_turnover_time=float(integral / u_rms) if u_rms > 0.0 else math.inf,
            isotropy_ratio=isotropy,
        )


@dataclass(frozen=True)
class TargetParameters:
    """Lattice parameters of a turbulence run with prescribed a / eta_K and Re_rms (METHOD.md §6.3, lattice units).

    Attributes:
        radius: sphere radius a.
        rms_velocity: u', the rms of one velocity component.
        viscosity: nu = u' a / Re_rms.
        tau: even relaxation time tau+ = 3 nu + 1/2.
        tau_minus: odd relaxation time 1/2 + Lambda / (tau+ - 1/2) at the TRT magic parameter Lambda.
        kolmogorov_length: eta = a / (a / eta).
        dissipation: eps = nu^3 / eta^4.
        forcing_coefficient: A = eps / (3 u'^2), linear forcing (RM or CB, METHOD.md §6.1, §6.2).
        integral_scale: l = u'^3 / eps.
        eddy_turnover_time: T_L = l / u'.
        kolmogorov_time: tau_eta = (nu / eps)^(1/2).
        kolmogorov_velocity: u_eta = (nu eps)^(1/4).
        taylor_microscale: lambda = sqrt(15 nu u'^2 / eps).
        reynolds_lambda: Re_lambda = u' lambda / nu = sqrt(15 Re_rms l / a).
        resolution: k_max eta = pi eta.
        mach_rms: |u|_rms / c_s = sqrt(3) u' / (1 / sqrt 3) = 3 u'.
    """

    radius: float
    rms_velocity: float
    viscosity: float
    tau: float
    tau_minus: float
    kolmogorov_length: float
    dissipation: float
    forcing_coefficient: float
    integral_scale: float
    eddy_turnover_time: float
    kolmogorov_time: float
    kolmogorov_velocity: float
    taylor_microscale: float
    reynolds_lambda: float
    resolution: float
    mach_rms: float

    def to_dict(self) -> dict:
        return asdict(self)


def target_parameters(radius_over_eta: float, reynolds_rms: float, radius: float, u_rms: float,
                      magic: float = DEFAULT_MAGIC) -> TargetParameters:
    """Lattice numbers that give a / eta_K and Re_rms = u' a / nu at the chosen a and u' (METHOD.md §6.3).

    The paper's a / eta = 8.1, Re_rms = 25, a = 6 with u' = 0.02 give nu = 0.0048, tau = 0.5144, eps = 3.67e-7,
    A = 3.06e-4, l = 21.8, T_L = 1089, Re_lambda = 36.9.

    Args:
        radius_over_eta: a / eta_K.
        reynolds_rms: Re_rms = u' a / nu, with u' the rms of one velocity component.
        radius: sphere radius a (lattice spacings).
        u_rms: u', the rms of one velocity component (lattice units); it sets the Mach number and the run time.
        magic: TRT parameter Lambda for tau_minus.

    Returns:
        The parameters, see TargetParameters.
    """
    for name, value in (("radius_over_eta", radius_over_eta), ("reynolds_rms", reynolds_rms), ("radius", radius),
                        ("u_rms", u_rms)):
        if not value > 0.0:
            raise ValueError(f"{name} must be positive; got {value}")
    nu = u_rms * radius / reynolds_rms
    tau = 3.0 * nu + 0.5
    eta = radius / radius_over_eta
    eps = nu ** 3 / eta ** 4
    integral = u_rms ** 3 / eps
    taylor = math.sqrt(15.0 * nu * u_rms ** 2 / eps)
    return TargetParameters(
        radius=radius,
        rms_velocity=u_rms,
        viscosity=nu,
        tau=tau,
        tau_minus=0.5 + magic / (tau - 0.5),
        kolmogorov_length=eta,
        dissipation=eps,
        # stationary linear forcing: the injected 2 A k with k = 3/2 u'^2 balances eps
        forcing_coefficient=eps / (3.0 * u_rms ** 2),
        integral_scale=integral,
        eddy_turnover_time=integral / u_rms,
        kolmogorov_time=math.sqrt(nu / eps),
        kolmogorov_velocity=(nu * eps) ** 0.25,
        taylor_microscale=taylor,
        reynolds_lambda=u_rms * taylor / nu,
        resolution=math.pi * eta,
        mach_rms=3.0 * u_rms,
    )


def remove_acoustic_part(velocity: np.ndarray, density: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The velocity without its longitudinal (compressive) part and the density that an incompressible flow with
    that velocity carries: the fields of a lattice fluid without sound waves (lattice units, periodic box).

    Linear forcing amplifies every Fourier mode of u, the longitudinal ones, which are sound waves, included;
    those are damped only by the bulk viscosity (2/3) nu, so in a forced box the lowest ones grow at about A
    (METHOD.md §6; docs/VALIDATION.md). Projecting them out every few large-eddy times keeps them at the level the
    turbulence radiates. The mean velocity is kept; the density becomes its mean plus 3 p, with p the
    incompressible pressure of the projected velocity, grad^2 p = -d_i d_j (u_i u_j), so no new sound wave is
    launched.

    Args:
        velocity: (nx, ny, nz, 3); density: (nx, ny, nz).

    Returns:
        (velocity, density), float64, the same shapes.
    """
    u = _as_velocity(velocity)
    rho = np.asarray(density, dtype=np.float64)
    shape = u.shape[:3]
    axes = (0, 1, 2)
    k = [2.0 * np.pi * np.fft.fftfreq(n) for n in shape[:2]] + [2.0 * np.pi * np.fft.rfftfreq(shape[2])]
    kx, ky, kz = np.meshgrid(*k, indexing="ij")
    kk = [kx, ky, kz]
    k2 = kx ** 2 + ky ** 2 + kz ** 2
    k2[0, 0, 0] = 1.0  # the mean mode has no longitudinal part
    u_hat = [np.fft.rfftn(u[..., i], axes=axes) for i in range(3)]
    along = sum(kk[i] * u_hat[i] for i in range(3)) / k2
    projected = np.stack([np.fft.irfftn(u_hat[i] - kk[i] * along, s=shape, axes=axes) for i in range(3)], axis=-1)
    # incompressible pressure: -k^2 p_hat = k_i k_j (u_i u_j)_hat, the symmetric sum over its six distinct terms
    source = np.zeros_like(u_hat[0])
    for i in range(3):
        for j in range(i, 3):
            weight = 1.0 if i == j else 2.0
            source += (weight * kk[i] * kk[j]) * np.fft.rfftn(projected[..., i] * projected[..., j], axes=axes)
    p_hat = -source / k2
    p_hat[0, 0, 0] = 0.0
    pressure = np.fft.irfftn(p_hat, s=shape, axes=axes)
    return projected, rho.mean() + 3.0 * pressure
