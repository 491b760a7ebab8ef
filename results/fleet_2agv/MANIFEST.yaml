# Files of results/fleet_2agv/ and the commands that wrote them (sdqn_torchrl/provenance.py).
# train/: archived from the training run (train/ARCHIVE.json); policy.pt is a symbolic link to
# train/policy_best.pt (selected on the validation jobs), the input of the stages below.
docs: [README.md]
commands:
  - run: ln -s train/policy_best.pt results/fleet_2agv/policy.pt
    writes: [policy.pt]
  - run: >-
      python benchmarks/dagger_agreement.py --runs /work/wt/fleet-learning/runs/guided_2agv_rich
      --labels "9 planes, warm start from the 4-AGV network" --out results/fleet_2agv/imitation_ceiling.md
    writes: [imitation_ceiling.md]
  - run: results/fleet_stages.sh 2 results/fleet_2agv 54321 encoder.pod_map=true encoder.others_loaded=true encoder.others_targets=true encoder.higher_priority=true env.num_envs=8
    writes: [trajectories/dataset.json]
    note: stopped after its collection (the session's deadline)
  - run: results/fleet_stages_short.sh 2 results/fleet_2agv 54321 encoder.pod_map=true encoder.others_loaded=true encoder.others_targets=true encoder.higher_priority=true env.num_envs=8
    writes: [student.pt, distill.json, conversion.csv, conversion.md, cr_vs_timesteps.png,
             snn.json, shields.json, shields.md]
