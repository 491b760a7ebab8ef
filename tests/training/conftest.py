from __future__ import annotations

import pytest

from sdqn_torchrl.config import GuidedDDQNConfig, TrainConfig


def tiny_config(**algo) -> TrainConfig:
    """A run that takes seconds: few envs, few frames, short evaluation (``guided=True``:
    ``algo=ddqn_guided``'s schema)."""
    cfg = TrainConfig()
    if algo.get("guided"):
        cfg.algo = GuidedDDQNConfig()
    cfg.env.num_envs = 4
    cfg.env.num_actions = 4
    cfg.algo.total_frames = 256
    cfg.algo.frames_per_batch = 64
    cfg.algo.init_random_frames = 64
    cfg.algo.batch_size = 16
    cfg.algo.updates_per_batch = 1
    cfg.algo.buffer_size = 1000
    cfg.eval.jobs = 1
    cfg.eval.max_steps = 40
    cfg.eval.every_frames = 10_000
    cfg.checkpoint_every_frames = 128
    cfg.logger.log_every_frames = 64
    cfg.progress = False
    for key, value in algo.items():
        setattr(cfg.algo, key, value)
    return cfg


@pytest.fixture
def tiny():
    return tiny_config
