#!/usr/bin/env bash
# The ANN of a DDQN fine-tuning run behind the PIBT shield (K=25) and the paper's stay filter
# on the TEST jobs: the validation-selected weights (source_checkpoint default: policy_best.pt)
# into shields.json / .md, the last weights (source_checkpoint=last) into shields_last.json / .md.
#   results/fleet_finetune/eval_test.sh <agvs> <run dir> <test seed> [extra hydra overrides...]
set -euo pipefail
N=$1; RUN=$2; TEST_SEED=$3; shift 3
COMMON=(experiment=guided_${N}agv source=$RUN progress=false threads=1 policy=ann
  eval.test_seed=$TEST_SEED eval.test_jobs=5 "eval.shields=[pibt,stay]" "$@")
export OMP_NUM_THREADS=1
sdqn-eval "${COMMON[@]}"
if [ -f "$RUN/policy_best.pt" ]; then
  sdqn-eval "${COMMON[@]}" source_checkpoint=last eval.output_suffix=_last
fi
