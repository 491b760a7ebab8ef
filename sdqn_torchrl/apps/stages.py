"""Hydra entry points of the stages after training (thin wrappers over training/stages.py).

``sdqn-distill``, ``sdqn-convert``, ``sdqn-eval`` and ``sdqn-export`` work on the run directory
given by ``source=`` (a directory written by ``sdqn-train`` or ``sdqn-pipeline``); each stage
writes its artefacts there. ``sdqn-pipeline`` runs train -> collect -> distill -> convert ->
evaluate -> export in Hydra's output directory and prints the summary table.

Examples::

    sdqn-pipeline experiment=quickstart
    sdqn-convert experiment=guided_1agv source=outputs/guided_1agv/<run> convert.first_layer_scale=5
    sdqn-eval experiment=guided_1agv source=outputs/guided_1agv/<run> policy=snn
"""

from __future__ import annotations

import json
from pathlib import Path

import hydra
from omegaconf import DictConfig

from sdqn_torchrl._io import atomic_write_text
from sdqn_torchrl.apps._hydra import CONFIG_PATH, output_dir, user_errors


def _threads(cfg: DictConfig) -> None:
    # threads= must hold for every stage, not only training: on a shared machine torch's
    # default (all cores, spinning OpenMP workers) can be several times slower than 1 thread
    if cfg.threads:
        import torch

        torch.set_num_threads(int(cfg.threads))


def _source(cfg: DictConfig) -> Path:
    _threads(cfg)
    if not cfg.source:
        raise ValueError(
            "source=<run directory> is required: the directory written by sdqn-train or "
            "sdqn-pipeline whose artefacts this stage reads (e.g. outputs/quickstart/<date>)"
        )
    path = Path(cfg.source).resolve()
    if not path.is_dir():
        raise ValueError(f"source={cfg.source!r} is not a directory")
    return path


def _print(result) -> None:
    print(json.dumps(result, indent=2, default=str))


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="config")
@user_errors("sdqn-distill")
def distill_main(cfg: DictConfig) -> None:
    from sdqn_torchrl.training.stages import stage_collect, stage_distill

    run_dir = _source(cfg)
    if not (run_dir / "trajectories").exists():
        _print({"collect": stage_collect(cfg, run_dir)})
    _print({"distill": stage_distill(cfg, run_dir)})


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="config")
@user_errors("sdqn-convert")
def convert_main(cfg: DictConfig) -> None:
    from sdqn_torchrl.training.stages import stage_convert

    run_dir = _source(cfg)
    _print(stage_convert(cfg, run_dir))
    print((run_dir / "conversion.md").read_text())


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="config")
@user_errors("sdqn-eval")
def evaluate_main(cfg: DictConfig) -> None:
    from sdqn_torchrl.training.stages import stage_evaluate, stage_evaluate_shields

    if cfg.eval.shields:  # every policy behind every shield -> shields.json / shields.md
        data = stage_evaluate_shields(
            cfg, _source(cfg), which=(cfg.policy,), shields=tuple(cfg.eval.shields)
        )
        result = {f"{p}/{s}": m for p, by in data["results"].items() for s, m in by.items()}
        _print(
            {k: {kk: vv for kk, vv in v.items() if kk != "jobs_detail"} for k, v in result.items()}
        )
        return
    result = stage_evaluate(cfg, _source(cfg), which=(cfg.policy,))
    _print({k: {kk: vv for kk, vv in v.items() if kk != "jobs_detail"} for k, v in result.items()})


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="config")
@user_errors("sdqn-export")
def export_main(cfg: DictConfig) -> None:
    from sdqn_torchrl.training.stages import stage_export

    _print(stage_export(cfg, _source(cfg)))


def run_pipeline(cfg: DictConfig, run_dir: Path) -> str:
    """train -> collect -> distill -> convert -> evaluate -> export; returns the summary table."""
    from sdqn_torchrl.apps.train import run_training
    from sdqn_torchrl.training import stages

    if not (run_dir / "policy.pt").exists():
        run_training(cfg, run_dir)
    stages.stage_collect(cfg, run_dir)
    if cfg.distill.enabled:
        stages.stage_distill(cfg, run_dir)
    stages.stage_convert(cfg, run_dir)
    stages.stage_evaluate(cfg, run_dir, which=("ann", "snn"))
    if cfg.export.enabled:
        stages.stage_export(cfg, run_dir)
    table = stages.summary_table(run_dir)
    atomic_write_text(run_dir / "pipeline_summary.md", table)
    return table


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="config")
@user_errors("sdqn-pipeline")
def pipeline_main(cfg: DictConfig) -> None:
    _threads(cfg)
    run_dir = Path(cfg.source).resolve() if cfg.source else output_dir()
    table = run_pipeline(cfg, run_dir)
    print(f"\nrun directory: {run_dir}\n")
    print(table)
