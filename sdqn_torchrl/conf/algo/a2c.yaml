# Advantage actor-critic baseline (torchrl A2CLoss + GAE).
# Schema: sdqn_torchrl/config/algo.py A2CConfig (a key of another algorithm is an error).
defaults:
  - /schema/algo/a2c@_here_
  - _self_
name: a2c
total_frames: 200000
frames_per_batch: 512
lr: 3.0e-4
gamma: 0.95
gae_lambda: 0.95
entropy_coef: 0.01
critic_coef: 0.5
