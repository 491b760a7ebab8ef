# @package _global_
# The README's main job (sdqn-pipeline experiment=quickstart): a short planner-guided run on the
# paper warehouse (1 AGV, CL=40) followed by collect -> distill -> convert -> evaluate -> export.
# Small budgets so that it finishes in minutes on 2 CPU cores; expect a low completion degree.
defaults:
  - override /algo: ddqn_guided
experiment: quickstart
env:
  num_agvs: 1
  num_actions: 4
  num_envs: 16
encoder:
  pod_map: true
algo:
  total_frames: 8192
  demo_frames: 1024
  bc_updates: 300
  bc_updates_per_round: 100
  bc_batch_size: 64
eval:
  jobs: 2  # validation jobs: eval.csv, keep-best, stopping behaviour cloning
  test_jobs: 5  # test jobs: the pipeline's reported numbers only
  every_frames: 100000
  max_steps: 2000
collect:
  num_states: 4000
distill:
  epochs: 1
convert:
  sweep_scales: [1.0, 7.0]
  sweep_timesteps: [1, 4, 16]
  sweep_spike_modes: [multi]
  sweep_states: 500
export:
  energy_states: 128
checkpoint_every_frames: 100000
