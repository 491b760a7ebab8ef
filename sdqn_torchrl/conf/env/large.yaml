# 32x32 warehouse, 400 pods, 8 stations (scale work). PaperQNet's last pooling adapts to 8x8.
layout: large
num_agvs: 8
num_envs: 16
max_steps: 40000
num_actions: 5
goal_reward: 1.0
collision_reward: -1.0
station_assignment: random
# mask moves that strand a loaded AGV (our extension of the paper's rules)
mask_stranding: true
