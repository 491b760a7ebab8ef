# @package _global_
# Shielded RL from scratch with 2 AGVs: the recipe of shielded_8agv.yaml (read it).
defaults:
  - shielded_8agv
  - _self_
experiment: shielded_2agv
env:
  num_agvs: 2
