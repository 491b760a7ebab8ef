"""PIBTPolicy: finishes whole multi-AGV jobs without collisions, on any valid layout."""

from __future__ import annotations

import pytest
import torch

from sdqn_torchrl.envs import RMFSEnv, WarehouseLayout
from sdqn_torchrl.evaluation import evaluate_policy
from sdqn_torchrl.modules.pibt import PIBTPolicy


@pytest.mark.parametrize("num_agvs", [2, 4, 8])
def test_finishes_paper_jobs_without_collisions(num_agvs):
    env = RMFSEnv("paper", num_agvs=num_agvs, batch_size=[2], seed=0, max_steps=4000)
    metrics = evaluate_policy(env, PIBTPolicy(env.layout, seed=0), seed=7, detect_cycles=False)
    assert all(metrics.finished)
    assert sum(metrics.collisions) == 0
    # the reference numbers of NOTES section 7 (3,609 / 3,747 / 4,060), with slack for 2 jobs
    reference = {2: 3609, 4: 3747, 8: 4060}[num_agvs]
    assert metrics.summary()["action_length"] < 1.1 * reference


def test_a_custom_ascii_layout_works():
    layout = WarehouseLayout.from_ascii(
        """
        @.@.@.
        .PP.P.
        ......
        .PP.PP
        ..S..S
        """
    )
    env = RMFSEnv(layout, num_agvs=3, batch_size=[3], seed=1, max_steps=3000)
    metrics = evaluate_policy(env, PIBTPolicy(layout, seed=1), seed=1, detect_cycles=False)
    assert all(metrics.finished)
    assert sum(metrics.collisions) == 0


def test_deterministic_given_the_seed_and_partial_resets_restart_priorities():
    def run(seed):
        env = RMFSEnv("paper", num_agvs=4, batch_size=[2], seed=0, max_steps=60)
        return env.rollout(60, PIBTPolicy(env.layout, seed=seed), break_when_any_done=False)

    a, b = run(0), run(0)
    assert torch.equal(a["agents", "action"], b["agents", "action"])
    policy = PIBTPolicy("paper", seed=0)
    env = RMFSEnv("paper", num_agvs=4, batch_size=[2], seed=0)
    td = env.reset()
    for _ in range(5):
        td = env.step(policy(td))["next"]
    assert (policy.planner.elapsed[0] > 0).any()
    # a partial reset of env 0 (job_steps == 0 there) restarts its priorities only
    td = env.reset(td.set("_reset", torch.tensor([[True], [False]])))
    before = policy.planner.elapsed[1].copy()
    policy(td)
    assert (policy.planner.elapsed[0] == 0).all()
    assert (policy.planner.elapsed[1] >= before).all()


def test_unbatched_env():
    env = RMFSEnv("paper", num_agvs=2, seed=0, max_steps=50)
    td = env.rollout(50, PIBTPolicy(env.layout), break_when_any_done=False)
    assert td["agents", "action"].shape == (50, 2)
    assert not bool(td["next", "agents", "collision"].any())
