"""A run directory knows its config: the stages that read ``source=`` start from its config.json.

The run directory is made by the package's own functions (the config.json of a composed
training config with non-default planes, policy files of its network, an snn.json), so no
training is needed; the stage apps run in-process through their real Hydra entry points.
"""

from __future__ import annotations

import json
import sys

import pytest
import torch
from hydra import compose, initialize_config_dir

from sdqn_torchrl._io import atomic_torch_save, atomic_write_json
from sdqn_torchrl.apps._hydra import CONFIG_PATH
from sdqn_torchrl.apps.stages import evaluate_main
from sdqn_torchrl.config import compose_run_config
from sdqn_torchrl.envs import WarehouseLayout
from sdqn_torchrl.training.dqn import build_qnet
from sdqn_torchrl.training.env_factory import observation_channels
from sdqn_torchrl.training.loop import config_dict

#: what the run was trained with: planes and actions other than the defaults, a bias-free
#: network (converts to an SNN as it is) and a tiny evaluation
TRAINED = [
    "encoder.pod_map=true",
    "encoder.others_loaded=true",
    "env.num_actions=4",
    "model.bias=false",
    "eval.test_jobs=1",
    "eval.max_steps=12",
    "eval.safety_fallback=best_safe",
]
#: what every stage command here adds (none of it describes the run)
QUIET = ["progress=false", "threads=1"]


def _cfg(overrides):
    with initialize_config_dir(config_dir=CONFIG_PATH, version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides))


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """config.json, policy.pt and policy_best.pt (different weights) and an snn.json."""
    run = tmp_path_factory.mktemp("run")
    cfg = _cfg(TRAINED)
    grid = tuple(WarehouseLayout.load(cfg.env.layout).shape)
    for seed, name in ((0, "policy.pt"), (1, "policy_best.pt")):
        torch.manual_seed(seed)
        net = build_qnet(cfg, observation_channels(cfg), cfg.env.num_actions, grid)
        payload = {"state_dict": net.state_dict(), "architecture": net.architecture()}
        atomic_torch_save(payload, run / name)
    atomic_write_json(run / "config.json", config_dict(cfg), default=str)
    snn = {"source": "policy_best.pt", "timesteps": 2, "first_layer_scale": 7.0}
    atomic_write_json(run / "snn.json", snn | {"spike_mode": "multi", "readout": "spikes"})
    return run


def _eval(monkeypatch, tmp_path, *args):
    """``sdqn-eval <args>`` in this process (Hydra parses ``sys.argv``)."""
    argv = ["sdqn-eval", *args, *QUIET, f"hydra.run.dir={tmp_path}/hydra"]
    monkeypatch.setattr(sys, "argv", argv)
    evaluate_main()


def test_sdqn_eval_needs_no_training_override(run_dir, tmp_path, monkeypatch, capsys):
    _eval(monkeypatch, tmp_path, f"source={run_dir}", "policy=snn", "eval.output_suffix=_snn")
    result = json.loads((run_dir / "evaluation_snn.json").read_text())["snn"]
    # the recorded evaluation settings, not the defaults (10 test jobs, the stop fallback)
    assert result["jobs"] == 1 and result["safety_fallback"] == "best_safe"
    assert result["checkpoint"] == "policy_best.pt"
    (line,) = [x for x in capsys.readouterr().out.splitlines() if "config.json sets" in x]
    assert "encoder.pod_map=true" in line and "env.num_actions=4" in line


def test_the_checkpoint_choice(run_dir, tmp_path, monkeypatch):
    files = {}
    for choice in ("auto", "best", "last"):
        suffix = f"eval.output_suffix=_{choice}"
        _eval(monkeypatch, tmp_path, f"source={run_dir}", f"source_checkpoint={choice}", suffix)
        files[choice] = json.loads((run_dir / f"evaluation_{choice}.json").read_text())["ann"]
    assert files["auto"]["checkpoint"] == files["best"]["checkpoint"] == "policy_best.pt"
    assert files["last"]["checkpoint"] == "policy.pt"
    assert files["best"]["checkpoint_sha256"] != files["last"]["checkpoint_sha256"]


def test_a_conflicting_override_is_one_clear_line(run_dir, tmp_path, monkeypatch, capsys):
    with pytest.raises(SystemExit) as stop:
        _eval(monkeypatch, tmp_path, f"source={run_dir}", "encoder.pod_map=false")
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    (line,) = [x for x in err.splitlines() if ": error: " in x]
    assert line.startswith("sdqn-eval: error: encoder.pod_map=false conflicts with the run in")
    assert "trained with encoder.pod_map=true (config.json)" in line
    assert "Drop the override (encoder.pod_map)" in line


@pytest.mark.parametrize(
    ("override", "key", "theirs"),
    [
        ("env.num_actions=5", "env.num_actions", "4"),
        ("encoder.channels=[position,target]", "encoder.channels", "[position,last_position"),
        ("model=dueling_qnet", "model.name", "paper_qnet"),
        ("model.bias=true", "model.bias", "false"),
    ],
)
def test_keys_of_the_network_cannot_change(run_dir, override, key, theirs):
    with pytest.raises(ValueError, match=rf"{key}=.* conflicts with the run") as info:
        compose_run_config(_cfg([override]), run_dir, overrides=[override])
    assert f"trained with {key}={theirs}" in str(info.value)


def test_overrides_that_may_differ_win(run_dir):
    given = ["env.num_agvs=4", "eval.test_jobs=3", "shaping.distance=path", "encoder.pod_map=true"]
    cfg = _cfg(given)
    changed = compose_run_config(cfg, run_dir, overrides=given)
    assert cfg.env.num_agvs == 4 and cfg.eval.test_jobs == 3 and cfg.shaping.distance == "path"
    # the rest is the run's
    assert cfg.encoder.others_loaded and cfg.env.num_actions == 4 and not cfg.model.bias
    assert cfg.eval.safety_fallback == "best_safe" and cfg.eval.max_steps == 12
    assert "env.num_agvs" not in changed and changed["env.num_actions"] == 4
    # the invocation's own keys are never taken from the run
    assert cfg.eval.output_suffix == "" and cfg.eval.shields == []


def test_the_run_beats_the_preset_and_a_group_choice_gives_its_section(run_dir):
    cfg = _cfg(["experiment=shielded_2agv"])  # a preset with other planes and 2 AGVs
    compose_run_config(cfg, run_dir, overrides=["experiment=shielded_2agv"])
    assert cfg.env.num_agvs == 1 and not cfg.encoder.higher_priority
    assert cfg.algo.shield == "none" and cfg.eval.safety_fallback == "best_safe"
    # env=large: the whole env section is the command line's (num_actions 5 is then an error)
    with pytest.raises(ValueError, match=r"env.num_actions=5 conflicts"):
        compose_run_config(_cfg(["env=large"]), run_dir, overrides=["env=large"])


def test_a_run_without_config_json_keeps_the_command_line(run_dir, tmp_path, caplog):
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / "policy.pt").write_bytes((run_dir / "policy.pt").read_bytes())
    cfg = _cfg(["env.num_actions=4"])
    with caplog.at_level("INFO", logger="sdqn_torchrl.config.run_config"):
        assert compose_run_config(cfg, bare, overrides=["env.num_actions=4"]) is None
    assert not cfg.encoder.pod_map  # the defaults stay
    (record,) = caplog.records
    assert "has no config.json" in record.getMessage()
    assert "command line's configuration as given" in record.getMessage()
