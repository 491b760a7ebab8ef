# MAPPO: PPO (torchrl ClipPPOLoss + GAE) with a centralised critic: each AGV's own planes and the
# warehouse's global state (training/global_state.py); the actor stays on each AGV's own planes.
# Schema: sdqn_torchrl/config/algo.py MAPPOConfig (a key of another algorithm is an error).
defaults:
  - /schema/algo/mappo@_here_
  - _self_
name: mappo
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
