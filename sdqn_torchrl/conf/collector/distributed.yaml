# torchrl's DistributedCollector over torch.distributed (gloo on CPU). launcher: mp = local
# processes over loopback; submitit = one SLURM job per collection node (executor parameters
# in slurm, e.g. {timeout_min: 120, slurm_partition: cpu, cpus_per_task: 2}); submitit_delayed =
# the nodes are started from the learner's job (clusters that cannot submit from a job).
name: distributed
num_workers: 2
backend: gloo
launcher: mp
tcp_port: 10003
sync: true  # one batch = frames_per_batch / num_workers frames from every node
slurm: {}
