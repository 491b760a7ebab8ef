#!/usr/bin/env bash
# The SNN stages of one fleet size on MORE teacher states (issue 13, CR lever), on a run
# directory holding the selected teacher (policy.pt), the previous student (student.pt) and a
# collection made with `sdqn-distill ... distill.enabled=false` (see the results READMEs):
# warm-started distillation (bf16 autocast, cosine lr) -> conversion sweeps (fp32) -> the SNN
# behind every shield on the TEST jobs.
#   results/fleet_stages_v2.sh <agvs> <run dir> <test seed> [extra hydra overrides...]
# The overrides must repeat the collection's (collect.num_states=..., collect.seed=...).
set -euo pipefail
N=$1; RUN=$2; TEST_SEED=$3; shift 3
COMMON=(experiment=guided_${N}agv source=$RUN progress=false threads=1 collect.shield=true "$@")
export OMP_NUM_THREADS=1
sdqn-distill "${COMMON[@]}" distill.init_from=student distill.epochs=8 distill.lr=3e-4 \
  distill.lr_schedule=cosine distill.precision=bf16
sdqn-convert "${COMMON[@]}" convert.sweep_spike_modes=[multi] convert.sweep_states=4000 \
  convert.sweep_timesteps=[1,2,4,8,16,32] convert.sweep_timesteps_states=1000
sdqn-eval "${COMMON[@]}" policy=snn eval.test_seed=$TEST_SEED eval.test_jobs=5 \
  eval.shields=[pibt,stay,best_safe]
