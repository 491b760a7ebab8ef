"""PIBTPolicy: finishes whole multi-AGV jobs without collisions, on any valid layout."""

from __future__ import annotations

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sdqn_torchrl.envs import LayoutError, RMFSEnv, WarehouseLayout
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


@st.composite
def _layouts(draw):
    """Random small warehouses: pod blocks between aisles, some pods turned into aisles (dead
    ends, pockets, cycle-free maps), 1-3 stations on the bottom row."""
    blocks_r, blocks_c = draw(st.integers(1, 3)), draw(st.integers(1, 3))
    height, width = 3 * blocks_r + 1, 3 * blocks_c + 1
    rows = [["." if r % 3 == 0 or c % 3 == 0 else "P" for c in range(width)] for r in range(height)]
    for r in range(height):
        for c in range(width):
            if rows[r][c] == "P" and draw(st.integers(0, 3)) == 0:
                rows[r][c] = "."
            elif rows[r][c] == "." and 0 < r < height - 1 and draw(st.integers(0, 5)) == 0:
                rows[r][c] = "P"  # cut aisles: dead ends and cycle-free pieces
    for c in draw(st.lists(st.integers(0, width - 1), min_size=1, max_size=3, unique=True)):
        rows[height - 1][c] = "S"
    free = [(r, c) for r in range(height) for c in range(width) if rows[r][c] == "."]
    for r, c in free[: draw(st.integers(1, min(6, len(free))))]:
        rows[r][c] = "@"
    return "\n".join("".join(r) for r in rows)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(text=_layouts(), seed=st.integers(0, 2**16), data=st.data())
def test_random_layouts_never_collide_or_strand(text, seed, data):
    try:
        # as the env validates it (random station assignment: every pod to every station)
        layout = WarehouseLayout.from_ascii(text).validate(station_assignment="random")
    except LayoutError:
        return
    num_agvs = data.draw(st.integers(1, len(layout.start_cells)))
    env = RMFSEnv(layout, num_agvs=num_agvs, batch_size=[2], seed=seed)
    width = layout.shape[1]
    fields = torch.stack([layout.distance_fields(loaded=f).flatten(1) for f in (False, True)])
    td = env.rollout(120, PIBTPolicy(layout, seed=seed), break_when_any_done=False)
    assert not bool(td["next", "agents", "collision"].any())

    def reachable(agents):
        pos, target = agents["position"], agents["target"]
        loaded = agents["loaded"].squeeze(-1).long()
        t = target[..., 0] * width + target[..., 1]
        return fields[loaded, t, pos[..., 0] * width + pos[..., 1]] < (1 << 30)

    # no move of the planner makes a reachable target unreachable (random station assignment
    # can hand out a station that is unreachable from the pod: the layout's fault, not a move's)
    before, after = td["agents"], td["next", "agents"]
    same = (before["target"] == after["target"]).all(-1) & (
        before["loaded"] == after["loaded"]
    ).squeeze(-1)
    assert not bool((same & reachable(before) & ~reachable(after)).any())
