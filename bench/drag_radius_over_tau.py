"""The drag radius a_h of a fixed sphere in a periodic cube (validate_spheres.fixed_sphere_drag: the Stokes drag
solved against the Sangani-Acrivos series) over tau, with the calibrated retraction (setup.markers) and the torque
radius of a spinning sphere beside it; with --grid also at the fixed retractions r_d = 0.3, 0.4, 0.5 and the r_d
that would put a_h on a at each tau (how setup.markers.calibrated_retraction was fitted).

    python3 bench/drag_radius_over_tau.py cuda:0 [--grid] [radius ...]      (default radii 4 and 6; phi = 0.0082)
"""

import json
import sys

import numpy as np

from warpfibre.apps.validate_spheres import fixed_sphere_drag, spinning_sphere
from warpfibre.setup.markers import calibrated_retraction

TAUS = (0.6, 0.8, 1.0, 1.2, 1.5)
RETRACTIONS = (0.3, 0.4, 0.5)


def main() -> None:
    args = sys.argv[1:]
    device = args.pop(0) if args and (args[0].startswith("cuda") or args[0] == "cpu") else "cuda:0"
    grid = "--grid" in args
    radii = [float(r) for r in args if r != "--grid"] or [4.0, 6.0]
    rows = []
    for a in radii:
        box = int(round(8 * a))  # phi = 0.0082 in every cube
        for tau in TAUS:
            calibrated = fixed_sphere_drag(a, box, device, tau=tau)
            spin = spinning_sphere(a, box, device, tau=tau)
            row = {"a": a, "box": box, "tau": tau, "retraction": calibrated_retraction(a, tau),
                   "drag_radius": calibrated.value, "torque_radius": spin.value,
                   "seconds": calibrated.wall_seconds + spin.wall_seconds}
            line = (f"a {a:g} box {box} tau {tau}: calibrated r_d {row['retraction']:.4f}: drag radius "
                    f"{calibrated.value / a:.4f} a, torque radius {spin.value / a:.4f} a")
            if grid:
                drag = np.array([fixed_sphere_drag(a, box, device, tau=tau, retraction=r).value for r in RETRACTIONS])
                slope, intercept = np.polyfit(RETRACTIONS, drag, 1)  # a_h falls with r_d about linearly
                row.update(grid=dict(zip(map(str, RETRACTIONS), drag.tolist(), strict=True)),
                           retraction_for_a=(a - intercept) / slope)
                line += (f"; at r_d {RETRACTIONS}: " + " ".join(f"{v / a:.4f}" for v in drag)
                         + f"; r_d for a_h = a: {row['retraction_for_a']:.3f}")
            rows.append(row)
            print(line + f"; {row['seconds']:.1f} s", flush=True)
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
