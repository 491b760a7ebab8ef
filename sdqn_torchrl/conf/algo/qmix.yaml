# QMIX: the AGVs' Q-values mixed monotonically by torchrl's QMixer, whose hypernetwork reads the
# warehouse's global state (training/global_state.py); VDN's loop, loss and replay otherwise.
# Schema: sdqn_torchrl/config/algo.py QMIXConfig (a key of another algorithm is an error).
defaults:
  - /schema/algo/qmix@_here_
  - _self_
name: qmix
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
mixing_embed_dim: 32
