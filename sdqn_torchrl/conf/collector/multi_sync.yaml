# torchrl's MultiSyncCollector: num_workers processes, each with its own env.num_envs
# warehouses; one batch = algo.frames_per_batch frames split over the workers
name: multi_sync
num_workers: 2
