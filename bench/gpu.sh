#!/usr/bin/env bash
# GPU checks in one go, on a CUDA machine (under 8 minutes; exit non-zero on any failure, 2 without CUDA):
#   1. install the gsplat extra (pip install -e '.[gsplat]');
#   2. bench/gpu_check.py: gsplat vs the cpu backend (>= 40 dB PSNR on the ci_tiny procedural room and the
#      real guitar splat), one short splat training run on gsplat, timed;
#   3. bench/render.py --quick: its gsplat columns (one camera per call, and all cameras batched);
#   4. one `airvla-synth run` episode with render.backend=gsplat (ci_tiny, on its procedural room's PLY).
# Usage: bench/gpu.sh [--splats DIR]     (PYTHON=... picks the interpreter; default: python)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python}
SPLATS=()
if [[ "${1:-}" == "--splats" ]]; then SPLATS=(--splats "$2"); fi
export OMP_WAIT_POLICY=PASSIVE HF_HUB_OFFLINE=1
start=$SECONDS
step() { echo; echo "=== [$((SECONDS - start)) s] $*"; }

step "CUDA"
if ! "$PY" -c "import sys, torch; sys.exit(0 if torch.cuda.is_available() else 2)"; then
  echo "gpu.sh: skipped: no CUDA device present (torch.cuda.is_available() is False); the GPU checks need one"
  exit 2
fi

step "install the gsplat extra"
timeout 150 "$PY" -m pip install -q -e '.[gsplat]'

WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT

step "gsplat vs cpu, gsplat training (bench/gpu_check.py)"
timeout 150 "$PY" bench/gpu_check.py "${SPLATS[@]}" --write-room "$WORK/room.ply"

step "render bench, gsplat columns (bench/render.py --quick)"
timeout 120 "$PY" bench/render.py --quick --no-torch "${SPLATS[@]}"

step "one episode with render.backend=gsplat"
timeout 100 "$PY" -m airvla_synth.cli run --config ci_tiny "work_dir=$WORK/run" episodes=1 "splat=$WORK/room.ply" \
  render.backend=gsplat train.backend=gsplat
test -d "$WORK/run/dataset"

step "done: all GPU checks passed in $((SECONDS - start)) s"
