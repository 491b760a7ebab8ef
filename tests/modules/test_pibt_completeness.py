"""PIBT finishes every job on generated maps: 200 random block layouts, random fleets.

Small maps (sides 8-16, every start position a start cell, fleets from one AGV up to the
start-cell count) keep the whole property under a minute on one core; the full-size sweep (sides
16-64) is ``benchmarks/pibt_completeness.py``.
"""

from __future__ import annotations

import random

import pytest
import torch
from torchrl.envs.utils import step_mdp

from sdqn_torchrl.envs import RMFSEnv, WarehouseLayout
from sdqn_torchrl.modules.pibt import PIBTPolicy

LAYOUTS = 200


def run_job(layout: WarehouseLayout, num_agvs: int, seed: int) -> tuple[bool, int, int]:
    """``(finished, steps, collisions)`` of one PIBT job; a job with no goal for longer than
    any leg can take in a free warehouse is deadlocked and stops there."""
    height, width = layout.shape
    patience = 4 * (height + width) + 100
    env = RMFSEnv(layout, num_agvs=num_agvs, seed=seed, max_steps=10**6)
    policy = PIBTPolicy(layout, seed=seed)
    td = env.reset()
    since_goal = collisions = 0
    for step in range(1, 10**6):
        td = env.step(policy(td))
        nxt = td["next"]
        collisions += int(nxt["agents", "collision"].sum())
        if int(nxt["pods_returned"]) == layout.num_pods:
            return True, step, collisions
        since_goal = 0 if bool(nxt["agents", "goal_reached"].any()) else since_goal + 1
        if since_goal > patience:
            return False, step, collisions
        td = step_mdp(td, exclude_action=True)
    return False, step, collisions


@pytest.mark.xfail(
    reason="known deadlocks: dense fleets on small generated maps with one or two stations jam "
    "(loaded AGVs lifting beside a held dead-end zone wall in the AGV the zone's holder must "
    "push); the first failing seed is in the assertion message (benchmarks/pibt_completeness.py lists all). Strict: a fix makes this XPASS, "
    "then drop the marker",
    strict=True,
)
def test_pibt_finishes_every_job_on_200_generated_layouts():
    torch.set_num_threads(1)
    rng = random.Random(0)
    failures = []
    for seed in range(LAYOUTS):
        layout = WarehouseLayout.random_grid(seed, min_size=8, max_size=16)
        num_agvs = rng.randint(1, len(layout.start_cells))
        finished, steps, collisions = run_job(layout, num_agvs, seed)
        if not finished or collisions:
            failures.append(f"seed {seed}: {layout!r}, {num_agvs} AGVs, {steps} steps")
            break  # one counterexample settles the property (the benchmark lists them all)
    assert not failures, "\n".join(failures)
