# @package _global_
# sdqn-report: rebuild the paper's evidence into out_dir from existing runs (no training).
# Schema: sdqn_torchrl/config/ (ReportConfig). Paths are relative to the repository root.
defaults:
  - /base_report
  - override /hydra/job_logging: stdout  # no report.log in the current directory
  - _self_

out_dir: results/paper
timesteps: 4
scales: [1.0, 3.0, 5.0, 7.0]

# fleet size -> results folder, or a list of them newest first (each file from the first
# folder that has it; job rows merged by policy and shield); null: not run. fleet_*_v2: the
# 200k-state students; fleet_8agv_v4/v5: the SNN-aware fine-tuned 8-AGV student.
# These are the highest-CR SNNs (Table II's metric); the shortest fleets behind the PIBT shield
# are the shielded-DDQN SNNs of results/shielded_rl/ (lower CR), in the planners tables below.
fleet_runs:
  "1": results/protocol_1agv  # student 7 re-measured under the evaluation protocol
  "2": [results/fleet_2agv_v4/g_quantized, results/fleet_2agv_v3/snn_ft5, results/fleet_2agv_v3, results/fleet_2agv_v2, results/fleet_2agv]
  "4": results/fleet_4agv
  "8": [results/fleet_8agv_v4/v5, results/fleet_8agv_v4, results/fleet_8agv_v2, results/fleet_8agv]

# the CL figure: unguided DDQN runs (eval.csv of each), CL=1 vs CL=40 at one budget per fleet
# size (results/paper_cl/README.md). Entry keys: agvs, cl, eval_csv (a list is read newest
# first), max_frames (cut a longer run's curve at the other's budget), note (shown in the table).
cl_runs:
  # 1 AGV: the CL=1 run (1,000,064 frames) against the first 1,001,088 of the CL=40 run's 1.75 M
  - {agvs: 1, cl: 40, eval_csv: results/training/paper_1agv/eval.csv, max_frames: 1001088,
     note: "an earlier code version in fp32, seed 0; uninterrupted up to 1.02 M frames"}
  - {agvs: 1, cl: 1, eval_csv: results/paper_cl/paper_1agv_cl1/eval.csv}
  # 2 AGVs: both CLs with the same code and 1,000,064 frames each; 4/8 AGVs: 200,704 each
  - {agvs: 2, cl: 40, eval_csv: results/paper_cl/paper_2agv_cl40/eval.csv}
  - {agvs: 2, cl: 1, eval_csv: results/paper_cl/paper_2agv_cl1/eval.csv}
  - {agvs: 4, cl: 40, eval_csv: results/paper_cl/paper_4agv_cl40/eval.csv}
  - {agvs: 4, cl: 1, eval_csv: results/paper_cl/paper_4agv_cl1/eval.csv}
  - {agvs: 8, cl: 40, eval_csv: results/paper_cl/paper_8agv_cl40/eval.csv}
  - {agvs: 8, cl: 1, eval_csv: results/paper_cl/paper_8agv_cl1/eval.csv}

# the algorithm comparison (the paper: 1 AGV, CL=10): all four with collision.limit=10 and the
# same 150,000-frame budget (results/algo_compare/README.md). The older CL=40 runs
# (results/training/paper_1agv, results/training/ppo_1agv) ran other budgets: not in this figure.
algorithm_runs:
  DDQN: {cl: 10, eval_csv: results/algo_compare/ddqn_cl10/eval.csv}
  Dueling DQN: {cl: 10, eval_csv: results/algo_compare/dueling_dqn_cl10/eval.csv}
  PPO: {cl: 10, eval_csv: results/algo_compare/ppo_cl10/eval.csv}
  A2C: {cl: 10, eval_csv: results/algo_compare/a2c_cl10/eval.csv}

latency: results/snn_latency.md
# network and shield time per decision on the test jobs (benchmarks/learned_vs_planners.py)
decisions: results/learned_vs_planners.json
# planner tables, then the learned fleets against the planners on the same test jobs
# (benchmarks/learned_vs_planners.py: the DAgger networks; then the shielded-DDQN networks and
# their SNNs behind the distance-first PIBT shield, the fleets at or below PIBT) and the
# shielded DDQN curves (benchmarks/shielded_curve.py)
planners:
  - results/planner_job.md
  - results/learned_vs_planners.md
  - results/shielded_rl/vs_planners_2_4agv.md
  - results/shielded_rl/vs_planners_8agv.md
  - results/shielded_rl/curves.md
  - results/shielded_rl/tiebreak_curve.md

# The paper's own numbers (/work/shared/paper/sdqn-rmfs.tex, Tables I-III), as data.
paper:
  table1:
    - {layer: 1, components: 3x3 Conv, shape: 32x16x16}
    - {layer: 2, components: 3x3 Conv, shape: 32x16x16}
    - {layer: 3, components: 3x3 Conv + AvgPool, shape: 32x8x8}
    - {layer: 4, components: 3x3 Conv, shape: 64x8x8}
    - {layer: 5, components: 3x3 Conv + AvgPool, shape: 32x4x4}
    - {layer: 6, components: 3x3 Conv, shape: 128x4x4}
    - {layer: 7, components: 3x3 Conv + AvgPool, shape: 32x1x1}
    - {layer: 8, components: 1x1 Conv, shape: 512x1x1}
    - {layer: 9, components: 1x1 Conv, shape: 5(4)x1x1}
  # CR (%) at T=4 for k=1/3/5/7; job = completion degree (%) / action length for k=1/3/5/7
  table2:
    - {agvs: 1, distillation: false, cr: [27.04, 40.65, 55.21, 64.28], job: ["0.00 / --", "0.00 / --", "0.00 / --", "0.05 / --"]}
    - {agvs: 1, distillation: true, cr: [27.91, 54.45, 94.51, 99.60], job: ["0.00 / --", "45.65 / --", "100.00 / 3609.44", "100.00 / 3609.38"]}
    - {agvs: 2, distillation: false, cr: [28.87, 40.95, 55.06, 65.20], job: ["0.00 / --", "0.02 / --", "0.70 / --", "12.00 / --"]}
    - {agvs: 2, distillation: true, cr: [30.36, 78.58, 97.98, 99.44], job: ["0.00 / --", "91.71 / 4049.26", "97.94 / 3941.04", "93.17 / 3940.52"]}
    - {agvs: 4, distillation: false, cr: [26.50, 28.93, 38.80, 48.77], job: ["0.00 / --", "0.00 / --", "0.00 / --", "0.49 / --"]}
    - {agvs: 4, distillation: true, cr: [28.30, 65.57, 92.85, 97.87], job: ["0.00 / --", "99.98 / 3963.54", "99.96 / 4012.87", "99.94 / 4082.93"]}
    - {agvs: 8, distillation: false, cr: [28.26, 40.12, 55.21, 65.57], job: ["0.00 / --", "0.51 / --", "97.79 / 17999.70", "99.66 / 6462.03"]}
    - {agvs: 8, distillation: true, cr: [28.07, 71.32, 95.13, 97.84], job: ["0.00 / --", "99.33 / 6303.03", "99.67 / 5631.44", "99.64 / 5416.32"]}
  table3:
    - {agvs: 1, model: ANN, device: GPU, energy_mJ: "10.04", latency_ms: "0.13"}
    - {agvs: 1, model: SNN, device: GPU, energy_mJ: "188.47", latency_ms: "2.42"}
    - {agvs: 1, model: SNN, device: Speck, energy_mJ: "0.89e-3", latency_ms: "0.061"}
    - {agvs: 2, model: ANN, device: GPU, energy_mJ: "10.73", latency_ms: "0.14"}
    - {agvs: 2, model: SNN, device: GPU, energy_mJ: "184.74", latency_ms: "2.44"}
    - {agvs: 2, model: SNN, device: Speck, energy_mJ: "1.53e-3", latency_ms: "0.079"}
    - {agvs: 4, model: ANN, device: GPU, energy_mJ: "10.42", latency_ms: "0.13"}
    - {agvs: 4, model: SNN, device: GPU, energy_mJ: "186.85", latency_ms: "2.41"}
    - {agvs: 4, model: SNN, device: Speck, energy_mJ: "1.21e-3", latency_ms: "0.066"}
    - {agvs: 8, model: ANN, device: GPU, energy_mJ: "10.26", latency_ms: "0.13"}
    - {agvs: 8, model: SNN, device: GPU, energy_mJ: "182.80", latency_ms: "2.44"}
    - {agvs: 8, model: SNN, device: Speck, energy_mJ: "1.95e-3", latency_ms: "0.068"}

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
