"""VDN (``algo=vdn``): torchrl's VDNMixer + QMixerLoss on the warehouse, on the shared skeleton."""

from __future__ import annotations

import csv

import pytest
import torch
from tensordict import TensorDict
from torch.nn import functional as F

from sdqn_torchrl.config import TrainConfig, VDNConfig
from sdqn_torchrl.modules import PaperQNet
from sdqn_torchrl.training import CheckpointMismatchError, load_qnet, make_env, train_dqn
from sdqn_torchrl.training.vdn import build_vdn_objective, team_transitions, train_vdn
from tests.training.team_runs import run_sdqn_train, team_config


def vdn_config(**algo) -> TrainConfig:
    """A VDN run of a few seconds: 4 warehouses x 2 AGVs, 128 frames, short evaluations."""
    return team_config(VDNConfig(), **algo)


def test_team_transitions_sum_the_rewards_and_keep_the_root_done():
    cfg = vdn_config()
    env = make_env(cfg, 3, seed=0)
    batch = env.rollout(5, break_when_any_done=False)  # [3, 5], 2 AGVs
    samples = team_transitions(batch)
    assert samples.batch_size == (15,)
    torch.testing.assert_close(
        samples["next", "reward"], batch["next", "agents", "reward"].sum(-2).reshape(15, 1)
    )
    assert torch.equal(samples["next", "terminated"], batch["next", "terminated"].reshape(15, 1))
    assert samples["agents", "observation"].shape == (15, 2, 5, 16, 16)
    # the per-agent leg flags and the compact state stay out of the replay
    assert set(samples.keys(True, True)) == {
        ("agents", "observation"),
        ("agents", "action"),
        ("next", "agents", "observation"),
        ("next", "reward"),
        ("next", "done"),
        ("next", "terminated"),
    }


def test_the_loss_is_vdn_s_one_step_target_on_the_team_value():
    torch.manual_seed(0)
    algo = VDNConfig(loss_function="l2", gamma=0.9)
    net = PaperQNet(5, 5)
    loss_module, _, _ = build_vdn_objective(algo, net, num_agvs=3, num_actions=5)
    b, a = 6, 3
    obs, next_obs = torch.rand(b, a, 5, 16, 16) < 0.1, torch.rand(b, a, 5, 16, 16) < 0.1
    action = torch.randint(0, 5, (b, a))
    reward = torch.randn(b, 1)
    terminated = torch.zeros(b, 1, dtype=torch.bool)
    terminated[2] = True
    sample = TensorDict(
        {
            "agents": TensorDict({"observation": obs, "action": action}, [b, a]),
            "next": TensorDict(
                {
                    "agents": TensorDict({"observation": next_obs}, [b, a]),
                    "reward": reward,
                    "done": terminated.clone(),
                    "terminated": terminated,
                },
                [b],
            ),
        },
        [b],
    )
    loss = loss_module(sample)["loss"]
    with torch.no_grad():  # the target network starts as a copy of the online one
        q = net(obs.flatten(0, 1).float()).view(b, a, 5)
        team = q.gather(-1, action.unsqueeze(-1)).sum((-2, -1))
        next_team = net(next_obs.flatten(0, 1).float()).view(b, a, 5).max(-1).values.sum(-1)
        target = reward.squeeze(-1) + 0.9 * next_team * (~terminated).squeeze(-1).float()
    torch.testing.assert_close(loss, F.mse_loss(team, target), rtol=1e-4, atol=1e-5)


def test_train_vdn_runs_updates_the_network_and_refuses_a_ddqn_resume(tmp_path):
    initial = train_vdn(vdn_config(total_frames=0), tmp_path / "init")
    assert initial["updates"] == 0
    run = tmp_path / "run"
    summary = train_vdn(vdn_config(), run)
    for output in ("eval.csv", "summary.json", "learning_curve.png", "policy.pt", "config.json"):
        assert (run / output).exists(), output
    assert summary["algo"] == "vdn" and summary["frames"] == 128
    assert summary["updates"] == 2 * 2  # two batches of 64 frames, two updates each
    assert torch.isfinite(torch.tensor(summary["loss"]))
    with (run / "eval.csv").open() as f:
        assert [int(r["frames"]) for r in csv.DictReader(f)] == [64, 128]
    before = torch.load(tmp_path / "init" / "policy.pt", weights_only=True)["state_dict"]
    after = torch.load(run / "policy.pt", weights_only=True)
    assert after["architecture"]["class"] == "PaperQNet"
    load_qnet(vdn_config(), run / "policy_best.pt")  # the stages load it as a DDQN network
    assert any(not torch.equal(before[k], after["state_dict"][k]) for k in before)
    other = TrainConfig()
    other.env.num_envs, other.env.num_agvs, other.progress = 4, 2, False
    other.resume = str(run)
    with pytest.raises(CheckpointMismatchError):
        train_dqn(other, tmp_path / "other")


def test_sdqn_train_algo_vdn_runs(tmp_path):
    args = [
        "algo=vdn",
        "env.num_agvs=2",
        "env.num_envs=4",
        "algo.total_frames=64",
        "algo.frames_per_batch=64",
        "algo.init_random_frames=32",
        "algo.batch_size=16",
        "algo.buffer_size=500",
        "eval.jobs=1",
        "eval.max_steps=20",
        "progress=false",
        "logger=none",
    ]
    summary = run_sdqn_train(tmp_path, args)
    assert summary["algo"] == "vdn" and summary["frames"] == 64 and summary["updates"] == 2
