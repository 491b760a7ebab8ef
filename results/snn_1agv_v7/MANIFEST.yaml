# Files of results/snn_1agv_v7/ and the commands that wrote them (sdqn_torchrl/provenance.py).
# Made before the convention: every command ran in a run directory that is gone (<run7> below), and
# its outputs were copied here unchanged under the names the command writes (copied_from).
# Copies that had been renamed by hand were removed: results/HISTORY.md names them and their commit.
docs:
- README.md
commands:
- run: sdqn-distill experiment=guided_1agv source=results/snn_1agv_v7 progress=false threads=1 collect.num_states=100000
    collect.seed=778 distill.init_from=student distill.epochs=10 distill.lr=2e-4 distill.lr_schedule=cosine
    distill.snn_epochs=1 distill.snn_lr=1e-4
  writes:
  - trajectories/dataset.json
  - student.pt
  - distill.json
  copied_from: a run directory outside the repository (<run7>, 2026-12-13; gone)
  note: the collection (trajectories/) is the one of snn_1agv_v6 (same collect settings)
- run: sdqn-eval experiment=guided_1agv source=results/snn_1agv_v7 progress=false threads=1 collect.num_states=100000
    collect.seed=778 policy=student
  writes:
  - evaluation.json
  copied_from: a run directory outside the repository (<run7>, 2026-12-13; gone)
  note: evaluation.json also holds the other policies' rows (each sdqn-eval adds its policy); README lists
    every eval command
- run: sdqn-export experiment=guided_1agv source=results/snn_1agv_v7 progress=false threads=1 collect.num_states=100000
    collect.seed=778
  writes:
  - export/energy.md
  - export/export.json
  - export/policy.nir
  - export/speck_report.md
  copied_from: a run directory outside the repository (<run7>, 2026-12-13; gone)
