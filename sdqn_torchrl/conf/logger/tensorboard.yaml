backend: tensorboard
project: sdqn-torchrl
log_every_frames: 2000
