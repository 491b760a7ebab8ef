# sdqn-train / sdqn-pipeline configuration. Schema: sdqn_torchrl/config/ (TrainConfig,
# one algo schema per conf/algo/*.yaml); a key that is not in the schema (or of another algorithm),
# or a value of the wrong type, fails before anything runs.
# Job streams (sdqn_torchrl/streams.py): training jobs from `seed`, the SNN stage's collection
# from `collect.seed`, selection on `eval.validation_seed` (eval.jobs), reported numbers on
# `eval.test_seed` (eval.test_jobs); `eval.seed` was removed.
defaults:
  - base_config
  - env: paper
  - model: paper_qnet
  - algo: ddqn
  - logger: csv
  - collector: single
  - _self_
  - experiment: null

# ANN forward passes of training in bf16 autocast where the hardware computes bf16 natively
# (auto: CUDA, or a CPU with AMX / AVX-512-BF16), else fp32; or force fp32 / bf16.
precision: auto
# keep freed tensor memory in the process (glibc; ~15% of a CPU update), or `system`
allocator: auto

hydra:
  run:
    dir: outputs/${experiment}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${experiment}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${hydra.job.override_dirname}
  job:
    config:
      override_dirname:
        exclude_keys: [experiment, resume, hydra.launcher.n_jobs]
