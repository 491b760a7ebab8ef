# VDN: the AGVs' Q-values summed into the team's (torchrl VDNMixer + QMixerLoss), DQN on the
# team reward, one Q-network shared by all AGVs.
# Schema: sdqn_torchrl/config/algo.py VDNConfig (a key of another algorithm is an error).
defaults:
  - /schema/algo/vdn@_here_
  - _self_
name: vdn
total_frames: 200000
frames_per_batch: 128
init_random_frames: 2000
buffer_size: 20000
batch_size: 32
updates_per_batch: 2
lr: 5.0e-4
gamma: 0.95
loss_function: smooth_l1
target_update: hard
hard_update_interval: 300
tau: 0.005
eps_start: 1.0
eps_end: 0.02
eps_frames: 60000
