#!/usr/bin/env bash
# The SNN stages of one fleet size, on a run directory holding the selected policy.pt:
# collect (behind the PIBT shield) + distill -> convert (Table II sweeps, CR vs T) ->
# evaluate ANN and SNN behind every shield on the TEST jobs -> export (energy estimates).
#   results/fleet_stages.sh <agvs> <run dir> <test seed> [extra hydra overrides...]
set -euo pipefail
N=$1; RUN=$2; TEST_SEED=$3; shift 3
COMMON=(experiment=guided_${N}agv source=$RUN progress=false threads=1 "$@")
export OMP_NUM_THREADS=1
sdqn-distill "${COMMON[@]}" collect.num_states=40000 collect.shield=true distill.epochs=4
sdqn-convert "${COMMON[@]}" collect.num_states=40000 collect.shield=true \
  convert.sweep_spike_modes=[multi] convert.sweep_states=2000 \
  convert.sweep_timesteps=[1,2,4,8,16,32] convert.sweep_timesteps_states=500
for POLICY in snn ann pibt; do
  sdqn-eval "${COMMON[@]}" collect.num_states=40000 collect.shield=true policy=$POLICY \
    eval.test_seed=$TEST_SEED eval.test_jobs=5 eval.shields=[pibt,stay,best_safe]
done
sdqn-export "${COMMON[@]}" collect.num_states=40000 collect.shield=true export.nir=false
