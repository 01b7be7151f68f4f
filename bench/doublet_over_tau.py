"""Arp & Mason's rigid doublet at a = 6 (validate_spheres.doublet_in_shear, the full box) over tau: C with the mean
rate held and fitted, against Arp & Mason, for each rod ratio, and the flip times.

    python3 bench/doublet_over_tau.py cuda:0 [tau ...]      (default tau 1.0, 0.7, 1.5)
"""

import json
import sys

from warpfibre.apps.validate_spheres import ARP_MASON, doublet_in_shear


def main() -> None:
    device = sys.argv[1] if len(sys.argv) > 1 else "cuda:0"
    taus = [float(t) for t in sys.argv[2:]] or [1.0, 0.7, 1.5]
    rows = []
    for tau in taus:
        for rod_ratio in ARP_MASON:
            held, free = doublet_in_shear(rod_ratio, 6.0, device, tau=tau)
            rows.append({"tau": tau, "rod_ratio": rod_ratio, "c_held": held.value, "c_fitted": free.value,
                         "reference": held.reference, "steps": held.steps, "seconds": held.wall_seconds,
                         **free.samples})
            print(f"tau {tau} j/a {rod_ratio}: C held {held.value:.4f} ({100 * held.error:+.2f} %), fitted "
                  f"{free.value:.4f} ({100 * free.error:+.2f} %), Arp & Mason {held.reference}; {free.note}; "
                  f"{held.note.split('; ')[-1]}; {held.steps} steps, {held.wall_seconds:.1f} s", flush=True)
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
