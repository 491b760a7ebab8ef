from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import check_env_specs, step_mdp

from sdqn_torchrl.envs import LayoutError, RMFSEnv, WarehouseLayout
from sdqn_torchrl.evaluation import evaluate_policy
from sdqn_torchrl.modules import ShortestPathPolicy

TINY = """
@.@.
.PP.
...S
"""


@pytest.mark.parametrize("num_agvs", [1, 2, 8])
@pytest.mark.parametrize("batch_size", [(), (3,)])
def test_check_env_specs(num_agvs, batch_size):
    env = RMFSEnv("paper", num_agvs=num_agvs, batch_size=batch_size, seed=0)
    check_env_specs(env)


def test_keys_and_shapes():
    env = RMFSEnv("paper", num_agvs=3, batch_size=[2], seed=0)
    td = env.reset()
    assert td["agents", "position"].shape == (2, 3, 2)
    assert td["agents", "position"].dtype == torch.int64
    assert td["agents", "loaded"].dtype == torch.bool
    assert td["agents", "action_mask"].shape == (2, 3, 5)
    assert td["pod_map"].shape == (2, 16, 16)
    assert int(td["pod_map"].sum()) == 200
    assert td["agents", "target"].shape == (2, 3, 2)
    starts = torch.tensor(env.layout.start_cells[:3])
    assert torch.equal(td["agents", "position"][0], starts)


def test_four_action_mode():
    env = RMFSEnv("paper", num_agvs=1, num_actions=4, seed=0)
    assert env.full_action_spec["agents", "action"].space.n == 4


def test_bad_arguments():
    with pytest.raises(LayoutError, match="9 AGVs were requested"):
        RMFSEnv("paper", num_agvs=9)
    with pytest.raises(LayoutError, match="positive integer"):
        RMFSEnv("paper", num_agvs=0)
    with pytest.raises(ValueError, match="num_actions"):
        RMFSEnv("paper", num_actions=3)
    env = RMFSEnv("paper", seed=0)
    td = env.reset()
    td["agents", "action"] = torch.tensor([7])
    with pytest.raises(ValueError, match="must be in 0..4"):
        env.step(td)


@pytest.mark.parametrize("bad", [-1, 5, 7])
def test_out_of_range_actions_raise_and_leave_the_state_alone(bad):
    # the range check is the step's own gather (no host sync): it must still catch negative
    # actions (which `take` would wrap) before any state changes, in a batch with good actions
    env = RMFSEnv("paper", num_agvs=2, batch_size=[3], seed=0)
    td = env.reset()
    before = env._pos.clone()
    action = torch.zeros(3, 2, dtype=torch.int64)
    action[1, 1] = bad
    td["agents", "action"] = action
    with pytest.raises(ValueError, match=rf"must be in 0..4.*{bad}"):
        env.step(td)
    assert torch.equal(env._pos, before) and int(env._steps.sum()) == 0
    td["agents", "action"] = torch.full((3, 2), 4)  # the env is still usable
    assert env.step(td)["next", "agents", "position"].shape == (3, 2, 2)


def test_step_makes_no_host_sync(monkeypatch):
    # `.item()` per step was the action range check; the step must not call it any more
    env = RMFSEnv("paper", num_agvs=2, batch_size=[4], seed=0)
    td = env.reset()
    td["agents", "action"] = torch.randint(5, (4, 2), generator=torch.Generator().manual_seed(0))

    def no_item(self):
        raise AssertionError("Tensor.item() called in RMFSEnv.step")

    monkeypatch.setattr(torch.Tensor, "item", no_item)
    for _ in range(3):
        td = env.step(td)["next"].clone()
        td["agents", "action"] = torch.full((4, 2), 4)


def _step(env, td, actions):
    td["agents", "action"] = torch.tensor(actions).reshape(td["agents", "position"].shape[:-1])
    td = env.step(td)
    return td["next"], step_mdp(td)


def test_blocked_moves_are_collisions_and_revert():
    env = RMFSEnv("paper", num_agvs=2, seed=0)  # starts (0,1), (0,2)
    td = env.reset()
    # AGV 0 up leaves the grid; AGV 1 left enters AGV 0's cell (which stays)
    nxt, td = _step(env, td, [0, 3])
    assert nxt["agents", "collision"].flatten().tolist() == [True, True]
    assert nxt["agents", "position"].tolist() == [[0, 1], [0, 2]]
    assert nxt["agents", "reward"].flatten().tolist() == [-1.0, -1.0]
    # two AGVs swapping cells: both blocked
    nxt, td = _step(env, td, [1, 3])
    assert nxt["agents", "collision"].all()
    # following into a vacated cell is allowed: AGV 0 left to (0,0), AGV 1 follows to (0,1)
    nxt, td = _step(env, td, [3, 3])
    assert not nxt["agents", "collision"].any()
    assert nxt["agents", "position"].tolist() == [[0, 0], [0, 1]]
    assert nxt["agents", "last_position"].tolist() == [[0, 1], [0, 2]]


def test_two_agvs_into_one_cell_both_blocked():
    layout = WarehouseLayout.from_ascii("@.@\nP.P\nS..\n")
    env = RMFSEnv(layout, num_agvs=2, seed=0)
    td = env.reset()
    nxt, _ = _step(env, td, [1, 3])  # both into (0, 1)
    assert nxt["agents", "collision"].all()
    assert nxt["agents", "position"].tolist() == [[0, 0], [0, 2]]


def test_task_cycle_and_pod_conservation():
    layout = WarehouseLayout.from_ascii(TINY)
    env = RMFSEnv(layout, num_agvs=1, seed=0)
    policy = ShortestPathPolicy(layout, detour_prob=0.0)
    td = env.reset()
    phases, pods_total = [], layout.num_pods
    for _ in range(200):
        td = policy(td)
        td = env.step(td)
        nxt = td["next"]
        carried = int(nxt["agents", "loaded"].sum())
        assert int(nxt["pod_map"].sum()) + carried == pods_total
        phases.append(int(nxt["agents", "phase"]))
        if nxt["done"].item():
            break
        td = step_mdp(td)
    assert nxt["terminated"].item() and int(nxt["pods_returned"]) == pods_total
    # the phases cycle 0 -> 1 -> 2 -> 0 ... -> 3
    changes = [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
    assert changes[:4] == [0, 1, 2, 0] and changes[-1] == 3


def test_leg_end_is_agent_terminal_not_episode_end():
    layout = WarehouseLayout.from_ascii(TINY)
    env = RMFSEnv(layout, num_agvs=1, batch_size=[2], seed=0)
    policy = ShortestPathPolicy(layout, detour_prob=0.0)
    td = env.rollout(40, policy, break_when_any_done=False)
    goal = td["next", "agents", "goal_reached"]
    assert goal.any()
    assert torch.equal(
        td["next", "agents", "terminated"][~td["next", "done"].squeeze(-1)],
        goal[~td["next", "done"].squeeze(-1)],
    )
    # reaching a goal does not end the episode
    first_goal = goal[0, :, 0, 0].nonzero()[0].item()
    assert not td["next", "done"][0, first_goal].item()
    assert td["next", "agents", "reward"][0, first_goal].item() == 1.0


def test_partial_reset_only_resets_masked_envs():
    env = RMFSEnv("paper", num_agvs=2, batch_size=[3], seed=0)
    td = env.rollout(20, break_when_any_done=False)
    before = env._pos.clone()
    steps_before = env._steps.clone()
    reset = torch.tensor([[True], [False], [False]])
    out = env.reset(td[:, -1]["next"].clone().set("_reset", reset))
    assert torch.equal(out["agents", "position"][1:], before[1:])
    assert out["job_steps"][0].item() == 0 and torch.equal(env._steps[1:], steps_before[1:])
    assert out["agents", "position"][0].tolist() == [list(c) for c in env.layout.start_cells[:2]]


def test_same_seed_same_rollout():
    def run(seed):
        env = RMFSEnv("paper", num_agvs=2, batch_size=[2], seed=seed)
        torch.manual_seed(0)
        return env.rollout(50, break_when_any_done=False)

    a, b, c = run(1), run(1), run(2)
    assert torch.equal(a["next", "agents", "target"], b["next", "agents", "target"])
    assert not torch.equal(a["agents", "target"][:, 0], c["agents", "target"][:, 0])


def test_action_mask_marks_walls_forbidden_and_occupied():
    env = RMFSEnv("paper", num_agvs=2, seed=0)  # (0,1), (0,2)
    td = env.reset()
    mask = td["agents", "action_mask"]
    # AGV 0 at (0,1): up leaves the grid; right is occupied by AGV 1; down is a pod (ok unloaded)
    assert mask[0].tolist() == [False, False, True, True, True]
    assert mask[1].tolist() == [False, True, True, False, True]


def test_shortest_path_completes_paper_job_one_agv():
    env = RMFSEnv("paper", num_agvs=1, batch_size=[2], seed=0)
    metrics = evaluate_policy(env, ShortestPathPolicy(env.layout, detour_prob=0.0))
    summary = metrics.summary()
    assert summary["completion_degree"] == 1.0
    assert summary["collisions"] == 0
    assert 3000 < summary["action_length"] < 4200  # the paper: 3609.44


def test_render_frame_shows_agents():
    env = RMFSEnv("paper", num_agvs=2, seed=0)
    env.reset()
    frame = env.render(cell_pixels=8)
    assert frame.shape == (128, 128, 3) and frame.dtype.name == "uint8"
    centre = frame[0 * 8 + 4, 1 * 8 + 4]
    assert tuple(centre) == (40, 90, 220)  # unloaded AGV blue


def _tensor_attributes(env: RMFSEnv) -> dict[str, torch.Tensor]:
    return {k: v for k, v in vars(env).items() if isinstance(v, torch.Tensor)}


DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.mark.parametrize("device", DEVICES)
def test_to_device_moves_every_state_tensor(device):
    env = RMFSEnv("paper", num_agvs=2, batch_size=[3], seed=0, station_assignment="nearest")
    env.rollout(3, break_when_any_done=False)
    moved = env.to(device)
    assert moved is env and env.device == torch.device(device)
    assert env.observation_spec.device == env.device
    off = {k: v.device for k, v in _tensor_attributes(env).items() if v.device != env.device}
    assert not off, f"state left behind by env.to({device!r}): {off}"
    assert env._generator.device == env.device
    td = env.rollout(3, break_when_any_done=False)
    assert td.device == env.device


def test_every_tensor_attribute_is_registered_for_to():
    # env.to(device) short-circuits on the env's own device (torchrl's EnvBase.to), so apply a
    # function that makes new tensors: every tensor attribute must be replaced, none left behind
    env = RMFSEnv("paper", num_agvs=2, batch_size=[3], seed=0, station_assignment="nearest")
    env.reset()
    before = _tensor_attributes(env)
    env._apply(lambda t: t.clone())
    after = _tensor_attributes(env)
    assert after.keys() == before.keys()
    kept = sorted(k for k in before if after[k] is before[k])
    assert not kept, f"not registered in rmfs._STATE / rmfs._TABLES: {kept}"
    for key in before:
        assert torch.equal(after[key], before[key]), key
