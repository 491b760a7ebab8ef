"""``sdqn-report``: rebuild the paper's evidence into ``results/paper/`` from existing runs.

Examples::

    sdqn-report                       # conf/report/paper.yaml
    sdqn-report out_dir=/tmp/report fleet_runs.8=outputs/guided_8agv/<run>
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from sdqn_torchrl.apps._hydra import CONFIG_PATH, user_errors


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="report/paper")
@user_errors("sdqn-report")
def main(cfg: DictConfig) -> None:
    from sdqn_torchrl.report import build_report

    path = build_report(cfg)
    print(f"report written to {path}")


if __name__ == "__main__":
    main()
