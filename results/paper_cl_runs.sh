#!/usr/bin/env bash
# Issue 13 item 2: the paper-faithful unguided DDQN runs, 2/4/8 AGVs, CL=1 and CL=40, each with
# the same fixed frame budget (env steps x 16 warehouses), one after the other, nice 15 (a filler
# on a shared machine). Resumable: a finished run (summary.json) is skipped, an interrupted one
# continues from its checkpoint (resume=<run dir>).
#   results/paper_cl_runs.sh <frames> <runs root>
set -euo pipefail
FRAMES=$1; ROOT=$2
export OMP_NUM_THREADS=1
for N in 2 4 8; do
  for CL in 1 40; do
    RUN="$ROOT/paper_${N}agv_cl${CL}"
    if [[ -f "$RUN/summary.json" ]]; then continue; fi
    ARGS=(experiment=paper_${N}agv collision.limit=$CL algo.total_frames=$FRAMES
          eval.every_frames=25088 threads=1 progress=false)
    if [[ -d "$RUN/checkpoints" ]]; then
      nice -n 15 sdqn-train "${ARGS[@]}" resume="$RUN"
    else
      nice -n 15 sdqn-train "${ARGS[@]}" hydra.run.dir="$RUN"
    fi
  done
done
