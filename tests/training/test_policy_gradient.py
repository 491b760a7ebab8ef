from __future__ import annotations

import csv
import json
import math

import pytest
import torch
from tensordict import TensorDict

from sdqn_torchrl.config import ALGO_SCHEMAS, TrainConfig
from sdqn_torchrl.training import CheckpointMismatchError, make_env, train_policy_gradient
from sdqn_torchrl.training.policy_gradient import (
    agent_samples,
    make_actor_critic,
    make_gae,
    make_pg_loss,
)


def pg_config(name: str, **algo) -> TrainConfig:
    """A PPO / A2C run of a few seconds: 4 warehouses x 2 AGVs, 128 frames, short evaluations."""
    cfg = TrainConfig(algo=ALGO_SCHEMAS[name]())
    cfg.env.num_envs = 4
    cfg.env.num_agvs = 2
    cfg.algo.total_frames = 128
    cfg.algo.frames_per_batch = 64
    if name == "ppo":  # A2C has neither key (one update on each whole batch)
        cfg.algo.minibatch_size = 32
        cfg.algo.ppo_epochs = 2
    cfg.algo.lr = 1e-3
    cfg.collision.limit = 10  # the paper's setting for this comparison
    cfg.eval.jobs = 1
    cfg.eval.max_steps = 20
    cfg.eval.every_frames = 64
    cfg.checkpoint_every_frames = 64
    cfg.logger.log_every_frames = 64
    cfg.progress = False
    for key, value in algo.items():
        setattr(cfg.algo, key, value)
    return cfg


def _weights(run_dir) -> dict:
    return torch.load(run_dir / "policy.pt", weights_only=True)["state_dict"]


def test_actor_critic_on_agent_keys_start_near_uniform():
    cfg = pg_config("ppo")
    env = make_env(cfg, 3, seed=0)
    actor, critic = make_actor_critic(cfg, env.full_action_spec_unbatched, (16, 16))
    td = critic(actor(env.reset()))
    assert td["agents", "action"].shape == (3, 2)
    assert td["agents", "logits"].shape == (3, 2, 5)
    assert td["agents", "action_log_prob"].shape == (3, 2)
    assert td["agents", "state_value"].shape == (3, 2, 1)
    # a scaled-down policy head: the untrained policy explores (log-prob close to log(1/5))
    assert torch.allclose(
        td["agents", "action_log_prob"], torch.full((3, 2), -math.log(5)), atol=1e-2
    )
    # ... while the critic's Kaiming trunk does not ignore the sparse input
    values = critic(env.rollout(8, actor, break_when_any_done=False))["agents", "state_value"]
    assert values.std() > 1e-3


def test_gae_stops_at_leg_ends_per_agent_and_bootstraps_truncation():
    cfg = pg_config("ppo", gamma=0.9, gae_lambda=0.8)
    gae = make_gae(cfg, None)  # the values are given
    n, t, a = 1, 5, 2
    g = torch.Generator().manual_seed(0)
    reward = torch.randn(n, t, a, 1, generator=g)
    value = torch.randn(n, t, a, 1, generator=g)
    next_value = torch.randn(n, t, a, 1, generator=g)
    done = torch.zeros(n, t, a, 1, dtype=torch.bool)
    terminated = torch.zeros_like(done)
    done[0, 1, 0] = terminated[0, 1, 0] = True  # agent 0 reaches its leg target at t=1
    done[0, 3, :] = True  # max_steps truncation at t=3: done but not terminated
    batch = TensorDict(
        {
            "agents": TensorDict({"state_value": value}, [n, t, a]),
            "next": {
                "agents": TensorDict(
                    {
                        "reward": reward,
                        "done": done,
                        "terminated": terminated,
                        "state_value": next_value,
                    },
                    [n, t, a],
                )
            },
        },
        [n, t],
    )
    gae(batch)
    expected = torch.zeros_like(reward)
    running = torch.zeros(n, a, 1)
    for step in reversed(range(t)):
        not_term = (~terminated[:, step]).float()
        not_done = (~done[:, step]).float()
        delta = reward[:, step] + 0.9 * next_value[:, step] * not_term - value[:, step]
        running = delta + 0.9 * 0.8 * not_done * running
        expected[:, step] = running
    torch.testing.assert_close(batch["agents", "advantage"], expected)
    # leg end of agent 0: no bootstrap; agent 1 goes on through t=1
    torch.testing.assert_close(
        batch["agents", "advantage"][0, 1, 0], reward[0, 1, 0] - value[0, 1, 0]
    )
    torch.testing.assert_close(
        batch["agents", "value_target"], batch["agents", "advantage"] + value
    )


def test_agent_samples_one_per_busy_agent():
    phase = torch.tensor([[[0], [3]], [[1], [2]]])  # env 0: agent 1 idle
    agents = TensorDict(
        {"phase": phase, "action": torch.tensor([[1, 2], [3, 0]]), "collision": phase > 9}, [2, 2]
    )
    samples = agent_samples(TensorDict({"agents": agents}, [2]))
    assert samples.batch_size == (3,)
    assert samples["agents", "action"].tolist() == [1, 3, 0]
    assert "collision" not in samples["agents"].keys()


@pytest.mark.parametrize("name", ["ppo", "a2c"])
def test_losses_are_finite_on_collected_samples(name):
    cfg = pg_config(name)
    env = make_env(cfg, 2, seed=0)
    actor, critic = make_actor_critic(cfg, env.full_action_spec_unbatched, (16, 16))
    with torch.no_grad():
        batch = make_gae(cfg, critic)(env.rollout(6, actor, break_when_any_done=False))
    loss_td = make_pg_loss(cfg, actor, critic)(agent_samples(batch))
    for key in ("loss_objective", "loss_critic", "loss_entropy"):
        assert torch.isfinite(loss_td[key])
    if name == "ppo":
        assert float(loss_td["kl_approx"]) == pytest.approx(0.0, abs=1e-6)  # log-probs wired


@pytest.mark.parametrize("name", ["ppo", "a2c"])
def test_train_policy_gradient_runs_and_updates_the_actor(tmp_path, name):
    initial = train_policy_gradient(pg_config(name, total_frames=0), tmp_path / "init")
    assert initial["updates"] == 0
    summary = train_policy_gradient(pg_config(name), tmp_path / "run")
    run = tmp_path / "run"
    for output in ("eval.csv", "summary.json", "learning_curve.png", "policy.pt", "config.json"):
        assert (run / output).exists(), output
    assert any((run / "checkpoints").iterdir())
    assert summary["frames"] == 128
    assert summary["updates"] == (2 * 2 * 4 if name == "ppo" else 2)  # 128 samples / 32 per mb
    assert json.loads((run / "summary.json").read_text())["algo"] == name
    for key in ("loss_objective", "loss_critic", "loss_entropy"):
        assert math.isfinite(summary[key]), key
    with (run / "eval.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["frames"]) for r in rows] == [64, 128]
    # the summary is the last evaluation row (validation jobs)
    assert summary["completion_degree"] == float(rows[-1]["completion_degree"])
    before, after = _weights(tmp_path / "init"), _weights(run)
    assert any(not torch.equal(before[k], after[k]) for k in before)


@pytest.mark.parametrize("name", ["ppo", "a2c"])
def test_same_seed_same_run(tmp_path, name):
    first = train_policy_gradient(pg_config(name, total_frames=64), tmp_path / "a")
    second = train_policy_gradient(pg_config(name, total_frames=64), tmp_path / "b")
    skip = {"wall_clock", "run_dir"}
    assert {k: v for k, v in first.items() if k not in skip} == pytest.approx(
        {k: v for k, v in second.items() if k not in skip}, nan_ok=True
    )
    wa, wb = _weights(tmp_path / "a"), _weights(tmp_path / "b")
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


def test_resume_continues_the_run_and_refuses_another_algorithm(tmp_path):
    run = tmp_path / "run"
    train_policy_gradient(pg_config("a2c", total_frames=64), run)
    cfg = pg_config("a2c", total_frames=128)
    cfg.resume = str(run)
    summary = train_policy_gradient(cfg, run)
    assert summary["frames"] == 128 and summary["updates"] == 2
    with (run / "eval.csv").open() as f:
        assert [int(r["frames"]) for r in csv.DictReader(f)] == [64, 128]
    other = pg_config("ppo", total_frames=128)
    other.resume = str(run)
    with pytest.raises(CheckpointMismatchError, match="algo"):
        train_policy_gradient(other, tmp_path / "other")
