# Files of results/fleet_8agv/ and the commands that wrote them (sdqn_torchrl/provenance.py).
# train_5planes/ and train_9planes/: archived from the training runs (their ARCHIVE.json);
# policy.pt is a symbolic link to train_9planes/policy_best.pt (the network selected on the
# validation jobs), the input of the stages below.
docs: [README.md]
commands:
  - run: ln -s train_9planes/policy_best.pt results/fleet_8agv/policy.pt
    writes: [policy.pt]
  - run: >-
      python benchmarks/dagger_agreement.py
      --runs /work/wt/fleet-learning/runs/guided_8agv_5p /work/wt/fleet-learning/runs/guided_8agv_rich
      --labels "5 planes (paper)" "9 planes (+pod map, others loaded, others' targets, higher priority)"
      --out results/fleet_8agv/imitation_ceiling.md
    writes: [imitation_ceiling.md]
  - run: results/fleet_stages.sh 8 results/fleet_8agv 54321 encoder.pod_map=true encoder.others_loaded=true encoder.others_targets=true encoder.higher_priority=true env.num_envs=4
    writes: [trajectories/dataset.json, student.pt, distill.json, conversion.csv, conversion.md,
             cr_vs_timesteps.png, snn.json, shields.json, shields.md,
             export/energy.md, export/export.json, export/speck_report.md]
