#!/usr/bin/env bash
# Issue 13 item 4: the one network trained on a mix of 1/2/4/8-AGV warehouses (algo.fleet_mix),
# evaluated behind the PIBT shield on the TEST jobs of every fleet size, and (grid transfer) on
# 16 AGVs on the 32x32 `large` layout. One run directory per fleet size (each holds a copy of
# the selected policy as policy.pt, since every stage reads <source>/policy.pt).
#   results/fleet_mix_eval.sh <policy file> <eval root> <test seed> [extra hydra overrides...]
set -euo pipefail
POLICY=$1; ROOT=$2; TEST_SEED=$3; shift 3
export OMP_NUM_THREADS=1
for N in 1 2 4 8; do
  mkdir -p "$ROOT/${N}agv"
  cp "$POLICY" "$ROOT/${N}agv/policy.pt"
  for P in ann pibt; do
    sdqn-eval experiment=guided_8agv env.num_agvs=$N source="$ROOT/${N}agv" progress=false threads=1 \
      policy=$P eval.test_seed=$TEST_SEED eval.test_jobs=5 eval.shields=[pibt] "$@"
  done
done
mkdir -p "$ROOT/16agv_large"
cp "$POLICY" "$ROOT/16agv_large/policy.pt"
for P in ann pibt; do
  sdqn-eval experiment=guided_8agv env=large env.num_agvs=16 model.grid_transfer=true \
    source="$ROOT/16agv_large" progress=false threads=1 policy=$P eval.test_seed=$TEST_SEED \
    eval.test_jobs=5 eval.shields=[pibt] "$@"
done
