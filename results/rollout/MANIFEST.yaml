# Files of results/rollout/ and the commands that wrote them (sdqn_torchrl/provenance.py).
# Each command also writes <out>.gif (and .mp4 with imageio-ffmpeg); those stay out of git.
docs: [README.md]
commands:
  - run: >-
      sdqn-rollout experiment=guided_1agv source=results/protocol_1agv policy=snn rollout.steps=225
      eval.safety_fallback=best_safe rollout.job_seed=12345 rollout.out=results/rollout/snn_1agv threads=1
    writes: [snn_1agv.png]
    note: >-
      first drawn from a scratch run/ holding the same teacher, student 7 and SNN settings (T=4, k=7,
      multi-spike); this command redraws it byte-identically (checked 2026-12-15)
  - run: >-
      sdqn-rollout policy=planner planner=pibt env.num_agvs=8 rollout.steps=120
      rollout.job_seed=12345 rollout.out=results/rollout/pibt_8agv threads=1
    writes: [pibt_8agv.png]
  - run: >-
      sdqn-rollout policy=planner planner=pibt env.num_agvs=8 rollout.steps=0 rollout.every=5
      rollout.job_seed=12345 rollout.out=results/rollout/pibt_8agv_job threads=1
    writes: [pibt_8agv_job.png]
