# Files of results/fleet_finetune/ and the commands that wrote them (sdqn_torchrl/provenance.py).
# The run folders (2agv_before/, 2agv_lr1e-5/, ...) are archived from runs/finetune_* with
# sdqn-archive (their ARCHIVE.json: source, SHA-256, config, command).
docs: [README.md]
scripts: [eval_test.sh]
