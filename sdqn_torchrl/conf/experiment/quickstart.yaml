# @package _global_
# The README's main job (sdqn-pipeline experiment=quickstart), meant to end in a working policy
# within ~10 minutes on 2 CPU cores: planner-guided behaviour cloning of one AGV on the paper
# warehouse (DAgger rounds) that STOPS as soon as the greedy policy completes every validation
# job (never looks at the test jobs), then collect -> distill -> convert -> evaluate (ANN and
# SNN on the test jobs) -> export, and the summary.
defaults:
  - override /algo: ddqn_guided
experiment: quickstart
env:
  num_agvs: 1
  num_actions: 4
  num_envs: 32
encoder:
  pod_map: true
model:
  # a bias-free teacher converts to the SNN as it is (conversion drops biases): the student
  # starts equal to it and the quickstart needs no long distillation
  bias: false
algo:
  total_frames: 0  # no DDQN fine-tuning after behaviour cloning (it first lowers completion)
  demo_frames: 2048  # env-steps x warehouses per DAgger round
  bc_updates: 6000  # upper bound; stops earlier when the validation jobs pass
  bc_updates_per_round: 100
  bc_batch_size: 64
  bc_stop_on_finish: true
eval:
  jobs: 5  # validation jobs: the stopping decision
  test_jobs: 5  # test jobs: the reported ANN / SNN numbers
  every_frames: 4096  # a validation evaluation every 2 DAgger rounds
  max_steps: 8000
  safety_fallback: best_safe  # the SNN's own next-best safe action when a move would collide
collect:
  num_states: 4000
distill:
  epochs: 1
convert:
  # T=16: a teacher trained for a few minutes has small Q-value gaps, so T=4 (the paper's, see
  # results/snn_1agv_v8 for a long distillation that reaches it) converts fewer states exactly
  timesteps: 16
  sweep_scales: [1.0, 7.0]
  sweep_timesteps: [1, 4, 16]
  sweep_spike_modes: [multi]
  sweep_states: 500
export:
  energy_states: 128
checkpoint_every_frames: 100000
threads: 2
