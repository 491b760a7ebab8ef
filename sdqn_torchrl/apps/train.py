"""``sdqn-train``: train a policy on the RMFS warehouse (Hydra app).

Examples::

    sdqn-train experiment=guided_1agv
    sdqn-train algo=ppo collision.limit=10
    sdqn-train algo=vdn env.num_agvs=2
    sdqn-train algo=qmix env.num_agvs=2
    sdqn-train algo=mappo env.num_agvs=2
    sdqn-train -m env.num_agvs=1,2 collision.limit=1,40 seed=0,1 hydra/launcher=local_parallel
    sdqn-train experiment=paper_1agv resume=outputs/paper_1agv/<run dir>
"""

from __future__ import annotations

import json
from pathlib import Path

import hydra
from omegaconf import DictConfig

from sdqn_torchrl.apps._hydra import CONFIG_PATH, output_dir, user_errors


def run_training(cfg: DictConfig, run_dir: Path) -> dict:
    """Dispatch on ``cfg.algo.name``; library functions do the work.

    The algorithm's schema (``conf/algo/*.yaml`` -> :mod:`sdqn_torchrl.config.algo`) has already
    refused keys of other algorithms; :func:`~sdqn_torchrl.config.check_algo` refuses
    ``algo.guided=true`` outside ``algo=ddqn_guided``.
    """
    from sdqn_torchrl.config import check_algo
    from sdqn_torchrl.training.precision import check_precision_config

    check_algo(cfg.algo)
    check_precision_config(cfg)  # before any collector worker starts
    if cfg.algo.name in ("ddqn", "dueling_dqn"):
        from sdqn_torchrl.training import train_dqn

        return train_dqn(cfg, run_dir)
    if cfg.algo.name in ("ppo", "ippo", "mappo", "a2c"):
        from sdqn_torchrl.training.policy_gradient import train_policy_gradient

        return train_policy_gradient(cfg, run_dir)
    if cfg.algo.name == "vdn":
        from sdqn_torchrl.training.vdn import train_vdn

        return train_vdn(cfg, run_dir)
    if cfg.algo.name == "qmix":
        from sdqn_torchrl.training.qmix import train_qmix

        return train_qmix(cfg, run_dir)
    raise ValueError(
        "algo.name must be one of ddqn, dueling_dqn, ppo, ippo, mappo, a2c, vdn, qmix; got "
        f"{cfg.algo.name!r}"
    )


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="config")
@user_errors("sdqn-train")
def main(cfg: DictConfig) -> float:
    if cfg.resume and not Path(cfg.resume).exists():  # before anything creates it
        raise ValueError(
            f"resume={cfg.resume!r} does not exist: pass a run directory written by sdqn-train, "
            "its checkpoints/ folder, or one checkpoint inside it"
        )
    # resuming continues the original run directory (and its eval.csv / curve)
    run_dir = Path(cfg.resume).resolve() if cfg.resume else output_dir()
    if cfg.resume and run_dir.name == "checkpoints":
        run_dir = run_dir.parent
    elif cfg.resume and run_dir.parent.name == "checkpoints":  # one checkpoint inside it
        run_dir = run_dir.parents[1]
    summary = run_training(cfg, run_dir)
    print(json.dumps(summary, indent=2, default=str))
    return float(summary.get("completion_degree", 0.0))


if __name__ == "__main__":
    main()
