# @package _global_
# Paper-faithful: unguided Double DQN + PER + target network, CL=40, 4 AGV(s), the paper's
# 5 observation planes.
experiment: paper_4agv
env:
  num_agvs: 4
  num_actions: 5
  num_envs: 16
collision:
  limit: 40
algo:
  total_frames: 2000000
eval:
  jobs: 5
  every_frames: 50000
