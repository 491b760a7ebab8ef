# @package _global_
# 1 AGV, CL=40, guided by the shortest-path planner (the 30-minute bar of issue 4).
defaults:
  - override /algo: ddqn_guided
experiment: guided_1agv
env:
  num_agvs: 1
  num_actions: 4
  num_envs: 32
encoder:
  pod_map: true
collision:
  limit: 40
algo:
  total_frames: 600000
  demo_frames: 2048
  bc_updates: 12000
  bc_updates_per_round: 100
  bc_batch_size: 64
eval:
  # validation jobs (eval.validation_seed): eval.csv, keep-best, stopping BC. 20, not 5: BC
  # hands over at the first evaluation that finishes every one, and a policy that finishes
  # 90% of jobs passes 5 of them 59% of the time, 20 of them 12% (batched: ~same CPU)
  jobs: 20
  test_jobs: 10  # test jobs (eval.test_seed): sdqn-eval / the pipeline's reported numbers
  every_frames: 20000
  max_steps: 8000
threads: 2
