# Files of results/snn_1agv_v4/ and the commands that wrote them (sdqn_torchrl/provenance.py).
# Made before the convention: every command ran in a run directory that is gone (<run4> below), and
# its outputs were copied here unchanged under the names the command writes (copied_from).
# Copies that had been renamed by hand were removed: results/HISTORY.md names them and their commit.
docs:
- README.md
commands:
- run: sdqn-distill experiment=guided_1agv source=results/snn_1agv_v4 collect.num_states=40000 convert.sweep_timesteps_states=1000
    distill.init_from=student distill.epochs=0 distill.snn_epochs=3
  writes:
  - student.pt
  - distill.json
  copied_from: a run directory outside the repository (<run4>, 2026-12-13; gone)
- run: sdqn-convert experiment=guided_1agv source=results/snn_1agv_v4 collect.num_states=40000 convert.sweep_timesteps_states=1000
  writes:
  - conversion.csv
  - conversion.md
  - cr_vs_timesteps.png
  - snn.json
  copied_from: a run directory outside the repository (<run4>, 2026-12-13; gone)
- run: sdqn-eval experiment=guided_1agv source=results/snn_1agv_v4 collect.num_states=40000 convert.sweep_timesteps_states=1000
    policy=snn
  writes:
  - evaluation.json
  copied_from: a run directory outside the repository (<run4>, 2026-12-13; gone)
- run: python benchmarks/analyze_cr_errors.py --run <run4> --out results/snn_1agv_v4/cr_errors.md
  writes:
  - cr_errors.md
