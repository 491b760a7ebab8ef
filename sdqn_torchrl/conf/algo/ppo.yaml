# PPO baseline (torchrl ClipPPOLoss + GAE), actor and critic on the paper's trunk.
# Schema: sdqn_torchrl/config/algo.py PPOConfig (a key of another algorithm is an error).
defaults:
  - /schema/algo/ppo@_here_
  - _self_
name: ppo
total_frames: 200000
frames_per_batch: 2048
lr: 3.0e-4
gamma: 0.95
gae_lambda: 0.95
clip_epsilon: 0.2
entropy_coef: 0.01
critic_coef: 0.5
ppo_epochs: 4
minibatch_size: 256
