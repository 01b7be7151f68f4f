"""`warpfibre validate turbulence`: forced homogeneous isotropic turbulence against its targets (METHOD.md §6).

One run per table: spin-up from a random solenoidal field, then statistics every K steps. The stationary state is
compared with its targets: a / eta_K (from the mean dissipation, which in a stationary state is the mean injected
power), Re_rms = u' a / nu (u' the rms of one component) and isotropy (the largest over the smallest component
rms, minus one). Averages carry the spread of their batch means; the spin-up length is reported as the MSER
truncation point of k and of eps (spin_up_length).

The two targets together fix the integral scale l = u'^3 / eps (l / a = Re_rms^3 / (a / eta)^4), while linear
forcing lets the box choose its own l: holding k alone would meet u' and miss a / eta by a quarter of the box's
relative departure from that l. The controller (hold = both) shares that misfit between the two in proportion to
their tolerances. The paper's 8.1 and 25 at a = 6 in 128^3 imply l = 0.170 L.
"""

from __future__ import annotations

import math
import time

import numpy as np

from .validation import CaseResult, case_scene


def _scene(shape: int, radius_over_eta: float, reynolds_rms: float, rms_velocity: float, length: float,
           every: int, seed: int) -> dict:
    return {"scene": {"name": "validate-turbulence"}, "domain": {"shape": [shape] * 3},
            "turbulence": {"scheme": "cb", "hold": "both", "rms_velocity": rms_velocity,
                           "radius_over_eta": radius_over_eta, "reynolds_rms": reynolds_rms, "length": length,
                           "statistics_every": every},
            "initial": {"kind": "random", "wavenumber": 3 if shape >= 64 else 2}, "run": {"seed": seed}}


def spin_up_length(rows: list[dict], turnover: float, names: list[str], batch_turnovers: float = 1.0) -> float:
    """Steps of spin-up before the stationary state: the largest over the quantities `names` of the MSER truncation
    point (White 1997, the marginal standard error rule), NaN where a quantity is not stationary.

    The rows are cut into batches of batch_turnovers T_L; for each truncation d (in batches, up to half the run) the
    batch means after d give var / (number left), the squared standard error of their mean; the spin-up is the d
    that minimises it: where cutting more would cost more samples than the transient it removes. A quantity whose
    minimum lies at the end of the allowed half keeps drifting: NaN. Unlike a fixed band on window averages (which
    the stationary scatter of k, about 5 % over two T_L at Re_lambda ~ 40, leaves now and then however long the run:
    a 10 % band gave 4, 91 and 303 T_L over 30, 100 and 300 T_L on the GPU), the rule does not grow with the run.
    """
    steps = np.array([r["step"] for r in rows], float)
    size = max(1, int(round(batch_turnovers * turnover / max(steps[1] - steps[0], 1.0))))
    count = len(rows) // size
    if count < 4:
        return math.nan
    last = 0
    for name in names:
        values = np.array([r[name] for r in rows[:count * size]], float)
        batches = values.reshape(count, size).mean(axis=1)
        statistic = [np.var(batches[d:]) / (count - d) for d in range(count // 2)]
        d = int(np.argmin(statistic))
        if d == count // 2 - 1:
            return math.nan
        last = max(last, d * size)
    return float(steps[last])


def forced_turbulence(shape: int, radius_over_eta: float, reynolds_rms: float, rms_velocity: float, device: str,
                      length: float = 6.0, spin_up: float = 10.0, average: float = 20.0, every: int = 0,
                      tolerances: tuple[float, float, float] = (0.03, 0.05, 0.05), seed: int = 0) -> list[CaseResult]:
    """Spin up and average forced turbulence; one CaseResult per target (a/eta_K, Re_rms, isotropy).

    spin_up, average: lengths in large-eddy times T_L of the targets; every: steps between statistics rows
    (0: about T_L / 10). The results carry the time series and the final spectrum as samples (for figures).
    """
    from ..core.simulation import Simulation
    from ..core.turbulence import energy_spectrum
    from ..io.turbulence_series import stationary_averages, turbulence_row

    start = time.perf_counter()
    # this loop takes the statistics rows itself, so the scene's statistics_every does not matter here
    scene = case_scene(_scene(shape, radius_over_eta, reynolds_rms, rms_velocity, length, 1, seed),
                            "validate turbulence")
    sim = Simulation(scene, device)
    t = sim.derived.fluid.turbulence
    every = every or max(1, int(t.eddy_turnover_time / 10))
    steps_total = int(math.ceil((spin_up + average) * t.eddy_turnover_time / every)) * every
    rows = [turbulence_row(sim)]
    while sim.step_index < steps_total:
        sim.advance(every)
        rows.append(turbulence_row(sim, rows[-1]))
        if not math.isfinite(rows[-1]["kinetic_energy"]):
            break
    wall = time.perf_counter() - start
    nu = sim.derived.fluid.viscosity
    stationary_from = int(spin_up * t.eddy_turnover_time)
    stats = stationary_averages(rows, stationary_from, batches=5, nu=nu, length=length)
    spin = spin_up_length(rows, t.eddy_turnover_time, ["kinetic_energy", "eps_gradient"])
    velocity = sim.fluid.velocity.numpy()  # filled by the last statistics pass
    kappa, spectrum = energy_spectrum(velocity - velocity.reshape(-1, 3).mean(axis=0))
    samples = {"step": [r["step"] for r in rows], "kinetic_energy": [r["kinetic_energy"] for r in rows],
               "eps_gradient": [r["eps_gradient"] for r in rows], "eps_budget": [r["eps_budget"] for r in rows],
               "kappa": kappa.tolist(), "spectrum": spectrum.tolist(), "viscosity": nu, "box": shape,
               "target_energy": t.target_energy, "target_dissipation": t.dissipation,
               "eddy_turnover_time": t.eddy_turnover_time}
    note = (f"spin-up {spin / t.eddy_turnover_time:.1f} T_L (T_L = {t.eddy_turnover_time:.0f} steps), averages over "
            f"{average:g} T_L; l/L = {stats['integral_scale'][0] / shape:.3f} (targets imply "
            f"{t.integral_scale / shape:.3f}); eps_gradient/eps_budget = "
            f"{stats['eps_gradient'][0] / stats['eps_budget'][0]:.3f}; Re_lambda = {stats['reynolds_lambda'][0]:.1f}")
    common = dict(radius=length, steps=sim.step_index, nodes=shape ** 3, wall_seconds=wall, device=device)
    value, spread = stats["radius_over_eta"]
    results = [CaseResult(case=f"turbulence {shape}^3: a/eta_K", value=value, reference=radius_over_eta,
                          error=value / radius_over_eta - 1.0, tolerance=tolerances[0],
                          note=f"+- {spread:.2g} (batch means); " + note, samples=samples, **common)]
    value, spread = stats["reynolds_rms"]
    results.append(CaseResult(case=f"turbulence {shape}^3: Re_rms = u' a / nu", value=value, reference=reynolds_rms,
                              error=value / reynolds_rms - 1.0, tolerance=tolerances[1],
                              note=f"+- {spread:.2g} (batch means); u' = {stats['u_rms'][0]:.4g}", **common))
    isotropy = stats["isotropy"][0]
    results.append(CaseResult(case=f"turbulence {shape}^3: isotropy max/min u_rms,i", value=isotropy, reference=1.0,
                              error=isotropy - 1.0, tolerance=tolerances[2],
                              note=f"+- {stats['isotropy'][1]:.2g} (batch means); u_rms,i = " + ", ".join(
                                  f"{stats[f'u_rms_{c}'][0]:.4g} +- {stats[f'u_rms_{c}'][1]:.2g}" for c in "xyz"),
                              **common))
    if not math.isfinite(spin):
        for r in results:
            r.error = math.nan
            r.note = "not stationary: k or eps still drifts at the end (MSER); " + r.note
    return results


def turbulence_suite(device: str, quick: bool) -> list:
    """The paper's turbulence (128^3, a/eta_K = 8.1, Re_rms = 25, a = 6, u' = 0.02) at 3 %, 5 %, 5 %, averaged over
    300 T_L (the component rms of one box wander over tens of T_L: on an H100 isotropy came out at 9.3 % over 30
    T_L and 6.3 % over 100, with a/eta and Re_rms within 1 % both times; 300 T_L is two minutes on a GPU); --quick: 32^3
    with its own targets of the same l / L = 0.17 (a/eta = 12.8, Re_rms = 29, u' = 0.025, k_max eta = 1.5) at 5 %,
    5 %, 12 % (a 32^3 box holds few large eddies: over 40 T_L its component rms still differ by about 10 %), on the
    CPU in about a minute."""
    if quick:
        return [(forced_turbulence, dict(shape=32, radius_over_eta=12.8, reynolds_rms=29.0, rms_velocity=0.025,
                                                         average=40.0, tolerances=(0.05, 0.05, 0.12)))]
    return [(forced_turbulence, dict(shape=128, radius_over_eta=8.1, reynolds_rms=25.0, rms_velocity=0.02,
                                     average=300.0))]


def plot_turbulence(results: list[CaseResult], folder) -> list[str]:
    """turbulence-series.png (k and eps against t / T_L) and turbulence-spectrum.png from a case's samples."""
    from pathlib import Path

    from ..io.turbulence_series import plot_series, plot_spectrum

    s = next((r.samples for r in results if r.samples), None)
    if s is None:
        return []
    folder = Path(folder)
    rows = [{"step": step, "kinetic_energy": k, "eps_gradient": e, "eps_budget": b} for step, k, e, b in
            zip(s["step"], s["kinetic_energy"], s["eps_gradient"], s["eps_budget"], strict=True)]
    targets = {"energy": s["target_energy"], "dissipation": s["target_dissipation"],
               "eddy_turnover_time": s["eddy_turnover_time"]}
    paths = []
    if plot_series(rows, folder / "turbulence-series.png", targets, results[0].case.split(":")[0]):
        paths.append(folder / "turbulence-series.png")
    if plot_spectrum(np.array(s["kappa"]), np.array(s["spectrum"]), s["box"], s["viscosity"],
                     folder / "turbulence-spectrum.png", "final energy spectrum (compensated on the right)"):
        paths.append(folder / "turbulence-spectrum.png")
    return [str(p) for p in paths]
