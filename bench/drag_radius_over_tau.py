"""The drag radius a_h of a fixed sphere in a periodic cube (validate_spheres.fixed_sphere_drag: the Stokes drag
solved against the Sangani-Acrivos series) over tau and the marker retraction r_d, with the torque radius of a
spinning sphere beside it: how far the immersed boundary's hydrodynamic radius depends on the viscosity, and what
retraction would put a_h on a at each tau.

    python3 bench/drag_radius_over_tau.py cuda:0 [radius ...]      (default radii 4 and 6; phi = 0.0082)
"""

import json
import sys

import numpy as np

from warpfibre.apps.validate_spheres import fixed_sphere_drag, spinning_sphere

TAUS = (0.6, 0.8, 1.0, 1.2, 1.5)
RETRACTIONS = (0.3, 0.4, 0.5)


def main() -> None:
    device = sys.argv[1] if len(sys.argv) > 1 else "cuda:0"
    radii = [float(r) for r in sys.argv[2:]] or [4.0, 6.0]
    rows = []
    for a in radii:
        box = int(round(8 * a))  # phi = 0.0082 in every cube
        for tau in TAUS:
            drag = {r: fixed_sphere_drag(a, box, device, tau=tau, retraction=r) for r in RETRACTIONS}
            spin = spinning_sphere(a, box, device, tau=tau)
            radius = np.array([drag[r].value for r in RETRACTIONS])
            # a_h falls with r_d about linearly: the retraction that puts a_h on a
            slope, intercept = np.polyfit(RETRACTIONS, radius, 1)
            wanted = (a - intercept) / slope
            row = {"a": a, "box": box, "tau": tau, "drag_radius": dict(zip(map(str, RETRACTIONS), radius.tolist())),
                   "torque_radius_default": spin.value, "retraction_for_a": wanted,
                   "seconds": sum(d.wall_seconds for d in drag.values()) + spin.wall_seconds}
            rows.append(row)
            print(f"a {a:g} box {box} tau {tau}: a_h/a at r_d {RETRACTIONS}: "
                  + " ".join(f"{v / a:.4f}" for v in radius)
                  + f"; r_d for a_h = a: {wanted:.3f}; torque radius (default r_d) {spin.value / a:.4f}; "
                  f"{row['seconds']:.1f} s", flush=True)
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
