# Dueling DQN baseline: the ddqn stack with DuelingQNet.
defaults:
  - ddqn
  - _self_
name: dueling_dqn
