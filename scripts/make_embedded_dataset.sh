#!/usr/bin/env bash
# Rebuild the embedded default dataset (src/sieve/_data/metaworld_mini) with the committed
# generator: 5 Meta-World grasp/release tasks x 12 episodes, 64 px video, a mixed quality
# (5 clean + 1 each of noisy, slow, hesitant, near-duplicate, failed, gripper-flip,
# wrong-order per task). Same seed -> same episodes. Needs the [sim] extra and headless GL
# (MUJOCO_GL=egl: Debian packages libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1).
set -euo pipefail
BIN=${1:-.venv/bin}
OUT=${2:-src/sieve/_data/metaworld_mini}
export MUJOCO_GL=${MUJOCO_GL:-egl}
export OMP_NUM_THREADS=1
"$BIN/sieve" generate metaworld --out "$OUT" \
  --tasks pick-place-v3 assembly-v3 bin-picking-v3 peg-insert-side-v3 stick-pull-v3 \
  --episodes-per-task 12 \
  --mix clean=0.44,noisy=0.08,slow=0.08,hesitant=0.08,near-duplicate=0.08,failed=0.08,gripper-flip=0.08,wrong-order=0.08 \
  --noise-sigma 0.3 --seed 0 --image-size 64 --camera corner --max-steps 400 --crf 23 \
  --overwrite "${@:3}"
du -sh "$OUT"
