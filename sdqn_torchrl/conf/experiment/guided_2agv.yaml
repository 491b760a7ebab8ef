# @package _global_
# 2 AGVs, CL=40, guided by the PIBT fleet planner (issue 13): DAgger with the PIBT shield in the
# loop (the network's action values are each AGV's preference order inside PIBT), labels = the
# set of PIBT-equal moves, behaviour cloning only (total_frames=0: no DDQN fine-tuning, below).
# The paper's five planes; the richer fleet planes are
# encoder.pod_map=true encoder.others_loaded=true encoder.others_targets=true
# encoder.higher_priority=true. Selection (policy_best.pt) on the evaluation jobs behind the
# PIBT shield.
defaults:
  - override /algo: ddqn_guided
experiment: guided_2agv
env:
  num_agvs: 2
  num_actions: 5
  num_envs: 32
collision:
  limit: 40
algo:
  teacher: pibt
  dagger_shield: pibt
  dagger_epsilon: 0.05
  bc_stop_on_finish: false
  # DDQN + large-margin fine-tuning after DAgger: off, decided on the validation jobs
  # (results/fleet_finetune/, from results/fleet_2agv's DAgger network, validation 3,604.0): at
  # lr 1e-5 the best of 13 evaluations over 200k frames was 0.2% shorter, the others up to 3.4%
  # longer; at lr 1e-4 all 4 (65k frames) were 1.6-7.9% longer. To fine-tune anyway, set
  # total_frames above the DAgger frames (it counts them: 20 rounds x 2,048 here); lr is the
  # better measured one, and keep-best (policy_best.pt, what every stage reads by default)
  # keeps the DAgger network unless a validation evaluation beats it.
  total_frames: 0
  lr: 1.0e-5
  demo_frames: 2048
  bc_updates: 2000
  bc_updates_per_round: 100
  bc_batch_size: 128
  bc_lr: 1.0e-3
  buffer_size: 200000
eval:
  jobs: 5
  every_frames: 8192
  max_steps: 8000
  safety_filter: true
  safety_fallback: pibt
  pibt_age_fallback: 25  # an AGV 25 steps past its last goal follows PIBT (progress guarantee)
threads: 1
