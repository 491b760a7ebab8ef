"""The same ``sdqn-train`` command twice, in two processes: identical ``eval.csv`` on the CPU.

Every column is compared except ``wall_clock`` (seconds since the start: the one thing a
machine's load changes). The final network weights must be bit-identical too.
"""

from __future__ import annotations

import csv
import os
import subprocess
import sys

import pytest
import torch

from tests.apps.test_hard_kill import BC, DQN


def _twice(args, tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "sdqn_torchrl.apps.train",
                *args,
                f"hydra.run.dir={tmp_path}/{i}",
            ],
            cwd=tmp_path,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]  # side by side: the two runs see different scheduling, as two users' runs would
    for proc in procs:
        _, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err[-3000:]
    runs = []
    for i in range(2):
        with (tmp_path / str(i) / "eval.csv").open() as f:
            rows = [
                {k: v for k, v in row.items() if k != "wall_clock"} for row in csv.DictReader(f)
            ]
        weights = torch.load(tmp_path / str(i) / "policy.pt", weights_only=True)["state_dict"]
        runs.append((rows, weights))
    return runs


def _assert_same(runs):
    (rows_a, w_a), (rows_b, w_b) = runs
    assert len(rows_a) >= 3
    assert rows_a == rows_b
    assert w_a.keys() == w_b.keys()
    for key in w_a:
        assert torch.equal(w_a[key], w_b[key]), key


def test_dqn_twice_gives_identical_eval_csv(tmp_path):
    _assert_same(_twice(DQN, tmp_path))


@pytest.mark.slow
def test_behaviour_cloning_twice_gives_identical_eval_csv(tmp_path):
    _assert_same(_twice(BC, tmp_path))
