# torchrl's Collector in the learner's process: collection and updates take turns (default)
name: single
num_workers: 1
