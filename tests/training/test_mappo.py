"""MAPPO and IPPO (``algo=mappo`` / ``algo=ippo``): ClipPPOLoss + GAE, centralised vs own critic."""

from __future__ import annotations

import pytest
import torch

from sdqn_torchrl.config import ALGO_SCHEMAS, TrainConfig
from sdqn_torchrl.training import make_env, train_policy_gradient
from sdqn_torchrl.training.policy_gradient import (
    add_agent_state,
    agent_samples,
    make_actor_critic,
    make_gae,
    make_pg_loss,
)
from tests.training.team_runs import run_sdqn_train


def marl_config(name: str, **algo) -> TrainConfig:
    """A MAPPO / IPPO run of a few seconds: 4 warehouses x 2 AGVs, 64 frames, one evaluation."""
    cfg = TrainConfig(algo=ALGO_SCHEMAS[name]())
    cfg.env.num_envs = 4
    cfg.env.num_agvs = 2
    cfg.algo.total_frames = 64
    cfg.algo.frames_per_batch = 64
    cfg.algo.minibatch_size = 32
    cfg.algo.ppo_epochs = 2
    cfg.collision.limit = 10
    cfg.eval.jobs = 1
    cfg.eval.max_steps = 20
    cfg.eval.every_frames = 64
    cfg.checkpoint_every_frames = 64
    cfg.logger.log_every_frames = 64
    cfg.progress = False
    for key, value in algo.items():
        setattr(cfg.algo, key, value)
    return cfg


def test_mappo_s_critic_sees_the_warehouse_and_ippo_s_only_the_agv():
    mappo, ippo = marl_config("mappo"), marl_config("ippo")
    env = make_env(mappo, 3, seed=0)
    _, central = make_actor_critic(mappo, env.full_action_spec_unbatched, (16, 16))
    _, own = make_actor_critic(ippo, env.full_action_spec_unbatched, (16, 16))
    assert own.in_keys == [("agents", "observation")]
    assert central.in_keys == [("agents", "observation"), ("agents", "state")]
    batch = add_agent_state(env.rollout(4, break_when_any_done=False))
    assert batch["agents", "state"].shape == (3, 4, 2, 7, 16, 16)
    values = central(batch.clone())["agents", "state_value"]
    assert values.shape == (3, 4, 2, 1)
    # the same own planes, another warehouse state: another value
    other = batch.clone()
    other.set(("agents", "state"), ~batch["agents", "state"])
    assert not torch.allclose(values, central(other)["agents", "state_value"])


def test_mappo_losses_are_finite_on_collected_samples():
    cfg = marl_config("mappo")
    env = make_env(cfg, 2, seed=0)
    actor, critic = make_actor_critic(cfg, env.full_action_spec_unbatched, (16, 16))
    with torch.no_grad():
        batch = env.rollout(6, actor, break_when_any_done=False)
        batch = make_gae(cfg, critic)(add_agent_state(batch))
    samples = agent_samples(batch)
    assert samples["agents", "state"].shape[1:] == (7, 16, 16)
    loss_td = make_pg_loss(cfg, actor, critic)(samples)
    for key in ("loss_objective", "loss_critic", "loss_entropy"):
        assert torch.isfinite(loss_td[key])
    assert float(loss_td["kl_approx"]) == pytest.approx(0.0, abs=1e-6)  # log-probs wired


@pytest.mark.parametrize("name", ["mappo", "ippo"])
def test_train_runs_and_writes_the_decentralised_actor(tmp_path, name):
    summary = train_policy_gradient(marl_config(name), tmp_path / "run")
    assert summary["algo"] == name and summary["frames"] == 64
    assert summary["updates"] == 2 * 4  # 2 epochs x 128 AGV-samples / 32
    policy = torch.load(tmp_path / "run" / "policy.pt", weights_only=True)
    assert policy["architecture"]["class"] == "PaperActorNet"
    assert policy["architecture"]["in_channels"] == 5  # the actor sees its own planes only


@pytest.mark.parametrize("name", ["mappo", "ippo"])
def test_sdqn_train_runs(tmp_path, name):
    args = [
        f"algo={name}",
        "env.num_agvs=2",
        "env.num_envs=4",
        "algo.total_frames=64",
        "algo.frames_per_batch=64",
        "algo.minibatch_size=64",
        "algo.ppo_epochs=1",
        "eval.jobs=1",
        "eval.max_steps=20",
        "progress=false",
        "logger=none",
    ]
    summary = run_sdqn_train(tmp_path, args)
    assert summary["algo"] == name and summary["frames"] == 64 and summary["updates"] == 2
