#!/usr/bin/env bash
# Issue 13 item 5: the paper's algorithm comparison (DDQN vs Dueling DQN vs PPO vs A2C, 1 AGV,
# CL=10), every algorithm on the paper_1agv setup (paper warehouse, five planes, 16 warehouses,
# seed 0) with collision.limit=10 and the same frame budget, one after the other, nice 10.
# Each algorithm keeps its own conf/algo/<name>.yaml hyperparameters.
# Resumable: a run that reached the budget is skipped, an interrupted one (or one with a smaller
# budget) continues from its checkpoint (resume=<run dir>).
#   results/algo_compare_runs.sh <frames> <runs root> [algo ...]   (default: ppo ddqn dueling_dqn a2c)
set -euo pipefail
FRAMES=$1; ROOT=$2; shift 2
if [[ $# -gt 0 ]]; then ALGOS=("$@"); else ALGOS=(ppo ddqn dueling_dqn a2c); fi
export OMP_NUM_THREADS=1
source "$(dirname "$0")/run_budget.sh"  # reached <run dir> <frames>
for A in "${ALGOS[@]}"; do
  RUN="$ROOT/algo_${A}_cl10"
  if reached "$RUN" "$FRAMES"; then continue; fi
  ARGS=(experiment=paper_1agv algo=$A seed=0 collision.limit=10 algo.total_frames=$FRAMES
        threads=1 progress=false)
  if [[ -d "$RUN/checkpoints" ]]; then
    nice -n 10 sdqn-train "${ARGS[@]}" resume="$RUN"
  else
    nice -n 10 sdqn-train "${ARGS[@]}" hydra.run.dir="$RUN"
  fi
done
