#!/usr/bin/env bash
# Every GPU measurement behind docs/PERFORMANCE.md and docs/VALIDATION.md, in one script.
#
# Usage (Warp and this package importable, results under $OUT, default runs/gpu):
#   bash docs/measure-gpu.sh [what ...]
# what:
#   bench            warpfibre bench lbm, spheres, fibres (1, 10, 100 at gamma 100; 1 at the study's gamma 7.4),
#                    turbulence and batch (4 and 5 scenes) at the sizes docs/PERFORMANCE.md quotes
#   compare-lbm, compare-spheres, compare-fibres, compare-batch
#                    that bench with the package installed at $BEFORE_SITE (an earlier commit's wheel, installed with
#                    pip --target) and with this one, twice each, interleaved, in one run on one card: the before and
#                    after rows of a change and the run-to-run noise beside them
#   bench-suspension warpfibre bench suspension: 256 six-sphere fibres in 256^3 turbulence against the bare LBM step
#   fibrekernel      bench/time_fibre_kernel.py: the one-block particle kernel alone
#   walls-speed      bench/time_walls.py: the fused step at 256^3 with walls on none, z, xz, xyz axes; with
#                    $BEFORE_SITE set, the earlier package's rows first (twice each, interleaved)
#   drag-tau         bench/drag_radius_over_tau.py: the drag and torque radii over tau with the calibrated
#                    retraction, a = 4 and 6 (drag-tau-grid: and at r_d = 0.3, 0.4, 0.5, the calibration's data)
#   doublet-tau      bench/doublet_over_tau.py: Arp & Mason's doublet at a = 6, tau = 1, 0.7 and 1.5
#   precision        the precision axis (fluid.storage): bench lbm at 128^3 and 256^3 in fp32, fp16s and fp16c, then
#                    bench/precision_axis.py (doublet C and drag radius at a = 6, Taylor-Green) in all three
#   precision-sphere validate sphere in fp32, fp16s and fp16c
#   precision-tables validate doublet, walls, stability and suspension in fp32 and fp16s (the full tables the
#                    precision axis of docs/VALIDATION.md has not measured on a GPU yet: stability, suspension)
#   precision-dense  the suspension table's rows that moved in fp16s (the fluid's Couette viscosity, spheres at
#                    phi = 0.3) in fp32 and fp16s, one after the other on one card
#   cohesion         validate contacts (the cohesive pair rows with the rest) and the full table's cohesive encounters
#                    in shear (spheres and fibres of three, a = 6, with and without cohesion)
#   precision-turbulence, precision-study
#                    validate turbulence / warpfibre study in fp32 and fp16s, one after the other on one card
#   tests            the tests whose CUDA paths only a GPU runs, on cuda:0 (pytest importable)
#   sphere doublet contacts turbulence stability walls suspension
#                    warpfibre validate SUITE (the full tables)
#   study            warpfibre study (the paper's stiffness study, docs/STUDY.md)
# default: bench fibrekernel tests
#
# Run it from outside the repository root (the source tree's warpfibre/ has no kernels/ inside: the wheel does), e.g.
#   cd /root && bash $REPO/docs/measure-gpu.sh bench
set -u
out=${OUT:-runs/gpu}
mkdir -p "$out"
here=$(cd "$(dirname "$0")/.." && pwd)
what=${*:-bench fibrekernel tests}
py() { python3 -m warpfibre "$@"; }
# the same command with the earlier package first on the path ($BEFORE_SITE), then this one
both() {
  local label=$1; shift
  for round in 1 2; do
    echo "== before ($label, round $round)"; PYTHONPATH="$BEFORE_SITE${PYTHONPATH:+:$PYTHONPATH}" py "$@" --out "$out/before-$label-$round"
    echo "== after ($label, round $round)"; py "$@" --out "$out/after-$label-$round"
  done
}
nvidia-smi --query-gpu=name,memory.total,clocks.max.memory,clocks.max.sm --format=csv > "$out/gpu.txt" 2>&1
for w in $what; do
  case $w in
    bench)
      { py bench lbm --sizes 128,256 --out "$out"
        py bench spheres --sizes 128 --count 6 --radius 6 --out "$out"
        py bench fibres --sizes 128 --count 1,10,100 --radius 6 --out "$out"
        py bench fibres --sizes 128 --count 1 --radius 6 --bending-stiffness 7.4 --out "$out/fibres-study-stiffness"
        py bench turbulence --sizes 128 --out "$out"
        py bench batch --sizes 128 --count 4 --out "$out"
        py bench batch --sizes 128 --count 5 --out "$out/batch5"; } 2>&1 | tee "$out/bench.txt" ;;
    compare-lbm)
      both lbm bench lbm --sizes 128,256 --seconds 0.5 2>&1 | tee "$out/compare-lbm.txt" ;;
    compare-spheres)
      both spheres bench spheres --sizes 128 --count 6 --radius 6 --seconds 0.5 2>&1 | tee "$out/compare-spheres.txt" ;;
    compare-fibres)
      { both fibres1 bench fibres --sizes 128 --count 1 --radius 6 --bending-stiffness 7.4 --seconds 0.5
        both fibres100 bench fibres --sizes 128 --count 100 --radius 6 --seconds 0.5; } 2>&1 \
        | tee "$out/compare-fibres.txt" ;;
    compare-batch)
      both batch bench batch --sizes 128 --count 4 --seconds 0.5 2>&1 | tee "$out/compare-batch.txt" ;;
    bench-suspension)
      py bench suspension --seconds 0.5 --out "$out" 2>&1 | tee "$out/bench-suspension.txt" ;;
    fibrekernel)
      python3 "$here/bench/time_fibre_kernel.py" cuda:0 2>&1 | tee "$out/fibre-kernel.txt" ;;
    walls-speed)
      for round in 1 2; do
        if [ -n "${BEFORE_SITE:-}" ]; then
          echo "== before (round $round)"; PYTHONPATH="$BEFORE_SITE${PYTHONPATH:+:$PYTHONPATH}" python3 "$here/bench/time_walls.py" cuda:0
        fi
        echo "== after (round $round)"; python3 "$here/bench/time_walls.py" cuda:0
      done 2>&1 | tee "$out/walls-speed.txt" ;;
    drag-tau)
      python3 "$here/bench/drag_radius_over_tau.py" cuda:0 2>&1 | tee "$out/drag-tau.txt" ;;
    drag-tau-grid)
      python3 "$here/bench/drag_radius_over_tau.py" cuda:0 --grid 2>&1 | tee "$out/drag-tau-grid.txt" ;;
    doublet-tau)
      python3 "$here/bench/doublet_over_tau.py" cuda:0 2>&1 | tee "$out/doublet-tau.txt" ;;
    precision)
      { py bench lbm --sizes 128,256 --storage all --seconds 0.5 --out "$out"
        python3 "$here/bench/precision_axis.py" cuda:0; } 2>&1 | tee "$out/precision.txt" ;;
    precision-sphere)
      for s in fp32 fp16s fp16c; do py validate sphere --storage $s --out "$out"; done 2>&1 \
        | tee "$out/precision-sphere.txt" ;;
    precision-tables)
      for suite in doublet walls stability suspension; do
        for s in fp32 fp16s; do py validate $suite --storage $s --out "$out"; done
      done 2>&1 | tee "$out/precision-tables.txt" ;;
    precision-dense)
      for s in fp32 fp16s; do
        python3 -c "from warpfibre.apps.validation import storage_of_cases
from warpfibre.apps.validate_suspension import couette_viscosity, dense_spheres
with storage_of_cases('$s'):
    for r in (couette_viscosity(48, 'cuda:0'), dense_spheres(6.0, 96, 0.3, 'cuda:0')):
        print('$s', r.case, r.value, r.reference, f'{100 * r.error:+.2f} %', r.note, f'{r.wall_seconds:.1f} s')"
      done 2>&1 | tee "$out/precision-dense.txt" ;;
    cohesion)
      { py validate contacts --out "$out"
        python3 -c "from warpfibre.apps.validate_suspension import cohesive_encounter
for n in (1, 3):
    for c in (True, False):
        r = cohesive_encounter(6.0, 'cuda:0', spheres=n, cohesion=c)
        print(r.case, r.value, 'ok' if r.passed else 'NO', r.note, f'{r.wall_seconds:.1f} s', r.steps, r.nodes, flush=True)"
      } 2>&1 | tee "$out/cohesion.txt" ;;
    precision-turbulence)
      for s in fp32 fp16s; do py validate turbulence --storage $s --out "$out"; done 2>&1 \
        | tee "$out/precision-turbulence.txt" ;;
    precision-study)
      for s in fp32 fp16s; do py study --storage $s --out "$out/study-$s"; done 2>&1 | tee "$out/precision-study.txt" ;;
    tests)
      WARPFIBRE_TEST_DEVICE=cuda:0 python3 -m pytest -q -p no:cacheprovider \
        "$here/tests/test_near_region.py" "$here/tests/test_fibre_device.py" "$here/tests/test_contacts.py" \
        "$here/tests/test_fibres_in_fluid.py" "$here/tests/test_ib_reference.py" "$here/tests/test_batch.py" \
        "$here/tests/test_plan.py" "$here/tests/test_wall_contacts.py" "$here/tests/test_lbm_kernel.py" \
        -k "not cpu_only" 2>&1 | tee "$out/tests.txt" ;;
    sphere|doublet|turbulence|contacts|stability|walls|suspension)
      py validate "$w" --out "$out" 2>&1 | tee "$out/validate-$w.txt" ;;
    study)
      py study --out "$out/study" 2>&1 | tee "$out/study.txt" ;;
    *)
      echo "measure-gpu.sh: unknown measurement '$w'" >&2; exit 2 ;;
  esac
done
