"""The warehouse's global state (QMIX's mixer, MAPPO's critic): agent-ordered planes."""

from __future__ import annotations

import pytest
import torch

from sdqn_torchrl.config import TrainConfig
from sdqn_torchrl.training import make_env
from sdqn_torchrl.training.global_state import add_global_state, state_channels, warehouse_state


def test_a_small_case_by_hand():
    # 2 warehouses x 2 AGVs on a 3x4 grid
    position = torch.tensor([[[0, 0], [2, 3]], [[1, 1], [1, 2]]])
    target = torch.tensor([[[0, 3], [2, 3]], [[2, 0], [0, 0]]])
    loaded = torch.tensor([[[False], [False]], [[True], [False]]])
    phase = torch.tensor([[[0], [3]], [[1], [0]]])  # warehouse 0: AGV 1 idle
    pod_map = torch.zeros(2, 3, 4, dtype=torch.bool)
    pod_map[1, 0, 3] = True
    state = warehouse_state(position, target, loaded, phase, pod_map)
    assert state.shape == (2, state_channels(2), 3, 4) == (2, 7, 3, 4)
    assert state.dtype == torch.bool

    def cells(plane: torch.Tensor) -> list[tuple[int, int]]:
        return [tuple(rc) for rc in plane.nonzero().tolist()]

    w0, w1 = state[0], state[1]
    assert cells(w0[0]) == [(0, 0)] and cells(w0[1]) == [(0, 3)] and cells(w0[2]) == []
    # an idle AGV has a cell and no target
    assert cells(w0[3]) == [(2, 3)] and cells(w0[4]) == [] and cells(w0[5]) == []
    assert cells(w0[6]) == []
    # a loaded AGV is marked on its own cell in its load plane
    assert cells(w1[0]) == [(1, 1)] and cells(w1[1]) == [(2, 0)] and cells(w1[2]) == [(1, 1)]
    assert cells(w1[3]) == [(1, 2)] and cells(w1[4]) == [(0, 0)] and cells(w1[5]) == []
    assert cells(w1[6]) == [(0, 3)]


def test_the_state_of_a_rollout_agrees_with_the_agents_planes():
    cfg = TrainConfig()
    cfg.env.num_agvs = 3
    batch = add_global_state(make_env(cfg, 2, seed=0).rollout(6, break_when_any_done=False))
    state, obs = batch["next", "state"], batch["next", "agents", "observation"]
    assert state.shape == (2, 6, 10, 16, 16)
    for i in range(3):  # encoder channels: position, last_position, target, loaded, others
        assert torch.equal(state[:, :, 3 * i], obs[:, :, i, 0])
        busy = batch["next", "agents", "phase"][:, :, i, 0] != 3
        assert torch.equal(state[:, :, 3 * i + 1], obs[:, :, i, 2] & busy[..., None, None])
        assert torch.equal(state[:, :, 3 * i + 2], obs[:, :, i, 0] & obs[:, :, i, 3])
    assert torch.equal(state[:, :, -1], batch["next", "pod_map"])


def test_no_agents_is_a_clear_error():
    with pytest.raises(ValueError, match="env.num_agvs must be >= 1"):
        state_channels(0)
