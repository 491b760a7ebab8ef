# Files of results/snn_unguided_1agv/ and the commands that wrote them (sdqn_torchrl/provenance.py).
# Made before the convention: every command ran in a run directory that is gone (<run> below), and
# its outputs were copied here unchanged under the names the command writes (copied_from).
# Copies that had been renamed by hand were removed: results/HISTORY.md names them and their commit.
docs:
- README.md
commands:
- run: sdqn-distill experiment=paper_1agv source=results/snn_unguided_1agv progress=false threads=1 collect.num_states=40000
    distill.epochs=12 distill.lr=1e-3 distill.lr_schedule=cosine
  writes:
  - trajectories/dataset.json
  - student.pt
  - distill.json
  copied_from: a run directory outside the repository (<run>, 2026-12-13; gone)
- run: sdqn-eval experiment=paper_1agv source=results/snn_unguided_1agv progress=false threads=1 collect.num_states=40000
    policy=snn
  writes:
  - evaluation.json
  copied_from: a run directory outside the repository (<run>, 2026-12-13; gone)
- run: ln -s ../training/paper_1agv/policy_best.pt results/snn_unguided_1agv/policy.pt
  writes:
  - policy.pt
  note: the teacher; until 2026-12-15 a copy of it
