# Files of results/guided_1agv/ and the commands that wrote them (sdqn_torchrl/provenance.py).
docs: [README.md]
commands:
  - run: OMP_NUM_THREADS=2 sdqn-train experiment=guided_1agv progress=false hydra.run.dir=results/guided_1agv
    writes: [eval.csv, policy_best.pt, learning_curve.png]
    copied_from: a run directory outside the repository (2026-12-13, gone)
    note: >-
      Stopped with SIGINT at 103,680 frames. policy_best.pt (the 63,488-frame weights, the teacher
      of every 1-AGV SNN) was committed as results/snn_1agv/policy.pt and moved here unchanged
      (git mv, 2026-12-15); results/snn_1agv/policy.pt is now a link to it. learning_curve.png was
      redrawn in commit d798d50 from eval.csv by the trainer's own plotting code: byte-identical to
      what sdqn-train writes for these rows (checked 2026-12-15 with training.dqn._plot_curve).
