"""The four transforms together, with torchrl's own transforms, on DotsEnv and RMFSEnv."""

from __future__ import annotations

import pytest
import torch
from mocking import DOTS_KEYS, DotsEnv
from torchrl.collectors import Collector
from torchrl.envs import Compose, RewardSum, StepCounter, TransformedEnv, check_env_specs

import sdqn_torchrl.transforms as transforms
from sdqn_torchrl.transforms import (
    BinaryMapEncoder,
    CollisionAllowance,
    DistanceShaping,
    SafetyFilter,
)


def test_public_api():
    assert sorted(transforms.__all__) == [
        "BinaryMapEncoder",
        "BusyStepCost",
        "CollisionAllowance",
        "DistanceShaping",
        "OverridePenalty",
        "SafetyFilter",
        "StallLimit",
        "StepsSinceGoal",
    ]


def dots_training_env(batch_size, safety=False):
    chain = [
        CollisionAllowance(3, collision_key=("dots", "bumped"), reward_key=("dots", "score")),
        DistanceShaping(
            reward_key=("dots", "score"),
            goal_key=("dots", "arrived"),
            collision_key=("dots", "bumped"),
            position_key=DOTS_KEYS["position_key"],
            last_position_key=DOTS_KEYS["last_position_key"],
            target_key=DOTS_KEYS["target_key"],
        ),
        BinaryMapEncoder((5, 7), out_key=("dots", "planes"), pod_map_key="board", **DOTS_KEYS),
        StepCounter(max_steps=30),
        RewardSum(in_keys=[("dots", "score")], out_keys=[("dots", "episode_score")]),
    ]
    if safety:
        chain.insert(
            0,
            SafetyFilter(
                action_key=("dots", "move"),
                position_key=("dots", "xy"),
                action_mask_key=("dots", "legal"),
                override_key=("dots", "overridden"),
            ),
        )
    return TransformedEnv(DotsEnv(num_dots=3, batch_size=batch_size, seed=6), Compose(*chain))


@pytest.mark.parametrize("batch_size", [(), (4,)])
@pytest.mark.parametrize("safety", [False, True])
def test_dots_composed_check_env_specs(batch_size, safety):
    check_env_specs(dots_training_env(batch_size, safety), seed=0)


def rmfs_training_env(num_envs, num_agvs=4, safety=False, **kwargs):
    rmfs = pytest.importorskip("sdqn_torchrl.envs")
    chain = [CollisionAllowance(limit=5), DistanceShaping(), BinaryMapEncoder((16, 16), **kwargs)]
    if safety:
        chain.insert(0, SafetyFilter())
    return TransformedEnv(
        rmfs.RMFSEnv(layout="paper", num_agvs=num_agvs, batch_size=num_envs, seed=0),
        Compose(*chain),
    )


@pytest.mark.parametrize("batch_size", [(), (4,)])
@pytest.mark.parametrize("safety", [False, True])
def test_rmfs_composed_check_env_specs(batch_size, safety):
    check_env_specs(rmfs_training_env(batch_size, safety=safety, pod_map=True), seed=0)


def test_rmfs_composed_partial_resets_per_env():
    """Envs that run out of collisions are reset (their count restarts), the others go on."""
    env = rmfs_training_env([16], num_agvs=8)
    td = env.reset()
    saw_partial = False
    for _ in range(40):
        td["agents", "action"] = torch.randint(0, 5, (16, 8))
        step, td = env.step_and_maybe_reset(td)
        ended = step["next", "done"].squeeze(-1)
        count = step["next", "collision_count"]
        assert torch.equal(ended, (count > 5).squeeze(-1))
        assert (td["collision_count"][ended] == 0).all()
        torch.testing.assert_close(td["collision_count"][~ended], count[~ended])
        # the reset envs' observation is the fresh start state, rendered again
        start = env.base_env.start_cells
        assert (td["agents", "position"][ended] == start).all()
        planes = td["agents", "observation"][ended][..., 0, :, :]  # position planes
        assert (planes[..., start[:, 0], start[:, 1]].diagonal(dim1=-2, dim2=-1) == 1).all()
        saw_partial |= bool(ended.any() & (~ended).any())
    assert saw_partial


def test_collector_runs_the_composed_env():
    env = rmfs_training_env([8], num_agvs=2)
    collector = Collector(
        env,
        policy=None,
        frames_per_batch=8 * 10,
        total_frames=8 * 20,
        auto_register_policy_transforms=False,
    )
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2
    batch = batches[0]
    assert batch["next", "agents", "observation"].shape[-3:] == (5, 16, 16)
    # the counter adds each step's colliding agent-steps to the count the step started from
    # (0 after a reset), and the episode is truncated exactly when it passes the limit (5)
    count = batch["next", "collision_count"].squeeze(-1)  # [8, 10]
    bumped = batch["next", "agents", "collision"].squeeze(-1).sum(-1)
    assert torch.equal(count, batch["collision_count"].squeeze(-1) + bumped)
    assert torch.equal(batch["next", "truncated"].squeeze(-1), count > 5)
