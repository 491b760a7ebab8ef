backend: none
project: sdqn-torchrl
log_every_frames: 2000
