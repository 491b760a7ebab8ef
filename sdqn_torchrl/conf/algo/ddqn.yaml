# Double DQN + prioritized replay + hard target updates (the paper's "DQN").
# Schema: sdqn_torchrl/config/algo.py DDQNConfig (a key of another algorithm is an error).
defaults:
  - /schema/algo/ddqn@_here_
  - _self_
name: ddqn
total_frames: 200000
frames_per_batch: 128
init_random_frames: 2000
buffer_size: 100000
batch_size: 64
updates_per_batch: 2
lr: 5.0e-4
gamma: 0.95
loss_function: smooth_l1
prioritized: true
alpha: 0.6
beta: 0.4
target_update: hard
hard_update_interval: 300
tau: 0.005
eps_start: 1.0
eps_end: 0.02
eps_frames: 60000
