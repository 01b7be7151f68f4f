#!/usr/bin/env bash
# The measurements behind docs/PERFORMANCE.md and docs/VALIDATION.md, in one go on a GPU machine.
# Usage (Warp and this package on PYTHONPATH, results under $OUT):  bash docs/measure-gpu.sh
set -u
out=${OUT:-runs/gpu}
mkdir -p "$out"
py() { python3 -m warpfibre "$@"; }
nvidia-smi --query-gpu=name,memory.total,clocks.max.memory --format=csv > "$out/gpu.txt" 2>&1
py info > "$out/info.json" 2>&1
py bench lbm --sizes 128,256 --out "$out" 2>&1 | tee "$out/bench-lbm.txt"
py bench spheres --sizes 128 --count 6 --radius 6 --out "$out" 2>&1 | tee "$out/bench-spheres.txt"
py bench fibres --sizes 128 --count 1,10,100 --radius 6 --out "$out" 2>&1 | tee "$out/bench-fibres.txt"
py validate sphere --out "$out" 2>&1 | tee "$out/validate-sphere.txt"
py validate doublet --out "$out" 2>&1 | tee "$out/validate-doublet.txt"
py validate contacts --out "$out" 2>&1 | tee "$out/validate-contacts.txt"
