#!/usr/bin/env bash
# The reduced SNN stages used for 2 AGVs (the session's deadline): the collection of
# fleet_stages.sh is reused, 2 distillation epochs, smaller conversion sweeps, no export.
#   results/fleet_stages_short.sh <agvs> <run dir> <test seed> [extra hydra overrides...]
set -euo pipefail
N=$1; RUN=$2; TEST_SEED=$3; shift 3
COMMON=(experiment=guided_${N}agv source=$RUN progress=false threads=1 collect.num_states=40000 collect.shield=true "$@")
export OMP_NUM_THREADS=1
sdqn-distill "${COMMON[@]}" distill.epochs=2
sdqn-convert "${COMMON[@]}" convert.sweep_spike_modes=[multi] convert.sweep_states=1000 \
  convert.sweep_timesteps=[1,4,16] convert.sweep_timesteps_states=300
sdqn-eval "${COMMON[@]}" policy=snn eval.test_seed=$TEST_SEED eval.test_jobs=5 eval.shields=[pibt,stay,best_safe]
sdqn-eval "${COMMON[@]}" policy=ann eval.test_seed=$TEST_SEED eval.test_jobs=5 eval.shields=[pibt]
sdqn-eval "${COMMON[@]}" policy=pibt eval.test_seed=$TEST_SEED eval.test_jobs=5 eval.shields=[pibt]
