# Files of results/snn_1agv/ and the commands that wrote them (sdqn_torchrl/provenance.py).
# Made before the convention: every command ran in a run directory that is gone (<run> below), and
# its outputs were copied here unchanged under the names the command writes (copied_from).
# Copies that had been renamed by hand were removed: results/HISTORY.md names them and their commit.
docs:
- README.md
commands:
- run: sdqn-distill experiment=guided_1agv source=results/snn_1agv collect.num_states=40000 distill.epochs=4
    convert.sweep_states=2000 convert.sweep_timesteps_states=1000
  writes:
  - trajectories/dataset.json
  - student.pt
  - distill.json
  copied_from: a run directory outside the repository (<run>, 2026-12-13; gone)
- run: sdqn-convert experiment=guided_1agv source=results/snn_1agv collect.num_states=40000 distill.epochs=4
    convert.sweep_states=2000 convert.sweep_timesteps_states=1000
  writes:
  - conversion.csv
  - conversion.md
  - cr_vs_timesteps.png
  - snn.json
  copied_from: a run directory outside the repository (<run>, 2026-12-13; gone)
- run: sdqn-eval experiment=guided_1agv source=results/snn_1agv collect.num_states=40000 distill.epochs=4
    convert.sweep_states=2000 convert.sweep_timesteps_states=1000 policy=ann
  writes:
  - evaluation.json
  copied_from: a run directory outside the repository (<run>, 2026-12-13; gone)
  note: evaluation.json also holds the other policies' rows (each sdqn-eval adds its policy); README lists
    every eval command
- run: sdqn-export experiment=guided_1agv source=results/snn_1agv collect.num_states=40000 distill.epochs=4
    convert.sweep_states=2000 convert.sweep_timesteps_states=1000
  writes:
  - export/energy.md
  - export/export.json
  - export/policy.nir
  - export/speck_report.md
  copied_from: a run directory outside the repository (<run>, 2026-12-13; gone)
- run: ln -s ../guided_1agv/policy_best.pt results/snn_1agv/policy.pt
  writes:
  - policy.pt
  note: the teacher; until 2026-12-15 a copy of it
