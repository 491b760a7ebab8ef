#!/usr/bin/env bash
# Issue 13 item 4, the SNN: distil the fleet-mix network on its own 8-AGV states (behind the
# PIBT shield), convert it (k=7, T=4, multi-spike), and run that one SNN behind the PIBT shield
# on the TEST jobs of 1/2/4/8 AGVs (one directory per fleet size holding policy.pt, student.pt
# and snn.json, the files sdqn-eval policy=snn reads).
#   results/fleet_mix_snn.sh <policy file> <run dir> <test seed> [extra hydra overrides...]
set -euo pipefail
POLICY=$1; RUN=$2; TEST_SEED=$3; shift 3
export OMP_NUM_THREADS=1
COMMON=(experiment=guided_8agv source=$RUN progress=false threads=1 collect.shield=true \
  collect.num_states=60000 collect.seed=779 env.num_envs=8 "$@")
mkdir -p "$RUN"
cp "$POLICY" "$RUN/policy.pt"
sdqn-distill "${COMMON[@]}" distill.epochs=6 distill.lr=3e-4 distill.lr_schedule=cosine \
  distill.precision=bf16
sdqn-convert "${COMMON[@]}" convert.sweep_spike_modes=[multi] convert.sweep_states=4000 \
  convert.sweep_timesteps=[1,4,16] convert.sweep_timesteps_states=1000
for N in 1 2 4 8; do
  mkdir -p "$RUN/eval_${N}agv"
  cp "$RUN/policy.pt" "$RUN/student.pt" "$RUN/snn.json" "$RUN/eval_${N}agv/"
  sdqn-eval experiment=guided_8agv env.num_agvs=$N source="$RUN/eval_${N}agv" progress=false \
    threads=1 policy=snn eval.test_seed=$TEST_SEED eval.test_jobs=5 eval.shields=[pibt] "$@"
done
