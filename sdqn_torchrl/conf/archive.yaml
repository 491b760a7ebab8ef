# sdqn-archive: copy named artefacts of a run into a results folder, with provenance.
# Schema: sdqn_torchrl/config/ (ArchiveConfig). Paths are relative to the current directory.
#   sdqn-archive source=runs/guided_8agv_rich out=results/fleet_8agv/train_9planes \
#       files=[eval.csv,learning_curve.png,config.json]
defaults:
  - base_archive
  - override hydra/job_logging: stdout  # no <app>.log file in the current directory
  - _self_

source: null
out: null
files: []
overwrite: false
forget: []

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
