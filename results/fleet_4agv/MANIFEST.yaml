# Files of results/fleet_4agv/ and the commands that wrote them (sdqn_torchrl/provenance.py).
# train/: archived from the training run (train/ARCHIVE.json); policy.pt is a symbolic link to
# train/policy_best.pt (selected on the validation jobs), the input of the stages below.
docs: [README.md]
commands:
  - run: ln -s train/policy_best.pt results/fleet_4agv/policy.pt
    writes: [policy.pt]
  - run: >-
      python benchmarks/dagger_agreement.py --runs /work/wt/fleet-learning/runs/guided_4agv_rich
      --labels "9 planes, warm start from the 8-AGV network" --out results/fleet_4agv/imitation_ceiling.md
    writes: [imitation_ceiling.md]
  - run: results/fleet_stages.sh 4 results/fleet_4agv 54321 encoder.pod_map=true encoder.others_loaded=true encoder.others_targets=true encoder.higher_priority=true env.num_envs=8
    writes: [trajectories/dataset.json, student.pt, distill.json, conversion.csv, conversion.md,
             cr_vs_timesteps.png, snn.json, shields.json, shields.md,
             export/energy.md, export/export.json, export/speck_report.md]
