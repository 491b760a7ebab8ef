# Files of results/snn_1agv_v3/ and the commands that wrote them (sdqn_torchrl/provenance.py).
# Made before the convention: every command ran in a run directory that is gone (<run3> below), and
# its outputs were copied here unchanged under the names the command writes (copied_from).
# Copies that had been renamed by hand were removed: results/HISTORY.md names them and their commit.
docs:
- README.md
commands:
- run: sdqn-distill experiment=guided_1agv source=results/snn_1agv_v3 collect.num_states=40000 convert.sweep_states=2000
    convert.sweep_timesteps_states=1000 convert.sweep_scales=[7.0] convert.sweep_timesteps=[4] convert.sweep_spike_modes=[multi]
    distill.epochs=10 distill.lr=1e-3
  writes:
  - student.pt
  - distill.json
  copied_from: a run directory outside the repository (<run3>, 2026-12-13; gone)
- run: sdqn-convert experiment=guided_1agv source=results/snn_1agv_v3 collect.num_states=40000 convert.sweep_states=2000
    convert.sweep_timesteps_states=1000 convert.sweep_scales=[7.0] convert.sweep_timesteps=[4] convert.sweep_spike_modes=[multi]
  writes:
  - conversion.csv
  - conversion.md
  - snn.json
  copied_from: a run directory outside the repository (<run3>, 2026-12-13; gone)
- run: sdqn-eval experiment=guided_1agv source=results/snn_1agv_v3 collect.num_states=40000 convert.sweep_states=2000
    convert.sweep_timesteps_states=1000 convert.sweep_scales=[7.0] convert.sweep_timesteps=[4] convert.sweep_spike_modes=[multi]
    policy=snn
  writes:
  - evaluation.json
  copied_from: a run directory outside the repository (<run3>, 2026-12-13; gone)
- run: python benchmarks/analyze_cr_errors.py --run <run3> --states 4000 --out results/snn_1agv_v3/cr_errors_4000.md
  writes:
  - cr_errors_4000.md
