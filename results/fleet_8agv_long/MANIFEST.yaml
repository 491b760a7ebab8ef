# Files of results/fleet_8agv_long/ and the commands that wrote them (sdqn_torchrl/provenance.py).
# trajectories/dataset.json: archived from ../fleet_8agv (ARCHIVE.json); the states stay out of git.
# student.pt and distill.json were seeded from ../fleet_8agv and then rewritten by sdqn-distill.
docs: [README.md]
commands:
  - run: sdqn-distill experiment=guided_8agv source=results/fleet_8agv_long progress=false threads=2 encoder.pod_map=true encoder.others_loaded=true encoder.others_targets=true encoder.higher_priority=true env.num_envs=4 collect.num_states=40000 collect.shield=true distill.epochs=8 distill.init_from=student distill.lr_schedule=cosine distill.lr=3e-4
    writes: [student.pt, distill.json]
  - run: >-
      sdqn-convert experiment=guided_8agv source=results/fleet_8agv_long progress=false threads=2 encoder.pod_map=true encoder.others_loaded=true encoder.others_targets=true encoder.higher_priority=true env.num_envs=4 collect.num_states=40000 collect.shield=true convert.sweep_spike_modes=[multi] convert.sweep_states=2000
      convert.sweep_timesteps=[1,2,4,8,16,32] convert.sweep_timesteps_states=500
    writes: [conversion.csv, conversion.md, cr_vs_timesteps.png, snn.json]
