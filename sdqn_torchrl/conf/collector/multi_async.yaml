# torchrl's MultiAsyncCollector: num_workers processes collect while the learner updates;
# each batch (algo.frames_per_batch frames) comes from whichever worker is ready first
name: multi_async
num_workers: 1
