"""Shielded RL: DDQN whose training env executes every joint action through the PIBT shield."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from sdqn_torchrl.config import TrainConfig
from sdqn_torchrl.envs import PHASE_IDLE
from sdqn_torchrl.training.dqn import build_dqn_objective, build_qnet, make_qvalue_actor
from sdqn_torchrl.training.env_factory import EXECUTED_ACTION, make_train_env
from sdqn_torchrl.training.exploration import ChosenActionFirst
from sdqn_torchrl.training.guided import agents_to_samples


def _cfg(agvs: int = 4, **algo) -> TrainConfig:
    cfg = TrainConfig()
    cfg.env.num_agvs, cfg.env.num_actions = agvs, 5
    cfg.algo.shield = "pibt"
    for key, value in algo.items():
        setattr(cfg.algo, key, value)
    return cfg


def _up_forever(td):
    """A policy that always proposes "up" (action 0) with "up" as its first preference."""
    action = torch.zeros(td["agents", "position"].shape[:-1], dtype=torch.int64)
    td.set(("agents", "action"), action)
    td.set(("agents", "action_value"), torch.nn.functional.one_hot(action, 5).float())
    return td


def test_the_training_shield_finishes_steps_without_collisions_and_records_what_it_executed():
    env = make_train_env(_cfg(8), batch_size=4, seed=0)
    td = env.rollout(40, _up_forever, break_when_any_done=False)
    assert not bool(td["next", "agents", "collision"].any())
    proposal, executed = td["agents", "action"], td[("next", *EXECUTED_ACTION)]
    assert bool((proposal == 0).all())
    # eight AGVs driving up into the top wall: the shield changed some of those moves
    assert bool((executed != proposal).any())
    # the next positions are those of the executed actions (the env ran them)
    deltas = torch.tensor([[-1, 0], [0, 1], [1, 0], [0, -1], [0, 0]])
    moved = td["agents", "position"] + deltas[executed]
    assert torch.equal(moved, td["next", "agents", "position"])


def test_the_replay_stores_the_executed_action_or_the_proposal_as_configured():
    env = make_train_env(_cfg(8), batch_size=2, seed=1)
    batch = env.rollout(30, _up_forever, break_when_any_done=False)
    executed = agents_to_samples(batch, executed_key=EXECUTED_ACTION)
    proposed = agents_to_samples(batch)
    assert bool((proposed["action"] == 0).all())
    busy = batch["agents", "phase"].reshape(-1) != PHASE_IDLE
    assert torch.equal(executed["action"], batch[("next", *EXECUTED_ACTION)].reshape(-1)[busy])
    assert bool((executed["action"] != proposed["action"]).any())
    with pytest.raises(KeyError, match="executed_action_key"):
        agents_to_samples(batch.exclude(("next", *EXECUTED_ACTION)), executed_key=EXECUTED_ACTION)


def test_the_q_target_of_a_shielded_transition_is_attached_to_the_executed_action():
    # Double DQN on a stored transition (s, a_executed, r, s'): torchrl's priority is the squared
    # TD error (Q(s, a_executed) - (r + gamma * (1 - terminated) * Q_target(s', argmax Q(s'))))^2
    torch.manual_seed(0)
    cfg = _cfg(8)
    env = make_train_env(cfg, batch_size=2, seed=2)
    batch = env.rollout(20, _up_forever, break_when_any_done=False)
    samples = agents_to_samples(batch, executed_key=EXECUTED_ACTION)[:64]
    net = build_qnet(cfg, samples["observation"].shape[-3], 5, (16, 16))
    loss_module, _, _ = build_dqn_objective(cfg.algo, make_qvalue_actor(net, 5, False))
    loss_module(samples)
    with torch.no_grad():
        q = net(samples["observation"].float())
        q_next = net(samples["next", "observation"].float())  # target net == online net here
        best_next = q_next.argmax(-1, keepdim=True)
        target = samples["next", "reward"] + cfg.algo.gamma * (
            1 - samples["next", "terminated"].float()
        ) * q_next.gather(-1, best_next)
        chosen = q.gather(-1, samples["action"].unsqueeze(-1))
    expected = (chosen - target).square().reshape(-1)
    assert torch.allclose(samples["td_error"].reshape(-1), expected, atol=1e-6)
    # the proposals (always "up", action 0) would have given other errors
    proposal = q[:, :1]
    assert bool((samples["action"] != 0).any())
    assert not torch.allclose((proposal - target).square().reshape(-1), expected)


def test_busy_step_cost_and_override_penalty_enter_the_reward():
    cfg = _cfg(8, step_cost=0.25, override_penalty=2.0)
    cfg.shaping.enabled = False
    env = make_train_env(cfg, batch_size=2, seed=3)
    td = env.rollout(25, _up_forever, break_when_any_done=False)
    reward = td["next", "agents", "reward"].squeeze(-1)
    busy = (td["agents", "phase"] != PHASE_IDLE).squeeze(-1)
    goal = td["next", "agents", "goal_reached"].squeeze(-1).float()
    override = td["next", "agents", "safety_override"].squeeze(-1).float()
    expected = goal * cfg.env.goal_reward - 0.25 * busy.float() - 2.0 * override
    assert torch.allclose(reward, expected)
    assert bool(override.any())


def test_a_shield_needs_stay_and_a_penalty_needs_a_shield():
    cfg = _cfg(2)
    cfg.env.num_actions = 4
    with pytest.raises(ValueError, match="env.num_actions=5"):
        make_train_env(cfg, batch_size=1, seed=0)
    cfg = _cfg(2, shield="none", override_penalty=1.0)
    with pytest.raises(ValueError, match="override_penalty needs a training shield"):
        make_train_env(cfg, batch_size=1, seed=0)


def test_an_explored_action_becomes_the_shields_first_preference():
    values = torch.tensor([[[0.9, 0.5, 0.1, -0.2, 0.0], [0.1, 0.2, 0.3, 0.4, 0.5]]])
    td = TensorDict(
        {("agents", "action"): torch.tensor([[3, 4]]), ("agents", "action_value"): values},
        batch_size=[1],
    )
    out = ChosenActionFirst()(td)["agents", "action_value"]
    assert out.argmax(-1).tolist() == [[3, 4]]
    # the others keep the network's order behind the chosen action
    order = out[0, 0].argsort(descending=True).tolist()
    assert order == [3, 0, 1, 2, 4]


def test_train_dqn_through_the_shield_trains_and_collides_nowhere(tmp_path, tiny):
    from sdqn_torchrl.training import train_dqn

    cfg = tiny()
    cfg.env.num_agvs, cfg.env.num_actions = 4, 5
    cfg.algo.shield, cfg.algo.step_cost = "pibt", 0.01
    cfg.eval.safety_filter, cfg.eval.safety_fallback = True, "pibt"
    summary = train_dqn(cfg, tmp_path)
    assert summary["updates"] > 0
    assert summary["collisions"] == 0.0


@pytest.mark.parametrize("strict", [True, False, "after_stall"])
def test_the_shields_zone_strictness_is_a_config_key(strict):
    from omegaconf import OmegaConf

    from sdqn_torchrl.training.env_factory import pibt_options

    cfg = OmegaConf.merge(
        OmegaConf.structured(TrainConfig), {"eval": {"pibt_strict_zones": strict}}
    )
    assert pibt_options(cfg)["pibt_strict_zones"] == strict


def test_an_unknown_zone_strictness_is_an_error_naming_the_key():
    from omegaconf import OmegaConf

    from sdqn_torchrl.training.env_factory import pibt_options

    cfg = OmegaConf.merge(
        OmegaConf.structured(TrainConfig), {"eval": {"pibt_strict_zones": "often"}}
    )
    with pytest.raises(ValueError, match="eval.pibt_strict_zones must be true, false or after"):
        pibt_options(cfg)
