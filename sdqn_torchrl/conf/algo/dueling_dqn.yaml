# Dueling DQN baseline: the ddqn stack with DuelingQNet. Schema: DuelingDQNConfig (DDQNConfig's
# keys, whose defaults are ddqn.yaml's).
defaults:
  - /schema/algo/dueling_dqn@_here_
  - _self_
name: dueling_dqn
