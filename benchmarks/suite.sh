#!/usr/bin/env bash
# The benchmark suite of BENCHMARKS.md, sections 1-6, in order:
#
#     bash benchmarks/suite.sh [OUT_DIR]        # default OUT_DIR: runs/benchmarks
#
# Sections 1-2 take minutes; section 3's five default spiral runs take about 9-11 minutes each on one core;
# section 6, the paper-settings anchor (1.2M env steps at one update per env step), takes hours. Every run
# can be interrupted and the script started again: a run directory that exists is resumed, not replaced.
# Everything runs pinned to one core with XLA single-threaded, as the figures in BENCHMARKS.md were measured.
set -euo pipefail
out=${1:-runs/benchmarks}
export XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
pin=""; command -v taskset > /dev/null && pin="taskset -c 0"

train() {  # train DIR TASK OPTIONS...: a fresh run, or the resumption (with its saved config) of one that stopped
  local dir=$1 task=$2; shift 2
  if [ -d "$dir" ]; then $pin sgcrl-mini train "$task" --out "$dir" --resume
  else $pin sgcrl-mini train "$task" "$@" --out "$dir"; fi
}

$pin python benchmarks/bench.py update --repeats 3                          # 1. update throughput
$pin python benchmarks/bench.py env --repeats 3                             # 2. environment throughput
$pin python benchmarks/bench.py sawyer --repeats 3
for seed in 0 1 2 3 4; do train "$out/default-seed$seed" spiral --seed "$seed"; done
python benchmarks/time_to_solve.py "$out"/default-seed*                    # 3-5. time to solve, time, memory
train "$out/paper" spiral --preset paper --steps 1200000 --checkpoint-every 50000
python benchmarks/time_to_solve.py "$out/paper"                            # 6. fidelity anchor
python benchmarks/probe.py "$out/paper"
