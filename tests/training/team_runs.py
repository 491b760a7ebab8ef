"""Run configs and the ``sdqn-train`` smoke run shared by the multi-agent learners' tests."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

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


def run_sdqn_train(tmp_path: Path, args: list[str]) -> dict:
    """``sdqn-train <args>`` in a fresh process (one OpenMP thread), writing into
    ``tmp_path/run``; fails with the run's stderr, else returns its ``summary.json``."""
    out = subprocess.run(
        [sys.executable, "-m", "sdqn_torchrl.apps.train", *args, f"hydra.run.dir={tmp_path}/run"],
        cwd=tmp_path,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads((tmp_path / "run" / "summary.json").read_text())
