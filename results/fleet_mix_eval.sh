#!/usr/bin/env bash
# Issue 13 item 4: the one network trained on a mix of 1/2/4/8-AGV warehouses (algo.fleet_mix),
# evaluated behind the PIBT shield on the TEST jobs of every fleet size, and (grid transfer) on
# 16 AGVs on the 32x32 `large` layout. One run directory per fleet size (each holds a copy of
# the selected policy as policy.pt, since every stage reads <source>/policy.pt).
#   [PARTS="paper large"] results/fleet_mix_eval.sh <policy file> <eval root> <test seed> [extra hydra overrides...]
# A 400-pod `large` job takes ~30,000 busy-AGV actions (results/planner_job.md), so the large
# part lifts the evaluation's 18,000-action cap (the paper's, for its 100-pod jobs) to 60,000 (2x PIBT).
set -euo pipefail
POLICY=$1; ROOT=$2; TEST_SEED=$3; shift 3
PARTS=${PARTS:-paper large}
export OMP_NUM_THREADS=1
for N in $([[ $PARTS == *paper* ]] && echo 1 2 4 8); do
  mkdir -p "$ROOT/${N}agv"
  cp "$POLICY" "$ROOT/${N}agv/policy.pt"
  for P in ann pibt; do
    sdqn-eval experiment=guided_8agv env.num_agvs=$N source="$ROOT/${N}agv" progress=false threads=1 \
      policy=$P eval.test_seed=$TEST_SEED eval.test_jobs=5 eval.shields=[pibt] "$@"
  done
done
[[ $PARTS == *large* ]] || exit 0
mkdir -p "$ROOT/16agv_large"
cp "$POLICY" "$ROOT/16agv_large/policy.pt"
for P in ann pibt; do
  sdqn-eval experiment=guided_8agv env=large env.num_agvs=16 model.grid_transfer=true \
    source="$ROOT/16agv_large" progress=false threads=1 policy=$P eval.test_seed=$TEST_SEED \
    eval.test_jobs=5 eval.shields=[pibt] eval.max_agent_actions=60000 "$@"
done
