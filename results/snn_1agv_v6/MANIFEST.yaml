# Files of results/snn_1agv_v6/ and the commands that wrote them (sdqn_torchrl/provenance.py).
# Made before the convention: every command ran in a run directory that is gone (<run6> below), and
# its outputs were copied here unchanged under the names the command writes (copied_from).
# Copies that had been renamed by hand were removed: results/HISTORY.md names them and their commit.
docs:
- README.md
commands:
- run: sdqn-distill experiment=guided_1agv source=results/snn_1agv_v6 progress=false threads=1 collect.num_states=100000
    collect.seed=778 distill.init_from=student distill.epochs=5 distill.lr=3e-4 distill.lr_schedule=cosine
    distill.snn_epochs=1 distill.snn_lr=1e-4
  writes:
  - trajectories/dataset.json
  - student.pt
  - distill.json
  copied_from: a run directory outside the repository (<run6>, 2026-12-13; gone)
- run: sdqn-eval experiment=guided_1agv source=results/snn_1agv_v6 progress=false threads=1 collect.num_states=100000
    collect.seed=778 policy=snn
  writes:
  - evaluation.json
  copied_from: a run directory outside the repository (<run6>, 2026-12-13; gone)
- run: sdqn-convert experiment=guided_1agv source=results/snn_1agv_v6 progress=false threads=1 collect.num_states=100000
    collect.seed=778 convert.sweep_states=20000 convert.sweep_scales=[7.0] convert.sweep_timesteps=[4]
    convert.sweep_spike_modes=[multi]
  writes:
  - conversion.csv
  - conversion.md
  - snn.json
  copied_from: a run directory outside the repository (<run6>, 2026-12-13; gone)
