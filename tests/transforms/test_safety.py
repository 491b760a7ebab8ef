"""SafetyFilter: conflict cases, override counting, what a rollout shows, zero-collision property."""

from __future__ import annotations

import pytest
import torch
from mocking import DotsEnv
from tensordict import TensorDict
from torchrl.envs import TransformedEnv, check_env_specs

from sdqn_torchrl._moves import STAY
from sdqn_torchrl.transforms import SafetyFilter

UP, RIGHT, DOWN, LEFT = 0, 1, 2, 3
DOTS = {
    "action_key": ("dots", "move"),
    "position_key": ("dots", "xy"),
    "action_mask_key": ("dots", "legal"),
    "override_key": ("dots", "overridden"),
}


def filtered(positions, actions, mask=None, **kwargs):
    """The executed actions of one env for the given agents' cells and actions."""
    a = len(positions)
    agents = {
        "position": torch.tensor(positions).view(1, a, 2),
        "action": torch.tensor(actions).view(1, a),
    }
    if mask is not None:
        agents["action_mask"] = torch.tensor(mask).view(1, a, 5)
    else:
        kwargs.setdefault("action_mask_key", None)
    td = TensorDict({"agents": TensorDict(agents, [1, a])}, [1])
    out = SafetyFilter(**kwargs)._inv_call(td)
    return out["agents", "action"].view(-1).tolist(), out["agents", "safety_override"].view(-1)


def test_two_agents_into_one_cell_both_stay():
    actions, override = filtered([(1, 0), (1, 2)], [RIGHT, LEFT])
    assert actions == [STAY, STAY] and override.tolist() == [True, True]


def test_swap_both_stay():
    actions, _ = filtered([(1, 0), (1, 1)], [RIGHT, LEFT])
    assert actions == [STAY, STAY]


def test_entering_a_staying_agents_cell_is_stopped_and_the_chain_behind_it_too():
    # 0 stays at (1,2); 1 at (1,1) moves right into it; 2 at (1,0) follows 1: all stopped
    actions, override = filtered([(1, 2), (1, 1), (1, 0)], [STAY, RIGHT, RIGHT])
    assert actions == [STAY, STAY, STAY]
    assert override.tolist() == [False, True, True]  # agent 0 chose stay itself


def test_following_and_rotations_pass_without_a_mask():
    # following an agent into the cell it vacates is legal for the env (no mask given here)
    actions, _ = filtered([(1, 2), (1, 1)], [RIGHT, RIGHT])
    assert actions == [RIGHT, RIGHT]
    # a 4-cycle rotation
    actions, _ = filtered([(0, 0), (0, 1), (1, 1), (1, 0)], [RIGHT, DOWN, LEFT, UP])
    assert actions == [RIGHT, DOWN, LEFT, UP]


def test_mask_forbids_and_grid_bounds():
    free = [True] * 5
    no_up = [False, True, True, True, True]
    actions, _ = filtered([(0, 0), (2, 2)], [UP, UP], mask=[no_up, free])
    assert actions == [STAY, UP]
    # the mask forbids currently occupied cells: following is then stopped (conservative)
    no_right = [True, False, True, True, True]
    actions, _ = filtered([(1, 2), (1, 1)], [RIGHT, RIGHT], mask=[free, no_right])
    assert actions == [RIGHT, STAY]
    # no mask, but grid bounds
    actions, _ = filtered([(0, 0), (2, 2)], [UP, DOWN], grid_shape=(3, 3))
    assert actions == [STAY, STAY]
    actions, _ = filtered([(0, 0), (2, 2)], [DOWN, UP], grid_shape=(3, 3))
    assert actions == [DOWN, UP]


def test_a_masked_move_stops_whoever_runs_into_it():
    # agent 0 at (1,1) may not move right (masked); agent 1 follows it into (1,1), which its
    # (hand-made, permissive) mask allows: the conflict check stops it since agent 0 stays
    free = [True] * 5
    no_right = [True, False, True, True, True]
    actions, override = filtered([(1, 1), (1, 0)], [RIGHT, RIGHT], mask=[no_right, free])
    assert actions == [STAY, STAY]
    assert override.tolist() == [True, True]


def test_bad_arguments():
    with pytest.raises(ValueError, match="stay_action"):
        SafetyFilter(stay_action=0)
    with pytest.raises(ValueError, match="action_deltas"):
        SafetyFilter(action_deltas=[[0, 1, 2]])


def dots_filtered(batch_size=(8,), num_dots=4, **kwargs):
    return TransformedEnv(
        DotsEnv(num_dots=num_dots, batch_size=batch_size, max_steps=1000, seed=4),
        SafetyFilter(**{**DOTS, **kwargs}),
    )


@pytest.mark.parametrize("batch_size", [(), (3,)])
def test_check_env_specs(batch_size):
    check_env_specs(dots_filtered(batch_size, executed_action_key=("dots", "executed")), seed=0)


def test_dots_random_actions_never_collide_and_overrides_are_counted():
    env = dots_filtered(batch_size=(64,), num_dots=6, executed_action_key=("dots", "executed"))
    td = env.rollout(60, break_when_any_done=False)
    assert not td["next", "dots", "bumped"].any()
    override = td["next", "dots", "overridden"].squeeze(-1)  # [N, T, D]
    assert override.any()
    count = td["next", "safety_overrides"].squeeze(-1)
    torch.testing.assert_close(count, override.sum(-1).cumsum(-1))
    # the rollout keeps the policy's action; "executed" is what the env ran
    chosen, executed = td["dots", "move"], td["next", "dots", "executed"]
    torch.testing.assert_close(executed, torch.where(override, STAY, chosen))
    assert (chosen != executed).any()
    # the env really executed it: a dot moved iff its executed action is a move
    moved = (td["next", "dots", "xy"] != td["dots", "xy"]).any(-1)
    assert torch.equal(moved, executed != STAY)


def test_env_without_mask_uses_conflicts_and_bounds():
    # without an action mask the filter knows the grid bounds and the other agents only: on a
    # board without walls that is the whole rule, so nothing may collide
    env = TransformedEnv(
        DotsEnv(num_dots=6, walls=(), batch_size=(32,), seed=5),
        SafetyFilter(**{**DOTS, "action_mask_key": None}, grid_shape=(5, 7)),
    )
    td = env.rollout(40, break_when_any_done=False)
    assert not td["next", "dots", "bumped"].any()
    assert td["next", "dots", "overridden"].any()
    # following into a vacated cell is allowed (the env allows it too)
    moved = (td["next", "dots", "xy"] != td["dots", "xy"]).any(-1)
    assert moved.float().mean() > 0.3


def test_partial_reset_resets_only_that_envs_count():
    env = dots_filtered(batch_size=(3,), num_dots=6)
    td = env.reset()
    for _ in range(30):
        td = env.rand_step(td)["next"]
    count = td["safety_overrides"].clone()
    assert (count > 0).all()
    td["_reset"] = torch.tensor([[False], [False], [True]])
    out = env.reset(td)
    assert out["safety_overrides"][2].item() == 0
    torch.testing.assert_close(out["safety_overrides"][:2], count[:2])
    assert not out["dots", "overridden"][2].any()


# ------------------------------------------------------------------ RMFSEnv
rmfs = pytest.importorskip("sdqn_torchrl.envs")


@pytest.mark.parametrize("batch_size", [(), (4,)])
def test_rmfs_check_env_specs(batch_size):
    env = TransformedEnv(
        rmfs.RMFSEnv(layout="paper", num_agvs=8, batch_size=batch_size, seed=0), SafetyFilter()
    )
    check_env_specs(env, seed=0)


@pytest.mark.parametrize(
    "layout, num_agvs, num_envs, steps", [("paper", 8, 128, 100), ("large", 32, 32, 100)]
)
def test_rmfs_random_actions_through_the_filter_never_collide(
    layout, num_agvs, num_envs, steps, capsys
):
    """>= 100k agent-steps of uniform random actions: zero collisions, AGVs still move."""
    assert num_envs * num_agvs * steps >= 100_000
    env = TransformedEnv(
        rmfs.RMFSEnv(layout=layout, num_agvs=num_agvs, batch_size=[num_envs], seed=0),
        SafetyFilter(),
    )
    td = env.reset()
    collisions = 0
    env_steps_with_a_mover = 0
    moves = overrides = 0
    for _ in range(steps):
        td["agents", "action"] = torch.randint(0, 5, (num_envs, num_agvs))
        step, td = env.step_and_maybe_reset(td)
        nxt = step["next", "agents"]
        collisions += int(nxt["collision"].sum())
        moved = (nxt["position"] != step["agents", "position"]).any(-1)  # [N, A]
        env_steps_with_a_mover += int(moved.any(-1).sum())
        moves += int(moved.sum())
        overrides += int(nxt["safety_override"].sum())
    agent_steps = num_envs * num_agvs * steps
    mover_fraction = env_steps_with_a_mover / (num_envs * steps)
    with capsys.disabled():
        print(
            f"\n[safety {layout} A={num_agvs}] {agent_steps} agent-steps: {collisions} collisions, "
            f"{moves / agent_steps:.3f} of agent-steps move, {overrides / agent_steps:.3f} "
            f"overridden, {mover_fraction:.3f} of env-steps have a mover"
        )
    assert collisions == 0
    assert mover_fraction > 0.9


def test_rmfs_four_action_policy():
    env = TransformedEnv(
        rmfs.RMFSEnv(layout="paper", num_agvs=8, batch_size=[16], num_actions=4, seed=0),
        SafetyFilter(executed_action_key=("agents", "executed_action")),
    )
    td = env.rollout(50, break_when_any_done=False)
    assert td["agents", "action"].max() < 4  # the policy never stays
    assert (td["next", "agents", "executed_action"] == STAY).any()  # the filter does
    assert not td["next", "agents", "collision"].any()


def test_rmfs_partial_reset():
    env = TransformedEnv(
        rmfs.RMFSEnv(layout="paper", num_agvs=8, batch_size=[3], seed=0), SafetyFilter()
    )
    td = env.reset()
    for _ in range(10):
        td = env.rand_step(td)["next"]
    count = td["safety_overrides"].clone()
    assert (count > 0).all()
    td["_reset"] = torch.tensor([[False], [True], [False]])
    out = env.reset(td)
    assert out["safety_overrides"][1].item() == 0
    torch.testing.assert_close(out["safety_overrides"][[0, 2]], count[[0, 2]])


def best_safe(positions, actions, values, mask=None):
    a = len(positions)
    agents = {
        "position": torch.tensor(positions).view(1, a, 2),
        "action": torch.tensor(actions).view(1, a),
        "action_value": torch.tensor(values, dtype=torch.float32).view(1, a, -1),
    }
    kwargs = {"fallback": "best_safe"}
    if mask is not None:
        agents["action_mask"] = torch.tensor(mask).view(1, a, 5)
    else:
        kwargs["action_mask_key"] = None
    td = TensorDict({"agents": TensorDict(agents, [1, a])}, [1])
    out = SafetyFilter(**kwargs)._inv_call(td)
    return out["agents", "action"].view(-1).tolist(), out["agents", "safety_override"].view(-1)


def test_best_safe_fallback_takes_the_next_best_safe_move():
    # one agent at (1,1); UP is masked (a wall): its second choice RIGHT is taken, not stay
    mask = [[False, True, True, True, True]]
    actions, override = best_safe([(1, 1)], [UP], [[3.0, 2.0, 1.0, 0.0]], mask)
    assert actions == [RIGHT] and override.tolist() == [True]
    # every move masked: stay
    actions, _ = best_safe([(1, 1)], [UP], [[3.0, 2.0, 1.0, 0.0]], [[False] * 4 + [True]])
    assert actions == [STAY]


def test_best_safe_never_breaks_a_fine_agent_and_stays_collision_free():
    # agent 0 at (1,0) wants RIGHT into (1,1) where agent 1 stays: refused; its next choice
    # DOWN is free. Agent 1 stays (chose it). A candidate into agent 2's target is refused.
    actions, override = best_safe(
        [(1, 0), (1, 1), (0, 2)],
        [RIGHT, STAY, DOWN],
        [[0.0, 3.0, 2.0, 1.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 3.0, 0.0]],
    )
    assert actions[0] == DOWN and actions[1:] == [STAY, DOWN]
    assert override.tolist() == [True, False, False]


def test_rmfs_best_safe_random_values_never_collide():
    env = TransformedEnv(
        rmfs.RMFSEnv(layout="paper", num_agvs=8, batch_size=[32], num_actions=4, seed=0),
        SafetyFilter(fallback="best_safe"),
    )
    td = env.reset()
    generator = torch.Generator().manual_seed(0)
    stays = 0
    for _ in range(60):
        values = torch.rand(32, 8, 4, generator=generator)
        td["agents", "action_value"] = values
        td["agents", "action"] = values.argmax(-1)
        step, td = env.step_and_maybe_reset(td)
        assert not step["next", "agents", "collision"].any()
        stays += int(
            (step["next", "agents", "position"] == step["agents", "position"]).all(-1).sum()
        )
    assert stays < 32 * 8 * 60 * 0.5  # it mostly finds another move instead of stopping
    with pytest.raises(KeyError, match="action values"):
        td = env.reset()
        td["agents", "action"] = torch.zeros(32, 8, dtype=torch.int64)
        for _ in range(20):  # some move will need a fallback
            _, td = env.step_and_maybe_reset(td)
            td["agents", "action"] = torch.zeros(32, 8, dtype=torch.int64)
    with pytest.raises(ValueError, match="fallback must be"):
        SafetyFilter(fallback="random")
