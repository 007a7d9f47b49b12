#!/usr/bin/env bash
# The ladder's top rung on a GPU: ten seeds of `--preset paper` on the spiral, batched into one group (one
# jitted program for all ten), then study.py's table of them.
#
#     bash benchmarks/device_paper.sh OUT [ENV_STEPS] [EXTRA OPTIONS ...]
#
# Written for a machine with JAX's CUDA build already installed (the `cuda` extra, or an image that has it):
# it runs the repository from its root with PYTHONPATH=., so nothing is installed; the spiral needs neither
# mujoco nor metaworld. ENV_STEPS defaults to the paper's 2M; with RESUME=1 it continues OUT/paper from its
# checkpoints to ENV_STEPS, with the options saved there. EXTRA OPTIONS go to `train` as they are (a quick check
# on a CPU: `--hidden 16,16 --batch-size 8 --warmup-steps 400 --eval-every 400`).
set -euo pipefail
out=${1:?usage: bash benchmarks/device_paper.sh OUT [ENV_STEPS] [EXTRA OPTIONS ...]}
steps=${2:-2000000}
shift $(( $# < 2 ? $# : 2 ))
cd "$(dirname "$0")/.."
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
python3 -c "import jax; print('devices:', jax.devices())"
if [ -n "${RESUME:-}" ]; then  # the group's saved settings and seeds; only the budget may change
  python3 -m cli train --out "$out/paper" --resume --steps "$steps"
else
  python3 -m cli train spiral --preset paper --seeds 0-9 --group-size 10 --jobs 1 --steps "$steps" \
    --out "$out/paper" "$@"
fi
python3 benchmarks/study.py "$out/paper"
