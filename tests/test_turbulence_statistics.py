"""Turbulence statistics (METHOD.md §6.3, §6.4) against exact values: Parseval, single modes, Taylor-Green, the table.

Host-side NumPy only; no Warp device is used.
"""

import math

import numpy as np
import pytest

from warpfibre.core import turbulence

#: a / eta_K, Re_rms and a of the paper (METHOD.md §0, §6.3).
RADIUS_OVER_ETA, REYNOLDS_RMS, RADIUS = 8.1, 25.0, 6.0


def grid(n):
    """Node coordinates x, y, z of an n^3 box, each (n, n, n)."""
    return np.meshgrid(*(np.arange(n, dtype=np.float64),) * 3, indexing="ij")


def fourier_mode(n, mode, amplitude, phase=0.3):
    """u = amplitude e cos(2 pi m.x / n + phase) with e a unit vector normal to m, (n, n, n, 3)."""
    x = np.stack(grid(n), axis=-1)
    m = np.asarray(mode, dtype=np.float64)
    e = np.cross(m, [0.3, -0.7, 0.2])
    e /= np.linalg.norm(e)
    return amplitude * np.cos(2 * np.pi * (x @ m) / n + phase)[..., None] * e


def taylor_green(n, amplitude, wavenumber=1):
    """2-D Taylor-Green vortex (METHOD.md §7.3) at t = 0, uniform in z, (n, n, n, 3); k = 2 pi wavenumber / n."""
    x, y, _ = grid(n)
    k = 2 * np.pi * wavenumber / n
    u = np.zeros((n, n, n, 3))
    u[..., 0] = -amplitude * np.cos(k * x) * np.sin(k * y)
    u[..., 1] = amplitude * np.sin(k * x) * np.cos(k * y)
    return u, k


def spectral_divergence(u):
    """d_j u_j by FFT, (n, n, n); independent of the module's derivative code."""
    n = u.shape[0]
    k = 2 * np.pi * np.fft.fftfreq(n)
    u_hat = np.fft.fftn(u, axes=(0, 1, 2))
    div_hat = 1j * (k[:, None, None] * u_hat[..., 0] + k[None, :, None] * u_hat[..., 1]
                    + k[None, None, :] * u_hat[..., 2])
    return np.fft.ifftn(div_hat).real


# ---------------------------------------------------------------- spectrum


@pytest.mark.parametrize("n", [16, 15])
def test_parseval_random_field(n):
    """sum E = 1/2 <u.u> to 1e-12 for white noise with a mean flow (even and odd n: every mode in one shell)."""
    rng = np.random.default_rng(7)
    u = rng.normal(0.0, 0.03, (n, n, n, 3)) + np.array([0.01, -0.02, 0.005])
    kappa, spectrum = turbulence.energy_spectrum(u)
    assert np.array_equal(kappa, np.arange(kappa.size))
    assert kappa[-1] == round(math.sqrt(3) * (n // 2))  # the cube's corner mode closes the spectrum
    assert abs(spectrum.sum() / (0.5 * np.mean(np.sum(u * u, axis=-1))) - 1) < 1e-12
    # shell 0 is exactly the energy of the mean flow
    assert abs(spectrum[0] / (0.5 * np.sum(u.mean(axis=(0, 1, 2)) ** 2)) - 1) < 1e-12


@pytest.mark.parametrize("mode, shell", [((1, 0, 0), 1), ((1, 1, 0), 1), ((1, 1, 1), 2), ((1, 1, 2), 2),
                                         ((1, 2, 2), 3), ((2, 2, 2), 3), ((3, 4, 0), 5), ((0, 0, -5), 5),
                                         ((-4, 5, 3), 7)])
def test_single_mode_lands_in_its_shell(mode, shell):
    """U cos(k.x) puts U^2/4 into the shell kappa - 1/2 < |m| <= kappa + 1/2 (to 1e-12) and nothing elsewhere."""
    n, amplitude = 16, 0.02
    _, spectrum = turbulence.energy_spectrum(fourier_mode(n, mode, amplitude))
    assert abs(spectrum[shell] / (amplitude ** 2 / 4) - 1) < 1e-12
    others = np.delete(spectrum, shell)
    assert np.abs(others).max() < 1e-14 * amplitude ** 2


def test_spectrum_refuses_non_cubic_and_bad_shapes():
    with pytest.raises(ValueError, match="cubic"):
        turbulence.energy_spectrum(np.zeros((8, 8, 4, 3)))
    with pytest.raises(ValueError, match="shaped"):
        turbulence.energy_spectrum(np.zeros((8, 8, 8)))


# ---------------------------------------------------------------- dissipation


@pytest.mark.parametrize("wavenumber, shell_over_mode", [(1, 1 / 2), (2, 9 / 8)])
def test_taylor_green_dissipation(wavenumber, shell_over_mode):
    """Taylor-Green: 2 nu <S:S> = nu U^2 k^2 exactly (spectral, 1e-12); central differences see (sin k / k)^2.

    Its modes (w, w, 0) have |m| = w sqrt 2, so the shell sum counts them with kappa^2 instead of 2 w^2: exactly
    1/2 of the dissipation for w = 1 (shell 1) and 9/8 for w = 2 (shell 3). This is the binning bias of
    METHOD.md §6.4's eps = 2 nu sum kappa^2 E.
    """
    n, amplitude, nu = 32, 0.01, 0.02
    u, k = taylor_green(n, amplitude, wavenumber)
    exact = nu * amplitude ** 2 * k ** 2
    assert abs(turbulence.dissipation_from_gradients(u, nu) / exact - 1) < 1e-12
    central = turbulence.dissipation_from_gradients(u, nu, method="central")
    assert abs(central / (exact * (math.sin(k) / k) ** 2) - 1) < 1e-12
    kappa, spectrum = turbulence.energy_spectrum(u)
    assert abs(spectrum.sum() / (amplitude ** 2 / 4) - 1) < 1e-12
    shell_sum = turbulence.dissipation_from_spectrum(kappa, spectrum, nu, n)
    assert abs(shell_sum / exact - shell_over_mode) < 1e-12


def test_axis_modes_spectral_equals_gradient_dissipation():
    """Shear waves along the axes (integer |m|): shell sum = spectral gradients = nu sum A^2 k^2 / 2, to 1e-12.

    Central differences give nu sum A^2 sin^2 k / 2 (1e-12). A uniform flow added on top changes neither (Galilean
    invariance); the gradient form also holds in a non-cubic box.
    """
    n, nu = 24, 0.005
    x, y, z = grid(n)
    waves = [(0, 0.02, y, 2), (1, 0.01, z, 3), (2, 0.015, x, 1)]  # (component, amplitude, coordinate, mode)
    u = np.zeros((n, n, n, 3))
    for component, amplitude, coordinate, mode in waves:
        u[..., component] = amplitude * np.sin(2 * np.pi * mode * coordinate / n + 0.4 * mode)
    exact = sum(nu * a ** 2 * (2 * np.pi * m / n) ** 2 / 2 for _, a, _, m in waves)
    u += np.array([0.03, -0.01, 0.02])
    kappa, spectrum = turbulence.energy_spectrum(u)
    assert abs(turbulence.dissipation_from_spectrum(kappa, spectrum, nu, n) / exact - 1) < 1e-12
    assert abs(turbulence.dissipation_from_gradients(u, nu) / exact - 1) < 1e-12
    # central differences: each wave seen with (sin k / k)^2; all strain here is off-diagonal
    central = sum(nu * a ** 2 * math.sin(2 * np.pi * m / n) ** 2 / 2 for _, a, _, m in waves)
    assert abs(turbulence.dissipation_from_gradients(u, nu, method="central") / central - 1) < 1e-12
    # one shear wave u_x = A sin(2 pi y / ny) in a (5, 20, 3) box
    shape, amplitude = (5, 20, 3), 0.02
    v = np.zeros(shape + (3,))
    v[..., 0] = amplitude * np.sin(2 * np.pi * np.arange(shape[1]) / shape[1])[None, :, None]
    k = 2 * np.pi / shape[1]
    assert abs(turbulence.dissipation_from_gradients(v, nu) / (nu * amplitude ** 2 * k ** 2 / 2) - 1) < 1e-12
    with pytest.raises(ValueError, match="method"):
        turbulence.dissipation_from_gradients(v, nu, method="upwind")


def test_nyquist_mode_has_no_gradient():
    """u_y = (-1)^x: its sine partner vanishes on the nodes, so both derivative forms give eps = 0 (< 1e-25)."""
    n = 16
    x, _, _ = grid(n)
    u = np.zeros((n, n, n, 3))
    u[..., 1] = 0.01 * (-1.0) ** x
    for method in ("spectral", "central"):
        assert turbulence.dissipation_from_gradients(u, 0.01, method=method) < 1e-25


def test_broadband_shell_sum_close_to_exact():
    """Synthetic 32^3 field peaking at kappa = 4: the shell sum is within 4 % of the exact spectral eps.

    It reads low (binning puts each mode at its shell centre; about 2.4 % at this spectrum), never high by more
    than round-off: a sign or factor error in either estimate breaks this.
    """
    n, nu = 32, 0.01
    u = turbulence.random_solenoidal_field(n, 0.02, 4, seed=3)
    kappa, spectrum = turbulence.energy_spectrum(u)
    ratio = turbulence.dissipation_from_spectrum(kappa, spectrum, nu, n) / turbulence.dissipation_from_gradients(u, nu)
    assert 0.96 < ratio < 1.0


# ---------------------------------------------------------------- synthetic field


@pytest.mark.parametrize("n, peak", [(32, 4), (16, 2)])
def test_synthetic_field_is_solenoidal_zero_mean_with_rms(n, peak):
    """Spectral divergence / rms gradient < 1e-12, |mean| < 1e-14 u', sqrt(<u.u>/3) = u' to 1e-12, float64."""
    rms = 0.02
    u = turbulence.random_solenoidal_field((n, n, n), rms, peak, seed=11)
    assert u.shape == (n, n, n, 3) and u.dtype == np.float64
    gradient_rms = math.sqrt(turbulence.dissipation_from_gradients(u, 1.0))  # eps / nu = <|grad u|^2>, solenoidal
    assert np.abs(spectral_divergence(u)).max() < 1e-12 * gradient_rms
    assert np.abs(u.mean(axis=(0, 1, 2))).max() < 1e-14 * rms
    assert abs(math.sqrt(np.mean(np.sum(u * u, axis=-1)) / 3) / rms - 1) < 1e-12
    # isotropic to the sampling scatter of a few hundred modes
    component_rms = np.sqrt(np.mean(u * u, axis=(0, 1, 2)))
    assert np.all(np.abs(component_rms / rms - 1) < 0.15)


def test_synthetic_field_reproducible_with_seed():
    a = turbulence.random_solenoidal_field(16, 0.01, 3, seed=5)
    assert np.array_equal(a, turbulence.random_solenoidal_field(16, 0.01, 3, seed=5))
    assert not np.allclose(a, turbulence.random_solenoidal_field(16, 0.01, 3, seed=6))


@pytest.mark.parametrize("peak", [3, 4, 5])
def test_synthetic_spectrum_has_requested_shape(peak):
    """E ~ k^4 exp(-2 (k/k_p)^2) on 32^3, averaged over 8 seeds.

    - shell by shell, within 15 % of its lattice expectation sum over the shell of |m|^2 exp(-2 |m|^2 / k_p^2)
      (kappa = 2 .. 2 k_p; the integer shells hold uneven mode counts, so the raw argmax can move by one);
    - the energy-weighted mean wavenumber is within 3 % of that expectation's, and within 6 % of the continuous
      model's Gamma(3)/Gamma(5/2) k_p / sqrt 2 (the lattice shells alone shift it by 1-3 % at k_p = 3-5);
    - each seed's spectrum peaks within one shell of k_p.
    """
    n, rms, seeds = 32, 0.02, 8
    spectra = [turbulence.energy_spectrum(turbulence.random_solenoidal_field(n, rms, peak, seed))[1]
               for seed in range(seeds)]
    for spectrum in spectra:
        assert abs(int(np.argmax(spectrum)) - peak) <= 1
    mean = np.mean(spectra, axis=0)
    m = np.fft.fftfreq(n, 1.0 / n)
    radius2 = m[:, None, None] ** 2 + m[None, :, None] ** 2 + m[None, None, :] ** 2
    radius = np.sqrt(radius2)
    weight = np.where((radius2 > 0) & (radius < n / 2), radius2 * np.exp(-2 * radius2 / peak ** 2), 0.0)
    expected = np.bincount(np.rint(radius).astype(int).ravel(), weights=weight.ravel())
    expected *= mean.sum() / expected.sum()
    shells = np.arange(2, 2 * peak + 1)
    assert np.all(np.abs(mean[shells] / expected[shells] - 1) < 0.15), mean[shells] / expected[shells]
    kappa = np.arange(mean.size)
    mean_wavenumber = np.sum(kappa * mean) / mean.sum()
    assert abs(mean_wavenumber / (np.sum(kappa * expected) / expected.sum()) - 1) < 0.03
    assert abs(mean_wavenumber / (2 / math.gamma(2.5) * peak / math.sqrt(2)) - 1) < 0.06


# ---------------------------------------------------------------- statistics


def test_turbulence_statistics_of_synthetic_field():
    """u', k, eps and the scales of a known field with a mean flow; the §6.3 identities to 1e-12."""
    n, rms, nu = 32, 0.02, 0.0048
    mean_flow = np.array([0.01, -0.02, 0.005])
    fluctuation = turbulence.random_solenoidal_field(n, rms, 4, seed=2)
    stats = turbulence.turbulence_statistics(fluctuation + mean_flow, nu)
    assert np.allclose(stats.mean_velocity, mean_flow, rtol=0, atol=1e-15)
    assert np.allclose(stats.component_rms, fluctuation.std(axis=(0, 1, 2)), rtol=1e-12)
    assert abs(stats.rms_velocity / rms - 1) < 1e-12
    assert abs(stats.kinetic_energy / (1.5 * rms ** 2) - 1) < 1e-12
    # the fluctuation's spectrum (shells >= 1) carries k by Parseval
    _, spectrum = turbulence.energy_spectrum(fluctuation + mean_flow)
    assert abs(spectrum[1:].sum() / stats.kinetic_energy - 1) < 1e-12
    eps = turbulence.dissipation_from_gradients(fluctuation, nu)
    assert abs(stats.dissipation / eps - 1) < 1e-12
    assert abs(stats.kolmogorov_length / (nu ** 3 / eps) ** 0.25 - 1) < 1e-12
    assert abs(stats.kolmogorov_time / math.sqrt(nu / eps) - 1) < 1e-12
    # Re_lambda^2 = 15 u' l / nu (METHOD.md §6.3) ties lambda, l and u' together
    assert abs(stats.reynolds_lambda ** 2 / (15 * rms * stats.integral_scale / nu) - 1) < 1e-12
    assert abs(stats.integral_scale / (rms ** 3 / eps) - 1) < 1e-12
    assert abs(stats.eddy_turnover_time / (stats.integral_scale / rms) - 1) < 1e-12
    assert 1.0 <= stats.isotropy_ratio < 1.15
    assert set(stats.to_dict()) >= {"rms_velocity", "dissipation", "reynolds_lambda", "isotropy_ratio"}


def test_statistics_isotropy_of_anisotropic_field():
    """Taylor-Green in x-y plus a z shear wave of known amplitude: component rms U/2, U/2, W/sqrt 2 to 1e-12."""
    n, amplitude, w_amplitude = 16, 0.02, 0.005
    u, _ = taylor_green(n, amplitude)
    x, _, _ = grid(n)
    u[..., 2] = w_amplitude * np.sin(2 * np.pi * x / n)
    stats = turbulence.turbulence_statistics(u, 0.01)
    assert np.allclose(stats.component_rms, [amplitude / 2, amplitude / 2, w_amplitude / math.sqrt(2)], rtol=1e-12)
    assert abs(stats.isotropy_ratio / ((amplitude / 2) / (w_amplitude / math.sqrt(2))) - 1) < 1e-12


# ---------------------------------------------------------------- target parameters

# METHOD.md §6.3 table: u', nu, tau+, eps, A, tau_eta, T_L, Ma_rms, tau- (Lambda = 3/16)
TABLE = [
    (0.010, 0.0024, 0.5072, 4.59e-8, 1.53e-4, 229, 2178, 0.030, 26.5),
    (0.015, 0.0036, 0.5108, 1.55e-7, 2.30e-4, 152, 1452, 0.045, 17.9),
    (0.020, 0.0048, 0.5144, 3.67e-7, 3.06e-4, 114, 1089, 0.060, 13.5),
    (0.025, 0.0060, 0.5180, 7.17e-7, 3.83e-4, 91, 871, 0.075, 10.9),
    (0.030, 0.0072, 0.5216, 1.24e-6, 4.59e-4, 76, 726, 0.090, 9.2),
    (0.040, 0.0096, 0.5288, 2.94e-6, 6.12e-4, 57, 544, 0.120, 7.0),
    (0.050, 0.0120, 0.5360, 5.74e-6, 7.65e-4, 46, 436, 0.150, 5.7),
]


@pytest.mark.parametrize("row", TABLE, ids=[f"u={row[0]}" for row in TABLE])
def test_target_parameters_reproduce_table(row):
    """Every column of the METHOD.md §6.3 table to 1 % (the table is printed to 3 figures)."""
    u_rms, nu, tau, eps, forcing, tau_eta, turnover, mach, tau_minus = row
    p = turbulence.target_parameters(RADIUS_OVER_ETA, REYNOLDS_RMS, RADIUS, u_rms)
    computed = (p.viscosity, p.tau, p.dissipation, p.forcing_coefficient, p.kolmogorov_time, p.eddy_turnover_time,
                p.mach_rms, p.tau_minus)
    for name, value, table in zip(("nu", "tau", "eps", "A", "tau_eta", "T_L", "Ma_rms", "tau_minus"), computed,
                                  row[1:], strict=True):
        assert abs(value / table - 1) < 0.01, (name, value, table)
    # stationary linear forcing: injected 2 A k = eps with k = 3/2 u'^2 (METHOD.md §6.1)
    assert abs(2 * p.forcing_coefficient * 1.5 * u_rms ** 2 / p.dissipation - 1) < 1e-12


@pytest.mark.parametrize("u_rms, kolmogorov_velocity", [(0.02, 0.0065), (0.03, 0.0097)])
def test_target_parameters_scales_independent_of_u(u_rms, kolmogorov_velocity):
    """l = 21.8 = 3.63 a, Re_lambda = 36.9, eta = 0.7407, k_max eta = 2.33 for any u'; u_eta as quoted (1 %)."""
    p = turbulence.target_parameters(RADIUS_OVER_ETA, REYNOLDS_RMS, RADIUS, u_rms)
    assert abs(p.integral_scale / 21.8 - 1) < 0.01
    # (a/eta)^4 = Re_rms^3 a / l
    assert abs(p.integral_scale / RADIUS / (REYNOLDS_RMS ** 3 / RADIUS_OVER_ETA ** 4) - 1) < 1e-12
    assert abs(p.reynolds_lambda / 36.9 - 1) < 0.01
    assert abs(p.kolmogorov_length / 0.7407 - 1) < 0.001
    assert abs(p.resolution / 2.33 - 1) < 0.01
    assert abs(p.kolmogorov_velocity / kolmogorov_velocity - 1) < 0.01
    # Re_rms = u' a / nu recovered
    assert abs(u_rms * RADIUS / p.viscosity / REYNOLDS_RMS - 1) < 1e-12
    with pytest.raises(ValueError, match="u_rms"):
        turbulence.target_parameters(RADIUS_OVER_ETA, REYNOLDS_RMS, RADIUS, 0.0)


@pytest.mark.parametrize("turnovers", [40, 300])
def test_spin_up_length_does_not_grow_with_the_run(turnovers):
    """A transient of a few T_L into a stationary signal whose two-T_L averages scatter by ~5 % (as k does at
    Re_lambda ~ 40): the MSER spin-up is the transient's length however long the run, and a signal that drifts to the
    end is not stationary (NaN)."""
    from warpfibre.apps.validate_turbulence import spin_up_length

    turnover, every = 100, 10
    steps = np.arange(0, turnovers * turnover, every)
    rng = np.random.default_rng(3)
    noise = np.convolve(rng.normal(size=len(steps) + 20), np.ones(20) / 20, mode="valid")[:len(steps)]
    noise *= 0.05 * np.sqrt(2.0) / noise.std()  # averages over 2 T_L keep about 5 % of scatter
    signal = 1.0 + 2.0 * np.exp(-steps / (1.0 * turnover)) + noise
    rows = [{"step": float(s), "k": float(v)} for s, v in zip(steps, signal, strict=True)]
    spin = spin_up_length(rows, turnover, ["k"]) / turnover
    assert 1.0 < spin < 8.0
    drifting = [{"step": r["step"], "k": 1.0 + r["step"] / steps[-1] + 0.01 * n} for r, n in zip(rows, noise,
                                                                                                strict=True)]
    assert math.isnan(spin_up_length(drifting, turnover, ["k"]))
