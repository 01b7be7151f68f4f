"""`warpfibre validate`: physics cases against analytical or published values, with the error against the run time.

Each case is a function returning a CaseResult (value, reference, error, tolerance, steps, wall time). Tests call
the same functions at small sizes; `warpfibre validate NAME [--quick]` runs the table of a suite, prints it, writes
it as JSON, and exits non-zero when a case misses its stated tolerance. The suites live in validate_spheres,
validate_contacts, validate_turbulence, validate_stability, validate_walls and validate_suspension; SUITES lists them
by name.
"""

from __future__ import annotations

import math

from ..setup.scene import SceneError
from .validate_contacts import contacts_suite
from .validate_spheres import doublet_suite, sphere_suite
from .validate_stability import stability_suite
from .validate_suspension import suspension_suite
from .validate_turbulence import turbulence_suite
from .validate_walls import walls_suite
from .validation import CaseResult, storage_of_cases

SUITES = {"sphere": sphere_suite, "doublet": doublet_suite, "contacts": contacts_suite,
          "turbulence": turbulence_suite, "stability": stability_suite, "walls": walls_suite,
          "suspension": suspension_suite}


def run_suite(name: str, device: str, quick: bool, say=print, storage: str = "fp32") -> list[CaseResult]:
    """Run a validation suite case by case, printing each row as it finishes. A case whose scene is refused or whose
    run goes unstable becomes a failed row naming the error; the others still run. storage: every case's
    fluid.storage (the precision axis of the table; its rows record it)."""
    with storage_of_cases(storage):
        return _run_cases(name, device, quick, say, storage)


def _run_cases(name: str, device: str, quick: bool, say, storage: str) -> list[CaseResult]:
    from ..core.simulation import UnstableRunError  # Warp loads here, not on `warpfibre --help`

    results = []
    say(f"{'case':<46} {'a':>4} {'value':>10} {'reference':>10} {'error':>8} {'tol':>6} {'steps':>7} "
        f"{'nodes':>9} {'wall s':>8}  ok")
    for case, kwargs in SUITES[name](device, quick):
        try:
            out = case(device=device, **kwargs)
        except (SceneError, UnstableRunError) as error:  # one case refused or blown up: a failed row, the rest run
            out = CaseResult(f"{case.__name__} ({', '.join(f'{k}={v}' for k, v in kwargs.items())})",
                             float(kwargs.get("radius", 0.0)), math.nan, math.nan, math.nan,
                             float(kwargs.get("tolerance", 0.0)), 0, 0, 0.0, str(device), f"did not run: {error}")
        for r in out if isinstance(out, list) else [out]:  # a case may report several values of one run
            r.storage = storage
            results.append(r)
            say(f"{r.case:<46} {r.radius:>4g} {r.value:>10.5g} {r.reference:>10.5g} {100 * r.error:>7.2f}% "
                f"{100 * r.tolerance:>5.2g}% {r.steps:>7} {r.nodes:>9} {r.wall_seconds:>8.1f}  "
                f"{'yes' if r.passed else 'NO'}" + (f"\n    {r.note}" if r.note else ""))
    return results
