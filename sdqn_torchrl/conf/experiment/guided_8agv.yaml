# @package _global_
# 8 AGVs, CL=40, guided by the PIBT fleet planner (issue 13): DAgger with the PIBT shield in the
# loop (the network's action values are each AGV's preference order inside PIBT), labels = the
# set of PIBT-equal moves, behaviour cloning only (total_frames=0: no DDQN fine-tuning, below).
# The paper's five planes; the richer fleet planes are
# encoder.pod_map=true encoder.others_loaded=true encoder.others_targets=true
# encoder.higher_priority=true. Selection (policy_best.pt) on the evaluation jobs behind the
# PIBT shield.
defaults:
  - override /algo: ddqn_guided
experiment: guided_8agv
env:
  num_agvs: 8
  num_actions: 5
  num_envs: 16
collision:
  limit: 40
algo:
  teacher: pibt
  dagger_shield: pibt
  dagger_epsilon: 0.05
  bc_stop_on_finish: false
  # DDQN + large-margin fine-tuning after DAgger: off, decided on the validation jobs
  # (results/fleet_finetune/, from results/fleet_8agv's DAgger network, validation 4,403.0): at
  # lr 1e-4 the best of 8 evaluations over 131k frames was 3.2% shorter, the others from 1.9%
  # shorter to 6.8% longer (the gain sits inside the run's own swing); at lr 1e-5 the best was
  # 0.2% shorter. To fine-tune anyway (the 8-AGV recipe: algo.init_from=<DAgger network>
  # algo.bc_updates=0 algo.total_frames=131072), or after DAgger in one run with total_frames
  # above the DAgger frames (30 rounds x 2,048 here), lr is the better measured one, and
  # keep-best (policy_best.pt, what every stage reads by default) keeps the DAgger network
  # unless a validation evaluation beats it.
  total_frames: 0
  lr: 1.0e-4
  demo_frames: 2048
  bc_updates: 3000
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
