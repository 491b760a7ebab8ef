# @package _global_
# Learned tie-breaks, 8 AGVs: shielded DDQN fine-tuning of the from-scratch 8-AGV network
# (results/shielded_rl/from_scratch_8agv) behind the distance-first PIBT shield: every busy AGV
# takes a shortest move, the network's action values choose which one (PIBT whose random
# tie-breaks are learned). The recipe of shielded_8agv.yaml otherwise (read it). The network is
# scored on the validation jobs before the first update and keep-best (policy_best.pt) replaces
# it only by a better score. The replay stores the executed action; the DDQN target still takes
# the max over all five actions, of which the shield executes only the shortest ones, so the
# values are a guide for the tie-breaks, judged by the validation jobs only.
defaults:
  - shielded_8agv
  - _self_
experiment: shielded_tiebreak_8agv
precision: fp32  # the validation scores that keep-best compares are the deployed fp32 network's
algo:
  init_from: results/shielded_rl/from_scratch_8agv
  total_frames: 600000
  lr: 1.0e-4
  eps_start: 0.2  # exploration only among shortest moves: the shield executes no other
  eps_end: 0.05
  eps_frames: 100000
eval:
  jobs: 10
  every_frames: 50000
  pibt_mode: minimal
  pibt_preference: distance_first
checkpoint_every_frames: 50000
