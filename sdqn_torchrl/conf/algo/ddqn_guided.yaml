# DDQN guided by the shortest-path planner: behaviour cloning on planner-labelled states
# (demonstrations, then the learner's own states: DAgger), then DDQN fine-tuning with a DQfD
# large-margin loss towards the planner's action. Schema: GuidedDDQNConfig (DDQNConfig's keys,
# whose defaults are ddqn.yaml's, plus the guidance keys).
defaults:
  - /schema/algo/ddqn_guided@_here_
  - _self_
demo_frames: 4096
bc_updates: 6000
bc_lr: 1.0e-3
bc_batch_size: 128
margin_weight: 1.0
margin: 0.8
lr: 1.0e-4
eps_start: 0.05
eps_end: 0.01
eps_frames: 50000
init_random_frames: 0
