"""Shielded training of the multi-agent learners (VDN, QMIX, IPPO, MAPPO) through the PIBT shield."""

from __future__ import annotations

import pytest
import torch
from torch.distributions import Categorical
from torchrl.envs.utils import ExplorationType, set_exploration_type

from sdqn_torchrl.config import ALGO_SCHEMAS, QMIXConfig, TrainConfig, VDNConfig
from sdqn_torchrl.envs import PHASE_IDLE
from sdqn_torchrl.training.env_factory import EXECUTED_ACTION, make_train_env, replay_action_key
from sdqn_torchrl.training.policy_files import load_qnet
from sdqn_torchrl.training.policy_gradient import (
    agent_samples,
    make_actor_critic,
    make_gae,
    make_pg_loss,
    shielded_collection_policy,
    train_on_executed,
    train_policy_gradient,
)
from sdqn_torchrl.training.qmix import train_qmix
from sdqn_torchrl.training.value_decomposition import team_transitions
from sdqn_torchrl.training.vdn import train_vdn
from tests.training.team_runs import run_sdqn_train, team_config


def _shielded(cfg: TrainConfig, **algo) -> TrainConfig:
    """``cfg`` trained and validated through the PIBT shield, with a step cost."""
    cfg.env.num_actions = 5
    cfg.algo.shield = "pibt"
    cfg.algo.step_cost = 0.01
    for key, value in algo.items():
        setattr(cfg.algo, key, value)
    cfg.eval.safety_filter, cfg.eval.safety_fallback = True, "pibt"
    return cfg


def ppo_config(name: str, **algo) -> TrainConfig:
    """A shielded IPPO / MAPPO run: 4 warehouses x 2 AGVs, 64 frames, one evaluation."""
    cfg = TrainConfig(algo=ALGO_SCHEMAS[name]())
    cfg.env.num_envs, cfg.env.num_agvs = 4, 2
    cfg.algo.total_frames = cfg.algo.frames_per_batch = 64
    cfg.algo.minibatch_size, cfg.algo.ppo_epochs = 32, 2
    cfg.eval.jobs, cfg.eval.max_steps, cfg.eval.every_frames = 1, 20, 64
    cfg.checkpoint_every_frames = cfg.logger.log_every_frames = 64
    cfg.progress = False
    return _shielded(cfg, **algo)


def _up_forever(td):
    """Every AGV proposes "up" (action 0), with "up" as its first preference."""
    action = torch.zeros(td["agents", "position"].shape[:-1], dtype=torch.int64)
    td.set(("agents", "action"), action)
    td.set(("agents", "action_value"), torch.nn.functional.one_hot(action, 5).float())
    return td


@pytest.mark.parametrize("train, schema", [(train_vdn, VDNConfig), (train_qmix, QMIXConfig)])
def test_a_shielded_value_decomposition_run_finishes_without_collisions(tmp_path, train, schema):
    cfg = _shielded(team_config(schema()))
    summary = train(cfg, tmp_path / "run")
    assert summary["frames"] == 128 and summary["updates"] > 0
    assert torch.isfinite(torch.tensor(summary["loss"]))
    assert summary["collisions"] == 0.0  # validated behind the PIBT shield
    load_qnet(cfg, tmp_path / "run" / "policy_best.pt")


@pytest.mark.parametrize("name", ["ippo", "mappo"])
def test_a_shielded_ppo_run_finishes_without_collisions(tmp_path, name):
    cfg = ppo_config(name)
    summary = train_policy_gradient(cfg, tmp_path / "run")
    assert summary["algo"] == name and summary["frames"] == 64 and summary["updates"] == 8
    assert summary["collisions"] == 0.0
    # sdqn-eval loads the actor as itself; its greedy values are the actor's logits
    net = load_qnet(cfg, tmp_path / "run" / "policy_best.pt")
    assert type(net).__name__ == "PaperActorNet"


@pytest.mark.parametrize("global_state", [False, True])
def test_the_team_replay_stores_the_executed_joint_action(global_state):
    cfg = _shielded(team_config(QMIXConfig() if global_state else VDNConfig()))
    cfg.env.num_agvs = 8  # eight AGVs driving up into the top wall: the shield changes moves
    env = make_train_env(cfg, batch_size=2, seed=1)
    batch = env.rollout(30, _up_forever, break_when_any_done=False)
    key = replay_action_key(cfg.algo)
    assert key == EXECUTED_ACTION
    executed = team_transitions(batch, global_state=global_state, executed_key=key)
    proposed = team_transitions(batch, global_state=global_state)
    assert bool((proposed["agents", "action"] == 0).all())
    assert torch.equal(executed["agents", "action"], batch[("next", *key)].reshape(60, 8))
    assert bool((executed["agents", "action"] != proposed["agents", "action"]).any())
    # the next planes are those of the executed actions: the env ran them
    deltas = torch.tensor([[-1, 0], [0, 1], [1, 0], [0, -1], [0, 0]])
    moved = batch["agents", "position"] + deltas[batch[("next", *key)]]
    assert torch.equal(moved, batch["next", "agents", "position"])
    with pytest.raises(KeyError, match="executed_action_key"):
        team_transitions(batch.exclude(("next", *key)), executed_key=key)
    cfg.algo.shield_action = "proposal"
    assert replay_action_key(cfg.algo) is None


def test_the_ppo_collection_policy_ranks_by_the_logits_with_the_sampled_action_first():
    cfg = ppo_config("mappo")
    env = make_train_env(cfg, batch_size=3, seed=0)
    actor, _ = make_actor_critic(cfg, env.full_action_spec_unbatched, (16, 16))
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        td = shielded_collection_policy(actor, "pibt")(env.reset())
    values, logits, action = (
        td["agents", "action_value"],
        td["agents", "logits"],
        td["agents", "action"],
    )
    assert torch.equal(values.argmax(-1), action)
    # behind the sampled action, the other moves keep the order of the logits
    rest = ~torch.nn.functional.one_hot(action, 5).bool()
    assert torch.equal(values[rest], logits[rest])
    assert shielded_collection_policy(actor, "none") is actor


@pytest.mark.parametrize("shield_action", ["executed", "proposal"])
def test_ppo_trains_on_the_executed_action_and_its_log_prob_under_the_policy(shield_action):
    torch.manual_seed(0)
    cfg = ppo_config("ippo", shield_action=shield_action)
    cfg.env.num_agvs = 8
    env = make_train_env(cfg, batch_size=2, seed=1)
    actor, critic = make_actor_critic(cfg, env.full_action_spec_unbatched, (16, 16))
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        batch = env.rollout(
            30, shielded_collection_policy(actor, "pibt"), break_when_any_done=False
        )
    proposal, proposal_lp = batch["agents", "action"].clone(), batch["agents", "action_log_prob"]
    executed = batch[("next", *EXECUTED_ACTION)]
    assert bool((proposal != executed).any())
    key = replay_action_key(cfg.algo)
    if key is not None:
        train_on_executed(batch, key)
    with torch.no_grad():
        make_gae(cfg, critic)(batch)
    samples = agent_samples(batch)
    busy = batch["agents", "phase"].reshape(-1) != PHASE_IDLE
    stored = (executed if shield_action == "executed" else proposal).reshape(-1)[busy]
    assert torch.equal(samples["agents", "action"], stored)
    # the behaviour log-probability the loss reads is the stored action's under the policy
    logits = batch["agents", "logits"].reshape(-1, 5)[busy]
    expected = Categorical(logits=logits).log_prob(stored)
    torch.testing.assert_close(samples["agents", "action_log_prob"], expected)
    if shield_action == "proposal":
        torch.testing.assert_close(expected, proposal_lp.reshape(-1)[busy])
    # with the collecting weights the ratio is 1: ClipPPOLoss recomputes the same log-prob
    loss_td = make_pg_loss(cfg, actor, critic)(samples)
    assert float(loss_td["kl_approx"]) == pytest.approx(0.0, abs=1e-6)
    assert "action_value" not in samples["agents"].keys()


def test_sdqn_train_runs_a_shielded_mappo(tmp_path):
    args = [
        "algo=mappo",
        "algo.shield=pibt",
        "algo.step_cost=0.01",
        "env.num_agvs=2",
        "env.num_actions=5",
        "env.num_envs=4",
        "algo.total_frames=64",
        "algo.frames_per_batch=64",
        "algo.minibatch_size=64",
        "algo.ppo_epochs=1",
        "eval.jobs=1",
        "eval.max_steps=20",
        "eval.safety_filter=true",
        "eval.safety_fallback=pibt",
        "progress=false",
        "logger=none",
    ]
    summary = run_sdqn_train(tmp_path, args)
    assert summary["algo"] == "mappo" and summary["frames"] == 64 and summary["collisions"] == 0
