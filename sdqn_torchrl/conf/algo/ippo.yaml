# IPPO: independent PPO (torchrl ClipPPOLoss + GAE), one actor and one critic shared by all AGVs,
# the critic on each AGV's own planes (a decentralised critic; algo=ppo's loop).
# Schema: sdqn_torchrl/config/algo.py IPPOConfig (a key of another algorithm is an error).
defaults:
  - /schema/algo/ippo@_here_
  - _self_
name: ippo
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
