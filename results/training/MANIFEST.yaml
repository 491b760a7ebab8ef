# Files of results/training/ and the commands that wrote them (sdqn_torchrl/provenance.py).
# The runs themselves (2026-12-13) are gone. Their evaluation logs were committed under new names
# (paper_1agv_eval.csv, multi_agv/paper_<n>agv_eval.csv, paper_1agv_curve.png) and were moved
# back, unchanged (git mv, 2026-12-15), to the paths the commands below write.
docs: [README.md, profile.md]
commands:
  - run: OMP_NUM_THREADS=1 sdqn-train experiment=paper_1agv seed=0 threads=1 progress=false resume=results/training/paper_1agv
    writes: [paper_1agv/eval.csv, paper_1agv/learning_curve.png, paper_1agv/policy_best.pt]
    copied_from: /work/runs/paper_1agv_s0 (started with hydra.run.dir=/work/runs/paper_1agv_s0, resumed once; gone)
    note: >-
      eval.csv and learning_curve.png are the resumed run's last (1.75 M frames); the PNG is
      byte-identical to what the trainer's plotting code draws from eval.csv (checked 2026-12-15).
      policy_best.pt (the 1.45 M-frame evaluation) was committed as results/snn_unguided_1agv/policy.pt
      and moved here unchanged; that path is now a link to it.
  - run: OMP_NUM_THREADS=1 sdqn-train experiment=paper_2agv seed=0 threads=1 progress=false algo.total_frames=150000 eval.jobs=2 eval.every_frames=50000 hydra.run.dir=results/training/multi_agv/paper_2agv
    writes: [multi_agv/paper_2agv/eval.csv]
    copied_from: a run directory outside the repository (gone)
  - run: OMP_NUM_THREADS=1 sdqn-train experiment=paper_4agv seed=0 threads=1 progress=false algo.total_frames=150000 eval.jobs=2 eval.every_frames=50000 hydra.run.dir=results/training/multi_agv/paper_4agv
    writes: [multi_agv/paper_4agv/eval.csv]
    copied_from: a run directory outside the repository (gone)
  - run: OMP_NUM_THREADS=1 sdqn-train experiment=paper_8agv seed=0 threads=1 progress=false algo.total_frames=150000 eval.jobs=2 eval.every_frames=50000 hydra.run.dir=results/training/multi_agv/paper_8agv
    writes: [multi_agv/paper_8agv/eval.csv]
    copied_from: a run directory outside the repository (gone)
  - run: OMP_NUM_THREADS=1 sdqn-train experiment=paper_1agv algo=ppo seed=0 threads=1 progress=false algo.total_frames=100000 eval.jobs=2 eval.every_frames=25000 hydra.run.dir=results/training/ppo_1agv
    writes: [ppo_1agv/eval.csv]
    copied_from: a run directory outside the repository (gone)
  - run: sdqn-compare /work/runs/paper_1agv_s0 --out results/training/paper_1agv_curves
    writes: [paper_1agv_curves.png, paper_1agv_curves.md]
    note: >-
      written in place from the (now gone) run directory (its path as in profile.md), whose logs/
      also held the training curves
  - run: sdqn-compare <cl1> <cl40> <stall> --labels "CL=1" "CL=40" "CL=40 + stall.steps=100" --max-frames 601000 --out results/training/cl_effect_1agv
    writes: [cl_effect_1agv.png, cl_effect_1agv.md]
    note: the three run directories (README) are gone; the command wrote these files in place
  - run: sdqn-compare <2agv> <4agv> <8agv> --labels "2 AGVs" "4 AGVs" "8 AGVs" --out results/training/multi_agv/compare
    writes: [multi_agv/compare.png, multi_agv/compare.md]
    note: the run directories are gone; the command wrote these files in place
  - run: py-spy record -p <pid of sdqn-train> -d 60 -r 50 -f raw -o results/training/paper_1agv_profile.raw.txt
    writes: [paper_1agv_profile.raw.txt]
