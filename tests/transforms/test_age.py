"""StepsSinceGoal: counts per agent, zeroes on goals and on (partial) resets."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv, check_env_specs

from sdqn_torchrl.envs import RMFSEnv
from sdqn_torchrl.modules import ShortestPathPolicy
from sdqn_torchrl.transforms import StepsSinceGoal


def test_counts_and_zeroes_on_goals():
    env = TransformedEnv(RMFSEnv("paper", num_agvs=3, batch_size=[4], seed=0), StepsSinceGoal())
    check_env_specs(env, seed=0)
    td = env.rollout(
        120, ShortestPathPolicy(env.base_env.layout, detour_prob=0.0), break_when_any_done=False
    )
    age = td["next", "agents", "goal_age"].squeeze(-1)  # [4, T, 3]
    goal = td["next", "agents", "goal_reached"].squeeze(-1)
    assert goal.any()  # the planner reaches targets
    prev = torch.cat([torch.zeros_like(age[:, :1]), age[:, :-1]], 1)
    torch.testing.assert_close(age, torch.where(goal, 0, prev + 1))


def test_partial_reset_zeroes_only_that_env():
    env = TransformedEnv(RMFSEnv("paper", num_agvs=2, batch_size=[3], seed=0), StepsSinceGoal())
    td = env.reset()
    for _ in range(4):
        td = env.rand_step(td)
        td = td["next"]
    reset = TensorDict({"_reset": torch.tensor([[True], [False], [False]])}, [3])
    out = env.reset(td.clone().update(reset))
    age = out["agents", "goal_age"].squeeze(-1)
    assert (age[0] == 0).all()
    torch.testing.assert_close(age[1:], td["agents", "goal_age"].squeeze(-1)[1:])


def test_errors():
    with pytest.raises(NotImplementedError, match="TransformedEnv"):
        StepsSinceGoal()(TensorDict({}, []))
