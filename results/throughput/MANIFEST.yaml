# Files of results/throughput/ and the commands that wrote them (sdqn_torchrl/provenance.py).
# guided_1agv_<p>/, paper_1agv_bf16/ and logs/: archived from their run directories (ARCHIVE.json).
docs: [README.md]
commands:
  - run: python benchmarks/bench_training.py --collector single multi_async --agvs 1 8 --rounds 2 --out-collectors results/throughput/collectors.md
    writes: [collectors.md]
  - run: python benchmarks/bench_training.py --collector single multi_async --agvs 1 --rounds 2 --learner before after --out-collectors results/throughput/learner_per_batch.md
    writes: [learner_per_batch.md]
  - run: python benchmarks/bench_update_variants.py --compile --out results/throughput/update_variants.md
    writes: [update_variants.md]
  - run: python benchmarks/bench_allocator.py --out results/throughput/allocator.md
    writes: [allocator.md]
  - run: python benchmarks/trace_stuck_job.py --policy /work/wt/throughput/runs/guided_1agv_bf16/policy.pt --experiment guided_1agv --stream test --job 4 > results/throughput/stuck_job_trace.txt
    writes: [stuck_job_trace.txt]
