#!/usr/bin/env bash
# The measurements behind docs/PERFORMANCE.md and docs/VALIDATION.md, in one go on a GPU machine.
# Usage (Warp and this package on PYTHONPATH, results under $OUT):  bash docs/measure-gpu.sh [what ...]
# what: bench (lbm, spheres, fibres, turbulence, batch of 4 and of the study's 5), fibrekernel (the fibre kernel
# alone), ibkernels (each IB launch and the marker-kernel probes, docs/time_ib_kernels.py), split (the split step's
# far-launch shapes against the serial step, free spheres and one fibre, docs/time_split_step.py), sphere, doublet,
# contacts, turbulence, stability (validate), study (the stiffness study, docs/STUDY.md), sharing (how the far launch
# and the IB chain divide a multiprocessor, docs/probe_sm_sharing.py), phases (the particle block's cycles per phase,
# docs/time_particle_phases.py), next (what the sessions without a GPU built and left unmeasured, most decisive
# first: the priority probe, bench fibres 100 and 1, bench batch 4, spheres and fibres 1 with and without the
# priority switches, and the CUDA tests of those changes; about 17 minutes; the lane and barrier code of these
# kernels also runs on the CPU, tests/test_gpu_lanes_on_cpu.py), fused (the fourteenth session's sums made by the
# iterations against the sphere_sums launch: bench spheres, fibres 1 at the study's stiffness and batch 4 both ways,
# and the CUDA tests of tests/test_ib_reference.py; about 9 minutes); default: all but next and fused.
# Run it from outside the repository root (the source tree's warpfibre/ has no kernels/ inside: the wheel does),
# e.g. cd /root && bash $REPO/docs/measure-gpu.sh. The IB tile kernels have a GPU test: carry a pytest wheel and run
# WARPFIBRE_TEST_DEVICE=cuda:0 python3 -m pytest -q tests/test_ib_reference.py first.
set -u
out=${OUT:-runs/gpu}
mkdir -p "$out"
py() { python3 -m warpfibre "$@"; }
what=${*:-bench fibrekernel ibkernels split sharing phases sphere doublet contacts turbulence stability study}
here=$(cd "$(dirname "$0")" && pwd)
nvidia-smi --query-gpu=name,memory.total,clocks.max.memory --format=csv > "$out/gpu.txt" 2>&1
for w in $what; do
  case $w in
    bench)
      { py bench lbm --sizes 128,256 --out "$out"
        py bench spheres --sizes 128 --count 6 --radius 6 --out "$out"
        py bench fibres --sizes 128 --count 1,10,100 --radius 6 --out "$out"
        py bench turbulence --sizes 128 --out "$out"
        py bench batch --sizes 128 --count 4 --out "$out"
        py bench batch --sizes 128 --count 5 --out "$out/batch5"; } 2>&1 | tee "$out/bench.txt" ;;
    fibrekernel)
      python3 "$here/time_fibre_kernel.py" cuda:0 2>&1 | tee "$out/fibre-kernel.txt" ;;
    ibkernels)
      python3 "$here/time_ib_kernels.py" cuda:0 2>&1 | tee "$out/ib-kernels.txt" ;;
    split)
      { python3 "$here/time_split_step.py" cuda:0
        python3 "$here/time_split_step.py" cuda:0 128 fibres; } 2>&1 | tee "$out/split-step.txt" ;;
    sharing)
      { python3 "$here/probe_sm_sharing.py" regs
        for shape in "0 6" "48 6" "40 6" "48 8" "0 6 80" "48 6 80"; do
          python3 "$here/probe_sm_sharing.py" maxreg $shape
        done
        python3 "$here/probe_sm_sharing.py" priority
        python3 "$here/probe_sm_sharing.py" carve
        python3 "$here/probe_sm_sharing.py" carve staged; } 2>&1 | tee "$out/sm-sharing.txt" ;;
    phases)
      { nvidia-smi --query-gpu=clocks.sm,clocks.max.sm --format=csv
        python3 "$here/time_particle_phases.py" block
        python3 "$here/time_particle_phases.py" staged; } 2>&1 | tee "$out/particle-phases.txt" ;;
    study)
      py study --out "$out/study" 2>&1 | tee "$out/study.txt" ;;
    next)
      prio() {  # the CLI with the IB stream at high priority and the far grid uncapped (warpfibre.near)
        python3 -c 'import sys, warpfibre.near as n; n.IB_STREAM_PRIORITY = -1; n.FAR_BLOCKS_PER_SM = 0
from warpfibre.cli import main; sys.exit(main(sys.argv[1:]))' "$@"; }
      { python3 "$here/probe_sm_sharing.py" priority
        py bench fibres --sizes 128 --count 100 --radius 6 --out "$out/next-fibres100"
        py bench fibres --sizes 128 --count 1 --radius 6 --out "$out/next-fibres1"
        py bench fibres --sizes 128 --count 1 --radius 6 --bending-stiffness 7.4 --out "$out/next-fibres1-study"
        py bench batch --sizes 128 --count 4 --out "$out/next-batch4"
        prio bench batch --sizes 128 --count 4 --out "$out/next-batch4-priority"
        py bench spheres --sizes 128 --count 6 --radius 6 --out "$out/next-spheres"
        prio bench spheres --sizes 128 --count 6 --radius 6 --out "$out/next-spheres-priority"
        prio bench fibres --sizes 128 --count 1 --radius 6 --out "$out/next-fibres1-priority"
        python3 "$here/time_particle_phases.py" block
        WARPFIBRE_TEST_DEVICE=cuda:0 python3 -m pytest -q -p no:cacheprovider "$here/../tests/test_batch.py" \
          "$here/../tests/test_near_region.py" "$here/../tests/test_contacts.py" "$here/../tests/test_fibre_device.py" \
          "$here/../tests/test_fibres_in_fluid.py" -k "own_contact or priority or held or split or two_blocks or \
          projection or batch_pair or brute"; } 2>&1 | tee "$out/next.txt" ;;
    fused)
      sums_launch() {  # the CLI with the per-sphere sums in a launch of their own (kernels.ibm.FUSED_SUMS)
        python3 -c 'import sys, warpfibre.kernels.ibm as i; i.FUSED_SUMS = False
from warpfibre.cli import main; sys.exit(main(sys.argv[1:]))' "$@"; }
      { py bench spheres --sizes 128 --count 6 --radius 6 --out "$out/fused-spheres"
        sums_launch bench spheres --sizes 128 --count 6 --radius 6 --out "$out/sums-launch-spheres"
        py bench fibres --sizes 128 --count 1 --radius 6 --bending-stiffness 7.4 --out "$out/fused-fibres1"
        sums_launch bench fibres --sizes 128 --count 1 --radius 6 --bending-stiffness 7.4 \
          --out "$out/sums-launch-fibres1"
        py bench batch --sizes 128 --count 4 --out "$out/fused-batch4"
        sums_launch bench batch --sizes 128 --count 4 --out "$out/sums-launch-batch4"
        WARPFIBRE_TEST_DEVICE=cuda:0 python3 -m pytest -q -p no:cacheprovider "$here/../tests/test_ib_reference.py"
      } 2>&1 | tee "$out/fused.txt" ;;
    sphere|doublet|turbulence|contacts|stability)
      py validate "$w" --out "$out" 2>&1 | tee "$out/validate-$w.txt" ;;
  esac
done
