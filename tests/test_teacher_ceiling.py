"""``benchmarks/teacher_ceiling.py`` (and the validation helper it shares with the other
benchmarks): one row per DAgger run, read from the run's files and its validation jobs.

A hand-made run directory (2 AGVs, one 30-step validation job): a few seconds.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from tests.benchmark_scripts import benchmark_script


@pytest.fixture(scope="module")
def script():
    with benchmark_script("teacher_ceiling") as module:
        yield module


def _run_dir(tmp_path: Path, rounds: list[tuple[int, float]]) -> Path:
    from sdqn_torchrl.config import GuidedDDQNConfig, TrainConfig

    cfg = OmegaConf.structured(TrainConfig(algo=GuidedDDQNConfig(teacher="pibt")))
    cfg.env.num_agvs, cfg.eval.jobs, cfg.eval.max_steps = 2, 1, 30
    cfg.eval.safety_filter, cfg.eval.safety_fallback = True, "pibt"
    run = tmp_path / "dagger_pibt_2agv"
    (run / "logs" / "x" / "scalars" / "train").mkdir(parents=True)
    (run / "config.json").write_text(json.dumps(OmegaConf.to_container(cfg, resolve=True)))
    (run / "eval.csv").write_text("frames,action_length\n2048,5000.0\n4096,4000.0\n6144,4500.0\n")
    for key, scale in (("dagger_exact", 1.0), ("dagger_set", 1.0), ("dagger_stay_rate", 0.1)):
        lines = [f"{frames},{scale * value}" for frames, value in rounds]
        (run / "logs" / "x" / "scalars" / "train" / f"{key}.csv").write_text("\n".join(lines))
    return run


def test_one_row_per_run_with_the_ceiling_and_the_best_validation_length(script, tmp_path):
    run = _run_dir(tmp_path, [(2048, 0.2), (4096, 0.6), (6144, 0.7), (8192, 0.8)])
    out = tmp_path / "ceiling.md"
    script.main([str(run), "--out", str(out)])
    text = out.read_text()
    assert text.startswith("# Imitation ceiling per teacher")
    (row,) = [line for line in text.splitlines() if line.startswith("| `dagger_pibt_2agv` |")]
    cells = [c.strip() for c in row.split("|")[1:-1]]
    assert cells[1:4] == ["2", "pibt", "4"]  # AGVs, teacher, rounds
    assert cells[4] == "70.0%"  # exact: mean of the last 3 rounds (0.6, 0.7, 0.8)
    assert cells[6] == "7.0%"  # stay rate
    assert "(4,096)" in cells[7]  # keep-best: the shortest validation length and its frames
    assert "1 validation jobs (validation_seed" in text


def test_a_run_without_agreement_logs_is_refused(script, tmp_path):
    run = _run_dir(tmp_path, [])
    with pytest.raises(SystemExit, match="no DAgger agreement logs"):
        script.main([str(run), "--out", str(tmp_path / "x.md")])
