"""The Hydra app: composition, schema errors, multirun sweeps with the shipped launchers."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from sdqn_torchrl.apps._hydra import CONFIG_PATH

TINY = [
    "env.num_envs=4",
    "env.num_actions=4",
    "algo.total_frames=64",
    "algo.frames_per_batch=64",
    "algo.init_random_frames=64",
    "algo.batch_size=16",
    "algo.buffer_size=500",
    "eval.jobs=1",
    "eval.max_steps=20",
    "progress=false",
    "logger=none",
]


def _compose(overrides):
    with initialize_config_dir(config_dir=CONFIG_PATH, version_base="1.3"):
        return compose(config_name="config", overrides=overrides)


def test_presets_compose():
    presets = sorted(p.stem for p in (Path(CONFIG_PATH) / "experiment").glob("*.yaml"))
    assert {"quickstart", "guided_1agv", "guided_8agv", "paper_1agv", "paper_8agv"} <= set(presets)
    for name in presets:
        cfg = _compose([f"experiment={name}"])
        assert cfg.experiment == name
    assert _compose(["experiment=paper_1agv"]).env.num_actions == 4
    assert _compose(["experiment=paper_8agv"]).env.num_agvs == 8
    assert _compose(["experiment=quickstart"]).algo.guided is True
    assert _compose(["algo=dueling_dqn"]).algo.name == "dueling_dqn"
    assert _compose(["algo=ppo"]).algo.name == "ppo"


def test_each_algorithm_composes_with_its_own_schema():
    from omegaconf import OmegaConf

    from sdqn_torchrl.config import ALGO_SCHEMAS, DDQNConfig

    for option, schema in ALGO_SCHEMAS.items():
        algo = _compose([f"algo={option}"]).algo
        assert OmegaConf.get_type(algo) is schema
        assert set(algo) == {f.name for f in dataclasses.fields(schema)}
    # the guided and dueling schemas inherit DDQNConfig's defaults: ddqn.yaml must equal them
    assert OmegaConf.to_container(_compose(["algo=ddqn"]).algo) == dataclasses.asdict(DDQNConfig())
    # string choices are checked at composition
    from hydra.errors import ConfigCompositionException

    with pytest.raises(ConfigCompositionException) as err:
        _compose(["algo.target_update=sometimes"])
    assert "expected one of [hard, soft]" in str(err.value.__cause__)


def test_a_key_of_another_algorithm_fails_naming_the_key_and_the_algorithm(tmp_path):
    out = _run(["algo=ppo", "algo.margin=0.5", "--cfg", "job"], tmp_path)
    assert out.returncode == 1
    assert "Key 'margin' not in 'PPOConfig'" in out.stderr and "full_key: algo.margin" in out.stderr
    # the key composes under the algorithm that has it
    ok = _run(["algo=ddqn_guided", "algo.margin=0.5", "--cfg", "job"], tmp_path)
    assert ok.returncode == 0 and "margin: 0.5" in ok.stdout


def test_unknown_key_and_wrong_type_fail_before_running():
    from hydra.errors import ConfigCompositionException

    with pytest.raises(ConfigCompositionException) as err:
        _compose(["collision.lmit=3"])
    assert "lmit" in str(err.value) + str(err.value.__cause__)
    with pytest.raises(ConfigCompositionException) as err:
        _compose(["env.num_agvs=many"])
    assert "num_agvs" in str(err.value) + str(err.value.__cause__)


def _run(args, cwd):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-m", "sdqn_torchrl.apps.train", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_single_run_prints_summary(tmp_path):
    out = _run([*TINY, f"hydra.run.dir={tmp_path}/run"], tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["frames"] == 64


@pytest.mark.parametrize("launcher", ["local_parallel", "submitit_local"])
def test_two_job_sweep(tmp_path, launcher):
    out = _run(
        [
            "-m",
            *TINY,
            "collision.limit=1,40",
            f"hydra/launcher={launcher}",
            f"hydra.sweep.dir={tmp_path}/sweep",
        ],
        tmp_path,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    summaries = sorted(Path(tmp_path, "sweep").glob("*/summary.json"))
    assert len(summaries) == 2
    limits = sorted(
        json.loads((s.parent / "config.json").read_text())["collision"]["limit"] for s in summaries
    )
    assert limits == [1, 40]
