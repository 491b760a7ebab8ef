"""StallLimit: steps since the last goal event, truncation (not termination), resets, specs."""

from __future__ import annotations

import pytest
import torch
from mocking import DotsEnv
from torchrl.envs import Compose, TransformedEnv, check_env_specs

from sdqn_torchrl.envs import RMFSEnv
from sdqn_torchrl.modules import ShortestPathPolicy
from sdqn_torchrl.transforms import CollisionAllowance, StallLimit


def test_counts_steps_since_any_goal_and_truncates_on_a_reusable_env():
    env = TransformedEnv(
        DotsEnv(num_dots=3, batch_size=(4,), max_steps=500, seed=2),
        StallLimit(8, goal_key=("dots", "arrived")),
    )
    check_env_specs(env)
    td = env.rollout(200, break_when_any_done=False)
    count = td["next", "stall_steps"].squeeze(-1)  # [N, T]
    arrived = td["next", "dots", "arrived"].squeeze(-1).any(-1)
    truncated = td["next", "truncated"].squeeze(-1)
    assert arrived.any() and truncated.any(), "random dots should both arrive and stall"
    # recompute: +1 per step, 0 on a goal event, and from 0 again after each (auto)reset
    expected = torch.zeros_like(count)
    prev = torch.zeros(count.shape[0], dtype=count.dtype)
    for t in range(count.shape[1]):
        prev = torch.where(arrived[:, t], 0, prev + 1)
        expected[:, t] = prev
        prev = torch.where(truncated[:, t], 0, prev)
    torch.testing.assert_close(count, expected)
    assert torch.equal(truncated, count > 8)
    # the per-dot done keys are set with the root ones (discovered from the done spec)
    assert td["next", "dots", "done"].squeeze(-1).all(-1)[truncated].all()


def test_truncation_is_not_termination_on_rmfs():
    env = TransformedEnv(RMFSEnv("paper", num_agvs=2, batch_size=[3], seed=0), StallLimit(4))
    td = env.rollout(30, break_when_any_done=False)  # random moves: no goal within 4 steps
    truncated = td["next", "truncated"].squeeze(-1)
    assert truncated.any()
    assert td["next", "done"].squeeze(-1)[truncated].all()
    assert td["next", "agents", "done"].squeeze(-1).all(-1)[truncated].all()
    # Q-targets keep bootstrapping through a time limit
    assert not td["next", "terminated"].any()
    assert not td["next", "agents", "terminated"].squeeze(-1).any(-1)[truncated].any()


def test_a_policy_that_makes_progress_is_never_cut():
    env = TransformedEnv(
        RMFSEnv("paper", num_agvs=1, batch_size=[2], seed=1),
        # the longest shortest leg on the paper layout is ~30 steps
        Compose(CollisionAllowance(0), StallLimit(60)),
    )
    planner = ShortestPathPolicy(env.base_env.layout, detour_prob=0.0)
    td = env.rollout(400, planner, break_when_any_done=False)
    assert td["next", "stall_steps"].max() <= 60
    assert not td["next", "done"].any()


@pytest.mark.parametrize("bad", [0, -3, 2.5, True])
def test_bad_limit_fails_clearly(bad):
    with pytest.raises(ValueError, match="max_steps must be an integer >= 1"):
        StallLimit(bad)
