"""The error against the run time along the precision axis: the same cases with the populations stored as float32,
fp16s and fp16c (fluid.storage, kernels.storage), each with its change against the float32 row and its wall time.

Cases: Arp & Mason's rigid doublet at a = 6, tau = 1 (validate_spheres.doublet_in_shear, the full box; C with the
mean rate held), the fixed sphere's drag radius at a = 6 (validate_spheres.fixed_sphere_drag, 64^3), and the decay
of a 2-D Taylor-Green vortex (128^2, tau = 0.8) at the amplitudes 1e-2, 1e-3 and 1e-4 (Mach 0.017 down to
0.00017: where 16-bit storage runs out), as the viscosity it gives against (tau - 1/2)/3.

    python3 bench/precision_axis.py cuda:0 [--quick] [storage ...]      (default: fp32 fp16s fp16c)

--quick: the doublet at a = 3 in its tight box (validate doublet --quick) and Taylor-Green at 64^2, for the CPU.
A storage whose kernels fail to build or whose run goes unstable gives a row saying so; the others still run.
"""

import json
import sys
import time

import numpy as np

from warpfibre.apps.validate_spheres import ARP_MASON, doublet_in_shear, fixed_sphere_drag
from warpfibre.apps.validation import case_scene, storage_of_cases
from warpfibre.core.simulation import Simulation
from warpfibre.setup import analytic


def taylor_green_viscosity(device: str, n: int, amplitude: float, tau: float = 0.8) -> tuple[float, int, float]:
    """(nu measured / nu - 1, steps, seconds) from the energy decay of an n x n Taylor-Green vortex."""
    start = time.perf_counter()
    sim = Simulation(case_scene({"domain": {"shape": [n, n, 1]}, "fluid": {"tau": tau},
                                 "initial": {"kind": "taylor_green", "amplitude": amplitude}}), device)
    nu = (tau - 0.5) / 3.0
    rate = analytic.taylor_green_energy_decay_rate(n, 1.0)
    steps = int(round(1.0 / (nu * rate)))  # the energy falls by e
    sim.advance(max(4, steps // 10))
    e0, s0 = sim.diagnostics().kinetic_energy, sim.step_index
    sim.advance(steps)
    e1 = sim.diagnostics().kinetic_energy
    measured = -np.log(e1 / e0) / (sim.step_index - s0) / rate
    return measured / nu - 1.0, sim.step_index, time.perf_counter() - start


def cases(device: str, quick: bool):
    """(name, function returning (value, steps, seconds)) for every case."""
    radius = 3.0 if quick else 6.0

    def doublet(rod_ratio):
        def run():
            held, _ = doublet_in_shear(rod_ratio, radius, device, **(dict(tau=1.5, tight=True) if quick else {}))
            return held.value, held.steps, held.wall_seconds
        return run

    def drag():
        r = fixed_sphere_drag(radius, 32 if quick else 64, device, tolerance=0.02)
        return r.value, r.steps, r.wall_seconds

    out = [(f"doublet C, a = {radius:g}, j/a = {j}", doublet(j)) for j in ARP_MASON]
    out.append((f"drag radius, a = {radius:g}", drag))
    n = 64 if quick else 128
    for amplitude in (1e-2, 1e-3, 1e-4):
        out.append((f"Taylor-Green {n}^2, u0 = {amplitude:g}: nu error",
                    lambda amplitude=amplitude: taylor_green_viscosity(device, n, amplitude)))
    return out


def main() -> None:
    args = sys.argv[1:]
    device = args.pop(0) if args and not args[0].startswith("-") and args[0] not in ("fp32", "fp16s", "fp16c") \
        else "cuda:0"
    quick = "--quick" in args
    storages = [a for a in args if a != "--quick"] or ["fp32", "fp16s", "fp16c"]
    rows = []
    for storage in storages:
        with storage_of_cases(storage):
            for name, run in cases(device, quick):
                try:
                    value, steps, seconds = run()
                    note = ""
                except Exception as error:  # noqa: BLE001 - one storage failing must not lose the others' rows
                    value, steps, seconds, note = float("nan"), 0, 0.0, f"{type(error).__name__}: {error}"
                base = next((r for r in rows if r["case"] == name and r["storage"] == "fp32"), None)
                change = None
                if base is not None and np.isfinite(value):
                    change = (value - base["value"] if "error" in name else value / base["value"] - 1.0)
                rows.append({"case": name, "storage": storage, "value": value, "change_against_fp32": change,
                             "steps": steps, "seconds": seconds, "note": note})
                shown = "" if change is None else (f"{change:+.2e}" if "error" in name else f"{100 * change:+.3f} %")
                print(f"{storage:>6} {name:<44} {value:>12.6g} {shown:>12} {steps:>8} {seconds:>7.1f} s {note}",
                      flush=True)
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
