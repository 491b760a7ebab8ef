# @package _global_
# Shielded DDQN fine-tuning of the 8-AGV DAgger network (results/fleet_8agv/policy.pt, a
# student of PIBT): the recipe of shielded_8agv.yaml (read it) from that network instead of a
# random one. It is scored on the validation jobs before the first update, and keep-best
# (policy_best.pt) replaces it only by a strictly better validation score, so the run never
# hands on a network worse than its start.
defaults:
  - shielded_8agv
  - _self_
experiment: shielded_finetune_8agv
algo:
  init_from: results/fleet_8agv/policy.pt
  init_random_frames: 0
  lr: 1.0e-4
  eps_start: 0.05
  eps_end: 0.02
  eps_frames: 100000
eval:
  every_frames: 20000
