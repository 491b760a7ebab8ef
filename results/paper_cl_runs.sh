#!/usr/bin/env bash
# Issue 13 item 2: the paper-faithful unguided DDQN runs, 2/4/8 AGVs, CL=1 and CL=40, each with
# the same fixed frame budget (env steps x 16 warehouses), one after the other, nice 15 (a filler
# on a shared machine; SDQN_NICE overrides it). Resumable: a run that reached the budget is
# skipped, an interrupted one, or one run with a smaller budget, continues from its checkpoint
# (resume=<run dir>, algo.total_frames=<frames>: a larger budget extends the run).
#   results/paper_cl_runs.sh <frames> <runs root> [fleet size ...]   (default: 2 4 8)
set -euo pipefail
FRAMES=$1; ROOT=$2; shift 2
if [[ $# -gt 0 ]]; then SIZES=("$@"); else SIZES=(2 4 8); fi
NICE=${SDQN_NICE:-15}
export OMP_NUM_THREADS=1
source "$(dirname "$0")/run_budget.sh"  # reached <run dir> <frames>
for N in "${SIZES[@]}"; do
  for CL in 1 40; do
    RUN="$ROOT/paper_${N}agv_cl${CL}"
    if reached "$RUN" "$FRAMES"; then continue; fi
    ARGS=(experiment=paper_${N}agv collision.limit=$CL algo.total_frames=$FRAMES
          eval.every_frames=25088 threads=1 progress=false)
    if [[ -d "$RUN/checkpoints" ]]; then
      nice -n "$NICE" sdqn-train "${ARGS[@]}" resume="$RUN"
    else
      nice -n "$NICE" sdqn-train "${ARGS[@]}" hydra.run.dir="$RUN"
    fi
  done
done
