"""TokenPassingPolicy: finishes fleet jobs without collisions, plans from any state, parks; with
the dead-end-zone rule, its plans keep one loaded AGV per zone and pass the PIBT shield unchanged."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import step_mdp

from sdqn_torchrl._pibt_tables import grid_zones
from sdqn_torchrl.envs import RMFSEnv, WarehouseLayout
from sdqn_torchrl.evaluation import evaluate_policy
from sdqn_torchrl.modules.planners import make_planner
from sdqn_torchrl.modules.token_passing import TokenPassingPolicy
from sdqn_torchrl.training.guided import make_teacher
from sdqn_torchrl.transforms import SafetyFilter


@pytest.mark.parametrize("num_agvs, bound", [(2, 3_800), (8, 4_100)])
def test_finishes_paper_jobs_without_collisions(num_agvs, bound):
    env = RMFSEnv("paper", num_agvs=num_agvs, batch_size=[2], seed=0, max_steps=4_000)
    policy = TokenPassingPolicy(env.layout)
    m = evaluate_policy(env, policy, detect_cycles=False, seed=7, stall_steps=1_000)
    assert m.finished == [True, True]
    assert m.collisions == [0, 0]
    # token passing's reference numbers (NOTES 7): 3,623 (2 AGVs), 3,973 (8 AGVs)
    assert m.summary()["action_length"] <= bound
    assert policy.stats[2] == 0 or policy.stats[2] < policy.stats[0]


def test_64_agvs_on_large_do_not_collide():
    env = RMFSEnv("large", num_agvs=64, batch_size=[1], seed=0, max_steps=150)
    policy = TokenPassingPolicy(env.layout)
    m = evaluate_policy(env, policy, detect_cycles=False, seed=0)
    assert m.collisions == [0] and m.legs_completed[0] > 64  # every AGV got its pod, some more


def _random_steps(env, td, steps, seed):
    gen = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        mask = td["agents", "action_mask"].reshape(-1, 5).float()
        action = torch.multinomial(mask, 1, generator=gen).reshape(td["agents", "phase"].shape[:-1])
        td["agents", "action"] = action
        td = step_mdp(env.step(td))
    return td


def test_takes_over_from_any_state_unbatched():
    # random moves first (the planner has never seen the job), then the planner to the end
    env = RMFSEnv("paper", num_agvs=4, seed=0, max_steps=3_000)
    policy = TokenPassingPolicy(env.layout)
    td = _random_steps(env, env.reset(), 40, seed=1)
    collisions = 0
    for _ in range(3_000):
        out = env.step(policy(td))
        collisions += int(out["next", "agents", "collision"].sum())
        td = step_mdp(out)
        if bool(td["done"]):
            break
    assert collisions == 0
    assert int(td["pods_returned"]) == env.layout.num_pods
    assert policy.stats[1] >= 1  # it detected the foreign start and planned from scratch


def test_replans_when_an_agv_leaves_its_plan():
    env = RMFSEnv("paper", num_agvs=4, batch_size=[2], seed=0)
    policy = TokenPassingPolicy(env.layout)
    td = env.reset()
    for _ in range(10):
        td = step_mdp(env.step(policy(td)))
    restarts = int(policy.stats[1])
    td = _random_steps(env, td, 1, seed=0)  # someone probably leaves its plan
    td = policy(td)
    assert int(policy.stats[1]) > restarts
    out = env.step(td)
    assert not bool(out["next", "agents", "collision"].any())


def test_new_jobs_restart_the_plans():
    env = RMFSEnv("paper", num_agvs=2, batch_size=[1], seed=0, max_steps=60)
    policy = TokenPassingPolicy(env.layout)
    first = evaluate_policy(env, policy, detect_cycles=False, seed=3)
    again = evaluate_policy(env, policy, detect_cycles=False, seed=3)
    # deterministic, no state carried over from the first job
    for key in ("agent_actions", "legs_completed", "completion_degree", "collisions"):
        assert getattr(first, key) == getattr(again, key)


def test_more_agvs_than_pods_park_out_of_the_way():
    # 4 AGVs, 2 pods: two AGVs are idle from the start on the top aisle; the busy ones must
    # still finish, and idle ones drive to served pod spots once there are any
    layout = WarehouseLayout.from_ascii("@@@@.\n.PP..\n....S\n")
    env = RMFSEnv(layout, num_agvs=4, batch_size=[4], seed=0, max_steps=200)
    m = evaluate_policy(env, TokenPassingPolicy(layout), detect_cycles=False, seed=0)
    assert all(m.finished) and sum(m.collisions) == 0


def test_bad_arguments():
    with pytest.raises(ValueError, match="horizon must be"):
        TokenPassingPolicy("paper", horizon=1)
    with pytest.raises(ValueError, match="max_expansions must be positive"):
        TokenPassingPolicy("paper", max_expansions=0)


def _loaded_zones(zone, td, width):
    """Dead-end zone of every loaded AGV (-1: unloaded or outside zones), ``[N, A]``."""
    pos = td["agents", "position"]
    z = zone[(pos[..., 0] * width + pos[..., 1]).numpy()]
    return np.where(td["agents", "loaded"].reshape(z.shape).numpy(), z, -1)


def test_zone_rule_keeps_one_loaded_agv_per_zone_over_a_whole_job():
    env = RMFSEnv("paper", num_agvs=8, batch_size=[2], seed=0, max_steps=2_000)
    width = env.layout.shape[1]
    zone, num_zones = grid_zones(env.layout)
    policy = TokenPassingPolicy(env.layout, zone_rule=True)
    env.set_seed(5)
    td = env.reset()
    collisions = 0
    for _ in range(2_000):
        before = _loaded_zones(zone, td, width)
        out = env.step(policy(td))
        collisions += int(out["next", "agents", "collision"].sum())
        td = step_mdp(out)
        after = _loaded_zones(zone, td, width)
        for b in range(after.shape[0]):
            # rule (b): a zone never holds two loaded AGVs ...
            counts = np.bincount(after[b][after[b] >= 0], minlength=num_zones)
            assert counts.max(initial=0) <= 1
            # ... and (the shield's form) a loaded AGV enters one only if it was empty before
            occupied = np.bincount(before[b][before[b] >= 0], minlength=num_zones)
            entered = after[b][(after[b] >= 0) & (after[b] != before[b])]
            assert (occupied[entered] == 0).all()
        if bool(td["done"].all()):
            break
    assert collisions == 0
    assert (td["pods_returned"] == env.layout.num_pods).all()  # every job finished


def test_zone_rule_plans_pass_the_strict_shield_unchanged():
    def overrides(zone_rule: bool) -> int:
        base = RMFSEnv("paper", num_agvs=8, batch_size=[2], seed=0)
        env = TransformedEnv(base, SafetyFilter(fallback="pibt"))  # default: strict, minimal
        policy = TokenPassingPolicy(base.layout, zone_rule=zone_rule)
        env.set_seed(0)
        td = env.reset()
        for _ in range(300):
            td = step_mdp(env.step(policy(td)))
        return int(td["safety_overrides"].sum())

    assert overrides(zone_rule=True) == 0
    assert overrides(zone_rule=False) > 0  # plain token passing fills station zones


def test_token_passing_zones_by_name():
    planner = make_planner("token_passing_zones", "paper")
    assert isinstance(planner, TokenPassingPolicy) and planner.zone_rule
    assert not make_planner("token_passing", "paper").zone_rule
    assert not make_planner("token_passing_zones", "paper", zone_rule=False).zone_rule
    assert make_teacher("token_passing_zones", "paper").zone_rule
