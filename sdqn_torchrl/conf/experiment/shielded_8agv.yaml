# @package _global_
# Shielded RL from scratch, 8 AGVs: Double DQN + PER + target network trained THROUGH the PIBT
# shield (the training env executes every joint action with the CS-PIBT shield, the network's
# action values as preferences), so every training job finishes from the first frame and the
# network is rewarded for what the fleet achieves. No teacher labels. Reward per AGV: +1 per
# finished leg, the paper's distance shaping (eq. 2, true path distances) and a cost per
# busy-AGV action (the paper's action length). The replay stores the executed action
# (algo.shield_action). Learning shows as the validation action length falling from the
# random-preference shield's towards PIBT's. Fine-tune a DAgger network instead with
# algo.init_from=<policy file or run dir> (keep-best starts from its validation score).
defaults:
  - override /algo: ddqn
  - override /collector: multi_async
experiment: shielded_8agv
env:
  num_agvs: 8
  num_actions: 5  # the shield needs "stay"
  num_envs: 16
encoder:
  pod_map: true
  others_loaded: true
  others_targets: true
  higher_priority: true
shaping:
  distance: path
algo:
  shield: pibt
  shield_action: executed
  step_cost: 0.01
  total_frames: 2000000
  frames_per_batch: 128
  init_random_frames: 4096
  buffer_size: 200000
  batch_size: 128
  updates_per_batch: 1  # the learner's update is the bottleneck of a CPU run
  lr: 5.0e-4
  gamma: 0.95
  eps_start: 1.0
  eps_end: 0.05
  eps_frames: 200000
eval:
  jobs: 5
  every_frames: 100000
  max_steps: 8000
  safety_filter: true
  safety_fallback: pibt
  pibt_mode: replan  # PIBT plans every step: complete for every network measured
  pibt_stall_fallback: 16  # a stalled AGV follows PIBT (progress guarantee)
checkpoint_every_frames: 100000
threads: 1
