# A SLURM cluster (hydra-submitit-launcher): sdqn-train -m hydra/launcher=slurm hydra.launcher.partition=<p> ...
defaults:
  - submitit_slurm
timeout_min: 720
cpus_per_task: 4
mem_gb: 16
nodes: 1
tasks_per_node: 1
partition: null
