# Files of results/fleet_finetune/ and the commands that wrote them (sdqn_torchrl/provenance.py).
# The run folders (2agv_before/, 2agv_lr1e-5/, ...) are archived from runs/finetune_* with
# sdqn-archive (their ARCHIVE.json: source, SHA-256, config, command).
docs: [README.md]
scripts: [eval_test.sh]
commands:
  - run: >-
      python benchmarks/finetune_report.py --runs results/fleet_finetune/2agv_lr1e-5
      results/fleet_finetune/2agv_lr1e-4 results/fleet_finetune/4agv_lr1e-5
      results/fleet_finetune/8agv_lr1e-5 results/fleet_finetune/8agv_lr1e-4
      --labels "2 AGVs, lr 1e-5" "2 AGVs, lr 1e-4" "4 AGVs, lr 1e-5" "8 AGVs, lr 1e-5" "8 AGVs, lr 1e-4"
      --before results/fleet_finetune/2agv_before results/fleet_finetune/4agv_before
      results/fleet_finetune/8agv_before --before-labels "2 AGVs" "4 AGVs" "8 AGVs"
      --out results/fleet_finetune/summary.md --out-plot results/fleet_finetune/validation_curve.png
    writes: [summary.md, validation_curve.png]
