# Files of results/protocol_1agv/ (and bj_student/) with the commands that wrote them
# (sdqn_torchrl/provenance.py). trajectories/dataset.json, bj_student/{distill.json, student.pt,
# trajectories/dataset.json}: archived (ARCHIVE.json). The converts and evaluations below were
# re-run here in place on 2026-12-15 and rewrote every file byte-identically to the first runs in
# scratch directories (whose copies had been archived first; their records were then dropped with
# sdqn-archive out=results/protocol_1agv forget=[...]). The export ran here for the first time.
docs: [README.md]
commands:
  - run: ln -s ../guided_1agv/policy_best.pt results/protocol_1agv/policy.pt
    writes: [policy.pt]
    note: the teacher (guided 1-AGV, policy_best.pt)
  - run: ln -s ../snn_1agv_v8/student.pt results/protocol_1agv/student.pt
    writes: [student.pt]
    note: student 7
  - run: sdqn-convert experiment=guided_1agv source=results/protocol_1agv progress=false threads=1 collect.num_states=30000 collect.seed=2027 convert.sweep_states=0 "convert.sweep_scales=[]" "convert.sweep_timesteps=[]" "convert.sweep_spike_modes=[multi]"
    writes: [snn.json]
  - run: sdqn-convert experiment=guided_1agv source=results/protocol_1agv progress=false threads=1 collect.num_states=30000 collect.seed=2027 convert.sweep_states=2000 convert.sweep_timesteps_states=500 "convert.sweep_timesteps=[1,2,4,8,16]" "convert.sweep_spike_modes=[multi]" convert.output_suffix=_table2_multi
    writes: [conversion_table2_multi.csv, conversion_table2_multi.md, cr_vs_timesteps_table2_multi.png, snn_table2_multi.json]
  - run: sdqn-convert experiment=guided_1agv source=results/protocol_1agv progress=false threads=1 collect.num_states=30000 collect.seed=2027 convert.sweep_states=2000 "convert.sweep_timesteps=[]" "convert.sweep_spike_modes=[single]" convert.output_suffix=_table2_single
    writes: [conversion_table2_single.csv, conversion_table2_single.md, snn_table2_single.json]
  - run: sdqn-eval experiment=guided_1agv source=results/protocol_1agv progress=false threads=1 policy=ann eval.output_suffix=_teacher
    writes: [evaluation_teacher.json]
  - run: sdqn-eval experiment=guided_1agv source=results/protocol_1agv progress=false threads=1 policy=student eval.output_suffix=_student
    writes: [evaluation_student.json]
  - run: sdqn-eval experiment=guided_1agv source=results/protocol_1agv progress=false threads=1 policy=snn eval.output_suffix=_snn_stop
    writes: [evaluation_snn_stop.json]
  - run: sdqn-eval experiment=guided_1agv source=results/protocol_1agv progress=false threads=1 policy=snn eval.safety_fallback=best_safe eval.output_suffix=_snn_best_safe
    writes: [evaluation_snn_best_safe.json]
  - run: sdqn-export experiment=guided_1agv source=results/protocol_1agv progress=false threads=1 collect.num_states=30000 collect.seed=2027
    writes: [export/energy.md, export/export.json, export/policy.nir, export/speck_report.md]
    note: 2026-12-15, nice 10, load average ~8 (its latency rows are not comparable with an idle machine)
  - run: python benchmarks/protocol_report.py --run results/protocol_1agv --table2 _table2_multi _table2_single --out results/protocol_1agv/summary.md
    writes: [summary.md]
  - run: python benchmarks/bench_snn_latency.py --threads 1 --rounds 3 --small-batch-calls 20 --no-sinabs --out results/protocol_1agv/snn_latency.md
    writes: [snn_latency.md]
  - run: ln -s ../../guided_1agv/policy_best.pt results/protocol_1agv/bj_student/policy.pt
    writes: [bj_student/policy.pt]
  - run: sdqn-convert experiment=guided_1agv source=results/protocol_1agv/bj_student progress=false threads=1 collect.num_states=30000 collect.seed=2027 convert.sweep_states=0 "convert.sweep_scales=[]" "convert.sweep_timesteps=[]" "convert.sweep_spike_modes=[multi]"
    writes: [bj_student/snn.json]
  - run: sdqn-eval experiment=guided_1agv source=results/protocol_1agv/bj_student progress=false threads=1 collect.num_states=30000 collect.seed=2027 policy=snn eval.output_suffix=_snn_stop
    writes: [bj_student/evaluation_snn_stop.json]
