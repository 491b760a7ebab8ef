# The paper's 16x16 warehouse, 100 pods, 4 picking stations.
layout: paper
num_agvs: 1
num_envs: 16
max_steps: 18000
num_actions: 5
goal_reward: 1.0
collision_reward: -1.0
station_assignment: random
# mask moves that strand a loaded AGV (our extension of the paper's rules)
mask_stranding: true
