# Files of results/paper/ and the command that wrote them (sdqn_torchrl/provenance.py).
# sdqn-report reads only committed result files (conf/report/paper.yaml names them).
docs: []
commands:
  - run: python -m sdqn_torchrl.apps.report
    writes: [README.md, algorithms.png, cl_curves.png, cr_vs_timesteps.png]
