"""CollisionAllowance: Algorithm 1's counting, truncation, penalty, partial resets, specs."""

from __future__ import annotations

import pytest
import torch
from mocking import DotsEnv
from tensordict import TensorDict
from torchrl.envs import TransformedEnv, check_env_specs

from sdqn_torchrl.transforms import CollisionAllowance

DOTS = {"collision_key": ("dots", "bumped"), "reward_key": ("dots", "score")}


def dots_env(limit, batch_size=(4,), **kwargs):
    return TransformedEnv(
        DotsEnv(num_dots=3, batch_size=batch_size, max_steps=200, seed=1),
        CollisionAllowance(limit, **DOTS, **kwargs),
    )


def blocked_actions(td, mask_key):
    """For every agent, an action its mask forbids (a sure collision), else stay (4)."""
    mask = td[mask_key]
    blocked = ~mask
    first = blocked.float().argmax(-1)
    return torch.where(blocked.any(-1), first, 4)


def test_count_is_cumulative_colliding_agent_steps():
    env = dots_env(limit=10**6)
    td = env.rollout(60, break_when_any_done=False)
    bumped = td["next", "dots", "bumped"].squeeze(-1).sum(-1)  # [N, T] colliding dots per step
    assert bumped.sum() > 0, "random dots should bump"
    torch.testing.assert_close(td["next", "collision_count"].squeeze(-1), bumped.cumsum(-1))
    # the count is also handed back as state: the root entry of step t is "next" of step t-1
    torch.testing.assert_close(td["collision_count"][:, 1:], td["next", "collision_count"][:, :-1])
    assert (td["collision_count"][:, 0] == 0).all()
    assert not td["next", "truncated"].any()


@pytest.mark.parametrize("limit", [0, 1, 5])
def test_truncates_exactly_when_count_exceeds_limit(limit):
    env = dots_env(limit=limit)
    td = env.rollout(200, break_when_any_done=False)
    count = td["next", "collision_count"].squeeze(-1)
    ended = td["next", "truncated"].squeeze(-1)
    # rollout resets an env after its episode ends: check each env's first episode
    first_end = ended.float().argmax(-1)
    assert ended.any(-1).all(), "every env should run out of collisions in 200 random steps"
    for env_idx in range(count.shape[0]):
        t_end = int(first_end[env_idx])
        assert count[env_idx, t_end] > limit
        assert (count[env_idx, :t_end] <= limit).all()
        # done and truncated are set on the ending step, root and every agent's done; nothing
        # is terminated: the limit truncates, Q-targets bootstrap
        for key in ["done", "truncated", ("dots", "done")]:
            assert td["next", key][env_idx, t_end].all(), key
        assert not td["next", "terminated"][env_idx, t_end].any()


def test_limit_zero_first_collision_ends_the_episode():
    base = DotsEnv(num_dots=2, batch_size=(3,), seed=0)
    env = TransformedEnv(base, CollisionAllowance(0, **DOTS))
    td = env.reset()
    td["dots", "move"] = blocked_actions(td, ("dots", "legal"))
    td = env.step(td)
    collided = td["next", "dots", "bumped"].any(-2).squeeze(-1)
    assert collided.any()
    assert torch.equal(td["next", "truncated"].squeeze(-1), collided)
    assert not td["next", "terminated"].any()
    assert torch.equal(td["next", "dots", "done"].all(-2).squeeze(-1), collided)


def test_rollout_stops_on_collision_limit():
    env = dots_env(limit=2, batch_size=())
    td = env.rollout(500)  # break_when_any_done=True
    assert td["next", "done"][-1].all()
    assert td["next", "collision_count"][-1].item() > 2
    assert td.shape[0] < 500


def test_penalty_replaces_the_colliding_agents_reward_only():
    env = dots_env(limit=10**6, penalty=-7.0)
    td = env.rollout(40, break_when_any_done=False)
    bumped = td["next", "dots", "bumped"]
    reward = td["next", "dots", "score"]
    assert bumped.any()
    assert (reward[bumped] == -7.0).all()
    assert (reward[~bumped] >= 0).all()  # arrival +1 or 0: untouched


def test_partial_reset_resets_only_that_env():
    env = dots_env(limit=10**6, batch_size=(3,))
    td = env.reset()
    for _ in range(30):
        td = env.rand_step(td)
        td = td["next"]
    count = td["collision_count"].clone()
    assert (count > 0).all()
    td["_reset"] = torch.tensor([[False], [True], [False]])
    out = env.reset(td)
    assert out["collision_count"][1].item() == 0
    torch.testing.assert_close(out["collision_count"][[0, 2]], count[[0, 2]])


def test_step_and_maybe_reset_resets_the_terminated_envs_counter():
    env = dots_env(limit=3, batch_size=(6,))
    td = env.reset()
    seen_reset = False
    for _ in range(100):
        td["dots", "move"] = blocked_actions(td, ("dots", "legal"))
        before = td["collision_count"].clone()
        step, td = env.step_and_maybe_reset(td)
        ended = step["next", "done"].squeeze(-1)
        after = step["next", "collision_count"].squeeze(-1)
        if ended.any() and (~ended).any():
            seen_reset = True
            assert (td["collision_count"][ended] == 0).all()
            torch.testing.assert_close(
                td["collision_count"][~ended], step["next", "collision_count"][~ended]
            )
        assert (after >= before.squeeze(-1)).all()
    assert seen_reset


def test_explicit_done_keys_and_errors():
    env = dots_env(limit=0, done_keys=["terminated"])
    td = env.reset()
    td["dots", "move"] = blocked_actions(td, ("dots", "legal"))
    td = env.step(td)
    ended = td["next", "collision_count"] > 0
    assert torch.equal(td["next", "terminated"], ended)
    # only the listed key was touched: the env's "done" is still False (it only truncates)
    assert not td["next", "done"].any()
    with pytest.raises(ValueError, match="non-negative integer"):
        CollisionAllowance(-1)
    with pytest.raises(RuntimeError, match="done_keys"):
        _ = CollisionAllowance(1).done_keys
    with pytest.raises(NotImplementedError, match="TransformedEnv"):
        CollisionAllowance(1)(TensorDict({}, []))


def test_missing_collision_key_has_a_clear_error():
    env = TransformedEnv(DotsEnv(batch_size=(2,)), CollisionAllowance(1))
    with pytest.raises(KeyError, match="collision_key"):
        env.rand_step(env.reset())


@pytest.mark.parametrize("batch_size", [(), (3,)])
def test_check_env_specs(batch_size):
    check_env_specs(dots_env(limit=2, batch_size=batch_size), seed=0)


# ------------------------------------------------------------------ RMFSEnv
rmfs = pytest.importorskip("sdqn_torchrl.envs")


@pytest.mark.parametrize("batch_size", [(), (4,)])
def test_rmfs_check_env_specs(batch_size):
    env = TransformedEnv(
        rmfs.RMFSEnv(layout="paper", num_agvs=4, batch_size=batch_size, seed=0),
        CollisionAllowance(limit=3),
    )
    check_env_specs(env, seed=0)
    assert env.observation_spec["collision_count"].shape == (*batch_size, 1)


def test_rmfs_blocked_moves_count_and_end_the_episode():
    env = TransformedEnv(
        rmfs.RMFSEnv(layout="paper", num_agvs=2, batch_size=[5], seed=0),
        CollisionAllowance(limit=4),
    )
    td = env.reset()
    total = torch.zeros(5, dtype=torch.int64)
    for _ in range(20):
        td["agents", "action"] = blocked_actions(td, ("agents", "action_mask"))
        step, td = env.step_and_maybe_reset(td)
        collided = step["next", "agents", "collision"].squeeze(-1).sum(-1)
        total = total + collided
        ended = total > 4
        assert torch.equal(step["next", "collision_count"].squeeze(-1), total)
        assert torch.equal(step["next", "truncated"].squeeze(-1), ended)
        assert not step["next", "terminated"].any()
        agent_done = step["next", "agents", "done"].squeeze(-1)
        assert agent_done[ended].all()
        goal = step["next", "agents", "goal_reached"].squeeze(-1)
        assert torch.equal(agent_done[~ended], goal[~ended])
        # the ended envs were reset by step_and_maybe_reset
        assert (td["collision_count"].squeeze(-1)[ended] == 0).all()
        total = torch.where(ended, 0, total)


def test_rmfs_partial_reset():
    env = TransformedEnv(
        rmfs.RMFSEnv(layout="paper", num_agvs=8, batch_size=[3], seed=0),
        CollisionAllowance(limit=10**6),
    )
    td = env.reset()
    for _ in range(10):
        td = env.rand_step(td)["next"]
    count = td["collision_count"].clone()
    assert (count > 0).all()
    td["_reset"] = torch.tensor([[True], [False], [False]])
    out = env.reset(td)
    assert out["collision_count"][0].item() == 0
    torch.testing.assert_close(out["collision_count"][1:], count[1:])


def test_limit_truncates_a_2_agv_episode_and_leaves_the_bystander_non_terminal():
    # issue 11: the limit used to set every AGV's ("agents", "terminated"), so the Q-target of
    # an AGV that did nothing wrong stopped bootstrapping
    env = TransformedEnv(
        rmfs.RMFSEnv(layout="paper", num_agvs=2, batch_size=[1], seed=0), CollisionAllowance(0)
    )
    td = env.reset()
    blocked = blocked_actions(td, ("agents", "action_mask"))
    assert blocked[0, 0] != 4, "agent 0 must have a blocked move at the start cell"
    td["agents", "action"] = torch.stack([blocked[:, 0], torch.full_like(blocked[:, 0], 4)], -1)
    step = env.step(td)["next"]
    collided = step["agents", "collision"].squeeze(-1)[0]
    assert collided.tolist() == [True, False]
    assert step["done"].all() and step["truncated"].all()  # the collector resets the warehouse
    assert step["agents", "done"].all()
    assert not step["terminated"].any()
    assert not step["agents", "terminated"][0, 1].any()  # the AGV that did not collide
    assert not step["agents", "terminated"][0, 0].any()  # the limit is not a terminal state


def test_leg_end_stays_terminal_under_the_collision_limit():
    env = TransformedEnv(
        rmfs.RMFSEnv(layout="paper", num_agvs=1, batch_size=[1], seed=0), CollisionAllowance(0)
    )
    from sdqn_torchrl.modules import ShortestPathPolicy

    planner = ShortestPathPolicy(env.base_env.layout)
    td = env.reset()
    for _ in range(60):
        step = env.step(planner(td))
        nxt = step["next"]
        if nxt["agents", "goal_reached"].any():
            assert nxt["agents", "terminated"].all()  # a real terminal: no bootstrap
            assert not nxt["truncated"].any() and not nxt["done"].any()
            return
        td = step["next"]
    raise AssertionError("the planner should reach its first pod within 60 steps")
