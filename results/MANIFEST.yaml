# Every file of results/ that no deeper MANIFEST.yaml covers, with the command that wrote it.
# Convention and checker: sdqn_torchrl/provenance.py, tests/test_results_manifest.py.
# Archived files (kill_loop_attempt1.log) are recorded in ARCHIVE.json; soak/ holds the earlier soak runs' own outputs.
docs:
  - HISTORY.md      # pre-protocol tables moved out of the README, with the commits that held removed files
scripts:
  - fleet_stages.sh
  - fleet_stages_short.sh
  - fleet_stages_v2.sh
  - fleet_mix_eval.sh
  - fleet_mix_snn.sh
  - paper_cl_runs.sh
  - algo_compare_runs.sh
  - run_budget.sh     # sourced by the two run scripts above
commands:
  - run: python benchmarks/teacher_behind_shield.py --agvs 8 4 --jobs 3 --out results/teacher_behind_shield.md
    writes: [teacher_behind_shield.md]
  - run: python benchmarks/teacher_behind_shield.py --agvs 8 --jobs 10 --teachers pibt token_passing token_passing_zones --no-old --out results/teacher_behind_shield_10jobs.md
    writes: [teacher_behind_shield_10jobs.md]
  - run: python benchmarks/shielded_curve.py results/shielded_rl/from_scratch_2agv results/shielded_rl/from_scratch_4agv results/shielded_rl/from_scratch_8agv results/shielded_rl/finetune_8agv --out results/shielded_rl/curves.md
    writes: [shielded_rl/curves.md, shielded_rl/curves.png]
    note: the two run folders are sdqn-archive copies (ARCHIVE.json) of sdqn-train experiment=shielded_8agv and experiment=shielded_finetune_8agv collector=single, both stopped by SIGINT
  - run: nice -n 5 python benchmarks/learned_vs_planners.py --agvs 8 --jobs 10 --policies pibt token_passing ann --shields pibt --planner-seeds 5 --source 8=results/shielded_rl/from_scratch_8agv --override 8=eval.pibt_mode=replan --override 8=eval.pibt_age_fallback=null --out results/shielded_rl/test_jobs_8agv.md
    note: from_scratch_8agv is an sdqn-archive copy of sdqn-train experiment=shielded_8agv, stopped by SIGINT at 833,536 frames, resumed with resume=runs/shielded_8agv (without its replay buffer, save_buffer=false) and stopped by SIGINT at 1,301,376 frames
    writes: [shielded_rl/test_jobs_8agv.md, shielded_rl/test_jobs_8agv.json]
  - run: nice -n 5 python benchmarks/learned_vs_planners.py --agvs 2 --jobs 10 --policies pibt token_passing ann --shields pibt --planner-seeds 5 --source 2=results/shielded_rl/from_scratch_2agv --override 2=eval.pibt_mode=replan --override 2=eval.pibt_age_fallback=null --out results/shielded_rl/test_jobs_2agv.md
    writes: [shielded_rl/test_jobs_2agv.md, shielded_rl/test_jobs_2agv.json]
    note: from_scratch_2agv is an sdqn-archive copy of sdqn-train experiment=shielded_2agv algo.total_frames=400000 eval.every_frames=50000 checkpoint_every_frames=50000
  - run: nice -n 5 python benchmarks/learned_vs_planners.py --agvs 4 --jobs 10 --policies pibt token_passing ann --shields pibt --planner-seeds 5 --source 4=results/shielded_rl/from_scratch_4agv --override 4=eval.pibt_mode=replan --override 4=eval.pibt_age_fallback=null --out results/shielded_rl/test_jobs_4agv.md
    writes: [shielded_rl/test_jobs_4agv.md, shielded_rl/test_jobs_4agv.json]
    note: from_scratch_4agv is an sdqn-archive copy of sdqn-train experiment=shielded_4agv algo.total_frames=500000 eval.every_frames=50000 checkpoint_every_frames=50000 hydra.run.dir=runs/shielded_4agv
  - run: nice -n 5 python benchmarks/learned_vs_planners.py --agvs 2 4 --jobs 10 --policies pibt token_passing token_passing_zones ann snn --shields pibt --planner-seeds 5 --shield-seeds 3 --source 2=results/shielded_rl/from_scratch_2agv --snn-source 2=results/shielded_rl/snn_2agv --override 2=eval.pibt_mode=minimal --override 2=eval.pibt_preference=distance_first --override 2=eval.pibt_age_fallback=null --source 4=results/shielded_rl/from_scratch_4agv --snn-source 4=results/shielded_rl/snn_4agv --override 4=eval.pibt_mode=minimal --override 4=eval.pibt_preference=distance_first --override 4=eval.pibt_age_fallback=null --out results/shielded_rl/vs_planners_2_4agv.md
    writes: [shielded_rl/vs_planners_2_4agv.md, shielded_rl/vs_planners_2_4agv.json]
    note: snn_2agv and snn_4agv are sdqn-archive copies of sdqn-distill + sdqn-convert on run directories holding from_scratch_2agv's / from_scratch_4agv's config.json and policy_best.pt, with source=<dir> progress=false threads=1 precision=fp32 collect.num_states=40000 collect.shield=true eval.pibt_mode=minimal eval.pibt_preference=distance_first eval.pibt_age_fallback=null (distill.epochs=4 distill.precision=fp32; convert.sweep_spike_modes=[multi] convert.sweep_states=2000 convert.sweep_timesteps=[1,2,4,8,16,32] convert.sweep_timesteps_states=500)
  - run: nice -n 5 python benchmarks/learned_vs_planners.py --agvs 8 --jobs 10 --policies pibt token_passing token_passing_zones ann snn --shields pibt --planner-seeds 5 --shield-seeds 3 --source 8=results/shielded_rl/tiebreak_8agv --snn-source 8=results/shielded_rl/snn_tiebreak_8agv --override 8=eval.pibt_mode=minimal --override 8=eval.pibt_preference=distance_first --override 8=eval.pibt_age_fallback=null --out results/shielded_rl/vs_planners_8agv.md
    writes: [shielded_rl/vs_planners_8agv.md, shielded_rl/vs_planners_8agv.json]
    note: tiebreak_8agv is an sdqn-archive copy of sdqn-train experiment=shielded_8agv precision=fp32 algo.init_from=runs/rl_8agv (a copy of results/shielded_rl/from_scratch_8agv's config.json and policy_best.pt) eval.pibt_preference=distance_first eval.pibt_mode=minimal algo.total_frames=600000 algo.lr=1.0e-4 algo.eps_start=0.2 algo.eps_end=0.05 algo.eps_frames=100000 eval.jobs=10 eval.every_frames=50000 checkpoint_every_frames=50000 (the keys of experiment=shielded_tiebreak_8agv), trained and validated before the shield's frozen-env escape existed, stopped by SIGINT at 265,856 frames; snn_tiebreak_8agv is an sdqn-archive copy of sdqn-distill (distill.epochs=4, then distill.epochs=12 distill.init_from=student, distill.precision=fp32) + sdqn-convert (as for snn_2agv) with source=<a run directory holding tiebreak_8agv's config.json and policy_best.pt> progress=false threads=1 precision=fp32 collect.num_states=40000 collect.shield=true
  - run: nice -n 5 python benchmarks/shielded_curve.py results/shielded_rl/tiebreak_8agv --out results/shielded_rl/tiebreak_curve.md
    writes: [shielded_rl/tiebreak_curve.md, shielded_rl/tiebreak_curve.png]
  - run: nice -n 5 python benchmarks/preference_order.py --net '2 AGVs, shielded DDQN=results/shielded_rl/from_scratch_2agv' --net '4 AGVs, shielded DDQN=results/shielded_rl/from_scratch_4agv' --net '8 AGVs, shielded DDQN=results/shielded_rl/from_scratch_8agv' --net '8 AGVs, DAgger student of PIBT=results/shielded_rl/from_scratch_8agv:results/fleet_8agv/policy.pt' --jobs 10 --out results/shielded_rl/preference_order.md
    writes: [shielded_rl/preference_order.md]
    note: results/fleet_8agv/policy.pt is the 8-AGV DAgger network (its train_9planes/policy_best.pt)
  - run: nice -n 5 python benchmarks/teacher_ceiling.py results/shielded_rl/dagger_tpz_8agv results/shielded_rl/dagger_tp_8agv --out results/shielded_rl/teacher_ceiling.md
    writes: [shielded_rl/teacher_ceiling.md]
    note: dagger_tpz_8agv / dagger_tp_8agv are sdqn-archive copies of sdqn-train experiment=guided_8agv algo.teacher=token_passing_zones / token_passing encoder.pod_map=true encoder.others_loaded=true encoder.others_targets=true encoder.higher_priority=true, both stopped by SIGINT (18 and 19 DAgger rounds)
  - run: nice -n 10 python benchmarks/marl_table.py --agvs 2 8 --frames 2=40000 8=10240 --eval-every 8=10240 --train-shields pibt none --out results/marl/README.md
    writes: [marl/README.md, marl/README.json, marl/README.csv]
    note: the table of the runs in marl/<learner>_<n>agv_pibt, sdqn-archive copies (ARCHIVE.json) made by the same script with --train --archive --no-table, one run after another (their training commands are in README.md); the 2-AGV ddqn, vdn, qmix and ippo runs were trained by earlier invocations of it with another 8-AGV budget (8=20000, 8=20480; the driver was restarted to fit the time), whose 2-AGV training commands are the same; the runs without the shield (<learner>_<n>agv_none) were not trained (time), the table lists them as not trained
  - run: python benchmarks/quickstart_time.py --seeds 0 1 2 --out results/quickstart.md
    writes: [quickstart.md]
    note: the README's main job timed over three seeds on an idle machine; quickstart/ holds an earlier run's archived artefacts
  - run: nice -n 15 python benchmarks/soak.py --agent-steps 1e7 --train-minutes 30 --sample-seconds 15 --policies random random+filter shortest_path+filter pibt+filter --train-args experiment=paper_1agv logger=none algo.buffer_size=5000 --out results/soak.md
    writes: [soak.md, soak.rss.csv]
    note: run from the reliability2 worktree (its absolute --out path is on the file's first line), 2026-12-15
  - run: nice -n 15 python benchmarks/kill_loop.py --rounds 10 --out results/kill_loop.md
    writes: [kill_loop.md]
    note: run from the reliability2 worktree (absolute --out path on the file's first line), 2026-12-15
  - run: python benchmarks/bench_env.py
    writes: [bench_env.md]
  - run: python benchmarks/bench_transforms.py
    writes: [bench_transforms.md]
  - run: python benchmarks/bench_planner.py
    writes: [bench_planner.md]
  - run: OMP_NUM_THREADS=1 python benchmarks/bench_training.py --agvs 1 8 2 4 --collect-batches 10 --updates 10 --rounds 2
    writes: [bench_training.md]
  - run: python benchmarks/planner_job.py
    writes: [planner_job.md, planner_job.csv]
  - run: python benchmarks/planner_job.py --planners pibt token_passing --rows grid64:128 --out results/planner_job_grid64.md
    writes: [planner_job_grid64.md, planner_job_grid64.csv]
  - run: python benchmarks/pibt_jobs.py --grid
    writes: [pibt_jobs.md]
  - run: nice -n 10 python benchmarks/eval_overhead.py --out results/eval_overhead.md
    writes: [eval_overhead.md]
    note: run under flock /tmp/heavy.lock on the shared 2-core machine (a training run beside it); the load averages are in the file
  - run: nice -n 10 python benchmarks/learned_vs_planners.py --agvs 2 4 8 --jobs 10 --policies pibt token_passing token_passing_zones ann snn --planner-seeds 5 --out results/learned_vs_planners.md
    writes: [learned_vs_planners.md, learned_vs_planners.json]
  - run: python benchmarks/bench_snn_latency.py
    writes: [snn_latency.md]
    note: an earlier version of the script (untrained network, synthetic planes), 2026-12-13
