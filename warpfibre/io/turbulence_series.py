"""Turbulence statistics during a run (METHOD.md §6.4): one row per statistics interval from device-side sums,
their stationary averages, and the spectrum and figures at the end.

A row costs two passes over the field on the device (kernels.lbm.statistics_kernel, kernels.forcing
.strain_square_sums) and a read-back of a few numbers; no field leaves the device. The spectrum needs the whole
field on the host (NumPy FFT), so it is taken from the final state only.

Three estimates of the dissipation rate eps (per unit mass, lattice units):
    eps_stress    2 nu <S:S> from the non-equilibrium stress (biased high near tau = 1/2 with TRT, see
                  kernels.lbm.statistics_kernel: reported, not used for the scales)
    eps_gradient  2 nu <S:S> from fourth-order central differences of the velocity
    eps_budget    injected power minus dk/dt over the interval since the previous row: the lattice's own total
                  dissipation, exact on average (its single rows are noisy)
The Kolmogorov scale and the numbers built on it use eps_gradient per row, and the mean of eps_budget (which in a
stationary state is the mean injected power) in the averages.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..kernels import forcing as kf
from ..setup.derive import turbulence_length


def turbulence_row(sim, previous: dict | None = None, sums: dict | None = None) -> dict:
    """The statistics of a scene now (lattice units): sim a one-scene Simulation or a SceneView of a batch;
    previous: the row before (for eps_budget); sums: Fluid.turbulence_sums() of this step, when the caller has it
    (one pass serves every scene of a batch)."""
    from ..core.simulation import as_view

    sim = as_view(sim)
    scene_index = sim.index
    fluid = sim.fluid
    sums = sums if sums is not None else fluid.turbulence_sums()
    nu = sim.derived.fluid.viscosity
    variance = sums["component_variance"][scene_index]
    component_rms = np.sqrt(np.maximum(variance, 0.0))
    u_rms = math.sqrt(max(float(np.mean(variance)), 0.0))
    energy = 0.5 * float(np.sum(variance))
    row = {
        "step": sim.step_index,
        "kinetic_energy": energy,
        "u_rms": u_rms,
        "u_rms_x": float(component_rms[0]),
        "u_rms_y": float(component_rms[1]),
        "u_rms_z": float(component_rms[2]),
        "mean_speed": float(np.linalg.norm(sums["mean_velocity"][scene_index])),
        "eps_stress": 2.0 * nu * float(sums["strain_square"][scene_index]),
        "eps_gradient": 2.0 * nu * float(sums["strain_square_gradient"][scene_index]),
        "eps_budget": math.nan,
        "injected_power": math.nan,
    }
    if fluid.linear_forcing:
        state = fluid.forcing(sim.step_index)[scene_index]
        row.update({"forcing_coefficient": float(state[kf.A_EFF]), "controller_gain": float(state[kf.GAIN]),
                    "injected_energy": float(state[kf.INJECTED])})
        if previous is not None and row["step"] > previous["step"]:
            dt = row["step"] - previous["step"]
            power = (row["injected_energy"] - previous["injected_energy"]) / dt
            row["injected_power"] = power
            row["eps_budget"] = power - (energy - previous["kinetic_energy"]) / dt
    row.update(derived_scales(u_rms, row["eps_gradient"], nu, turbulence_length(sim.scene)))
    row["isotropy"] = float(component_rms.max() / component_rms.min()) if component_rms.min() > 0 else math.inf
    return row


def derived_scales(u_rms: float, eps: float, nu: float, length: float) -> dict:
    """eta, a / eta, Re_rms = u' a / nu, Re_lambda, l = u'^3 / eps, T_L = l / u' from u', eps, nu and a."""
    if not (eps > 0.0 and u_rms > 0.0):
        return {k: math.nan for k in ("kolmogorov_length", "radius_over_eta", "reynolds_rms", "reynolds_lambda",
                                      "integral_scale", "eddy_turnover_time")}
    eta = (nu ** 3 / eps) ** 0.25
    integral = u_rms ** 3 / eps
    return {"kolmogorov_length": eta, "radius_over_eta": length / eta, "reynolds_rms": u_rms * length / nu,
            "reynolds_lambda": u_rms * math.sqrt(15.0 * nu * u_rms ** 2 / eps) / nu, "integral_scale": integral,
            "eddy_turnover_time": integral / u_rms}


def stationary_averages(rows: list[dict], start_step: int, batches: int = 5, nu: float = math.nan,
                        length: float = math.nan) -> dict:
    """Time averages over rows from start_step on, each with the spread of its batch means.

    The rows are split into `batches` consecutive batches; a quantity's uncertainty is the standard deviation of the
    batch means over sqrt(batches - 1) (independent when each batch is many large-eddy times long). The scales
    come from the averaged u_rms and the averaged eps_budget (the lattice's total dissipation, = the mean injected
    power in a stationary state), with eps_gradient's version beside them.

    Returns {name: (mean, uncertainty)} for the row quantities and the derived scales.
    """
    kept = [r for r in rows if r["step"] >= start_step and math.isfinite(r.get("eps_budget", math.nan))]
    if len(kept) < batches:
        raise ValueError(f"{len(kept)} statistics rows after step {start_step}: need at least {batches}")
    names = ["kinetic_energy", "u_rms", "u_rms_x", "u_rms_y", "u_rms_z", "eps_stress", "eps_gradient", "eps_budget",
             "injected_power"]
    chunks = np.array_split(np.arange(len(kept)), batches)
    out = {}
    per_batch = {}
    for name in names:
        means = np.array([np.mean([kept[i][name] for i in chunk]) for chunk in chunks])
        per_batch[name] = means
        out[name] = (float(np.mean([r[name] for r in kept])), float(np.std(means, ddof=1) / math.sqrt(batches)))
    # derived scales per batch, so their spread is carried through the nonlinear formulas
    for label, eps_name in (("", "eps_budget"), ("_gradient", "eps_gradient")):
        scales = [derived_scales(u, e, nu, length) for u, e in zip(per_batch["u_rms"], per_batch[eps_name],
                                                                   strict=True)]
        whole = derived_scales(out["u_rms"][0], out[eps_name][0], nu, length)
        for key in whole:
            values = np.array([s[key] for s in scales])
            out[key + label] = (whole[key], float(np.std(values, ddof=1) / math.sqrt(batches)))
    rms = np.array([out[f"u_rms_{c}"][0] for c in "xyz"])
    per_batch_rms = np.array([per_batch[f"u_rms_{c}"] for c in "xyz"])  # (3, batches)
    per_batch_isotropy = per_batch_rms.max(axis=0) / per_batch_rms.min(axis=0)
    out["isotropy"] = (float(rms.max() / rms.min()), float(np.std(per_batch_isotropy, ddof=1) / math.sqrt(batches)))
    out["samples"] = (len(kept), 0.0)
    return out


def write_spectrum(velocity: np.ndarray, nu: float, folder: Path, title: str) -> dict:
    """Energy spectrum of a cubic periodic velocity field: spectrum.csv and the compensated spectrum.png.

    Returns {"csv": path, "figure": path or None, "energy": sum E, "eps_spectrum": 2 nu sum k^2 E}.
    """
    from ..core.turbulence import dissipation_from_spectrum, energy_spectrum
    from .output import write_csv

    n = velocity.shape[0]
    u = velocity - velocity.reshape(-1, 3).mean(axis=0)
    kappa, spectrum = energy_spectrum(u)
    eps = dissipation_from_spectrum(kappa, spectrum, nu, n)
    k = 2.0 * np.pi * kappa / n
    rows = [{"kappa": int(c), "wavenumber": float(w), "energy": float(e)} for c, w, e in zip(kappa, k, spectrum,
                                                                                            strict=True)]
    csv = folder / "spectrum.csv"
    write_csv(csv, rows)
    out = {"csv": str(csv), "figure": None, "energy": float(spectrum.sum()), "eps_spectrum": eps}
    if plot_spectrum(kappa, spectrum, n, nu, folder / "spectrum.png", title):
        out["figure"] = str(folder / "spectrum.png")
    return out


def plot_spectrum(kappa: np.ndarray, spectrum: np.ndarray, n: int, nu: float, path: Path, title: str) -> bool:
    """E(k) and the compensated eps^(-2/3) k^(5/3) E(k) against k eta; False without pyplot.

    E(k) per unit wavenumber is the shell energy over the shell width 2 pi / L.
    """
    from ..core.turbulence import dissipation_from_spectrum
    from .output import pyplot

    plt = pyplot()
    if plt is None:
        return False
    eps = dissipation_from_spectrum(kappa, spectrum, nu, n)
    eta = (nu ** 3 / eps) ** 0.25 if eps > 0 else math.nan
    keep = (kappa >= 1) & (kappa <= n // 2)
    k = 2.0 * np.pi * kappa[keep] / n
    e_k = spectrum[keep] / (2.0 * np.pi / n)
    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 3.6))
    left.loglog(k, e_k, "o-", ms=3)
    left.set_xlabel("k (rad / lattice spacing)")
    left.set_ylabel("E(k)")
    right.semilogx(k * eta, eps ** (-2.0 / 3.0) * k ** (5.0 / 3.0) * e_k, "o-", ms=3)
    right.set_xlabel("k eta")
    right.set_ylabel("eps^(-2/3) k^(5/3) E(k)")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def plot_series(rows: list[dict], path: Path, targets: dict, title: str) -> bool:
    """k / k_target and eps / eps_target against time in large-eddy times (turbulence.png); False without pyplot."""
    from .output import pyplot

    plt = pyplot()
    if plt is None or not rows:
        return False
    steps = np.array([r["step"] for r in rows], float) / targets["eddy_turnover_time"]
    fig, ax = plt.subplots(figsize=(7, 3.6))
    ax.plot(steps, [r["kinetic_energy"] / targets["energy"] for r in rows], label="k / k_target")
    ax.plot(steps, [r["eps_gradient"] / targets["dissipation"] for r in rows], label="eps_gradient / eps_target")
    budget = [(s, r["eps_budget"] / targets["dissipation"]) for s, r in zip(steps, rows, strict=True)
              if math.isfinite(r["eps_budget"])]
    if budget:
        ax.plot(*zip(*budget, strict=True), lw=0.6, alpha=0.6, label="eps_budget / eps_target")
    ax.axhline(1.0, color="k", lw=0.5)
    ax.set_xlabel("t / T_L")
    ax.set_ylim(0, 2)
    ax.legend(fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True
