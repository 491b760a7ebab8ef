# @package _global_
# Shielded RL from scratch with 4 AGVs: the recipe of shielded_8agv.yaml (read it).
defaults:
  - shielded_8agv
  - _self_
experiment: shielded_4agv
env:
  num_agvs: 4
