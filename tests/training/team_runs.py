"""Run configs shared by the value-decomposition tests (VDN, QMIX): a few seconds each."""

from __future__ import annotations

from sdqn_torchrl.config import TrainConfig


def team_config(algo, **overrides) -> TrainConfig:
    """``algo`` (a VDN / QMIX schema) on 4 warehouses x 2 AGVs, 128 frames, short evaluations;
    ``overrides`` set further ``algo`` keys."""
    cfg = TrainConfig(algo=algo)
    cfg.env.num_envs = 4
    cfg.env.num_agvs = 2
    cfg.algo.total_frames = 128
    cfg.algo.frames_per_batch = 64
    cfg.algo.init_random_frames = 64
    cfg.algo.batch_size = 16
    cfg.algo.buffer_size = 1000
    cfg.eval.jobs = 1
    cfg.eval.max_steps = 20
    cfg.eval.every_frames = 64
    cfg.checkpoint_every_frames = 64
    cfg.logger.log_every_frames = 64
    cfg.progress = False
    for key, value in overrides.items():
        setattr(cfg.algo, key, value)
    return cfg
