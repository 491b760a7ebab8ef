"""BinaryMapEncoder: plane semantics, channels, dtypes, specs, reuse, the paper observation."""

from __future__ import annotations

import pytest
import torch
from mocking import DOTS_KEYS, DotsEnv
from tensordict import TensorDict
from torchrl.data import Binary
from torchrl.envs import TransformedEnv, check_env_specs

from sdqn_torchrl.envs import PHASE_IDLE
from sdqn_torchrl.transforms import BinaryMapEncoder


def reference_planes(position, last, target, loaded, grid_shape, pods=None):
    """Loop-based reference rendering ``[*B, A, C, H, W]`` (float)."""
    lead = position.shape[:-1]
    flat_pos = position.reshape(-1, lead[-1], 2)
    flat_last = last.reshape(-1, lead[-1], 2)
    flat_target = target.reshape(-1, lead[-1], 2)
    flat_loaded = loaded.reshape(-1, lead[-1])
    channels = 5 if pods is None else 6
    out = torch.zeros(flat_pos.shape[0], lead[-1], channels, *grid_shape)
    for e in range(flat_pos.shape[0]):
        for i in range(lead[-1]):
            out[e, i, 0, flat_pos[e, i, 0], flat_pos[e, i, 1]] = 1
            out[e, i, 1, flat_last[e, i, 0], flat_last[e, i, 1]] = 1
            out[e, i, 2, flat_target[e, i, 0], flat_target[e, i, 1]] = 1
            out[e, i, 3] = float(flat_loaded[e, i])
            for j in range(lead[-1]):
                if j != i:
                    out[e, i, 4, flat_pos[e, j, 0], flat_pos[e, j, 1]] = 1
            if pods is not None:
                out[e, i, 5] = pods.reshape(-1, *grid_shape)[e].float()
    return out.reshape(*lead, channels, *grid_shape)


def random_coords(batch, agents, grid_shape, generator):
    height, width = grid_shape

    def cells():
        return torch.stack(
            [
                torch.randint(height, (*batch, agents), generator=generator),
                torch.randint(width, (*batch, agents), generator=generator),
            ],
            -1,
        )

    return TensorDict(
        {
            "agents": TensorDict(
                {
                    "position": cells(),
                    "last_position": cells(),
                    "target": cells(),
                    "loaded": torch.rand((*batch, agents, 1), generator=generator) > 0.5,
                },
                [*batch, agents],
            ),
            "pod_map": torch.rand((*batch, height, width), generator=generator) > 0.7,
        },
        batch,
    )


@pytest.mark.parametrize("batch", [(), (3,), (2, 4)])
@pytest.mark.parametrize("grid_shape", [(6, 9), (16, 16)])
def test_matches_loop_reference(batch, grid_shape):
    gen = torch.Generator().manual_seed(0)
    # random cells may coincide: covers two agents in one cell (the "others" own-cell fix)
    td = random_coords(batch, 5, grid_shape, gen)
    enc = BinaryMapEncoder(grid_shape, pod_map=True)
    out = enc(td.clone())["agents", "observation"]
    a = td["agents"]
    ref = reference_planes(
        a["position"], a["last_position"], a["target"], a["loaded"], grid_shape, td["pod_map"]
    )
    assert out.shape == (*batch, 5, 6, *grid_shape)
    torch.testing.assert_close(out, ref)


def test_others_with_two_agents_in_one_cell():
    position = torch.tensor([[[1, 1], [1, 1], [0, 2]]])
    td = TensorDict(
        {
            "agents": TensorDict(
                {
                    "position": position,
                    "last_position": position,
                    "target": position,
                    "loaded": torch.zeros(1, 3, 1, dtype=torch.bool),
                },
                [1, 3],
            )
        },
        [1],
    )
    others = BinaryMapEncoder((3, 3), channels=("others",))(td)["agents", "observation"][0, :, 0]
    # agents 0 and 1 share (1, 1): each sees the other there; agent 2 sees (1, 1) only
    assert others[0, 1, 1] == 1 and others[0, 0, 2] == 1 and others[0].sum() == 2
    assert others[1, 1, 1] == 1 and others[1].sum() == 2
    assert others[2, 1, 1] == 1 and others[2].sum() == 1


def test_channel_order_dtype_and_loaded_plane():
    gen = torch.Generator().manual_seed(1)
    td = random_coords((2,), 3, (4, 5), gen)
    enc = BinaryMapEncoder((4, 5), channels=("loaded", "target"), dtype=torch.bool)
    out = enc(td)["agents", "observation"]
    assert out.dtype == torch.bool and out.shape == (2, 3, 2, 4, 5)
    loaded = td["agents", "loaded"].squeeze(-1)
    assert torch.equal(out[:, :, 0].all(-1).all(-1), loaded)
    assert torch.equal(out[:, :, 0].any(-1).any(-1), loaded)
    assert (out[:, :, 1].sum((-1, -2)) == 1).all()
    assert enc.num_channels == 2


def test_bad_arguments():
    with pytest.raises(ValueError, match="channels"):
        BinaryMapEncoder((4, 4), channels=("position", "velocity"))
    with pytest.raises(ValueError, match="channels"):
        BinaryMapEncoder((4, 4), channels=("position", "position"))
    with pytest.raises(ValueError, match="grid_shape"):
        BinaryMapEncoder((4,))
    with pytest.raises(KeyError, match="position_key"):
        TransformedEnv(DotsEnv(), BinaryMapEncoder((5, 7))).observation_spec  # noqa: B018


def dots_encoded(batch_size=(4,), **kwargs):
    return TransformedEnv(
        DotsEnv(num_dots=3, batch_size=batch_size, seed=2),
        BinaryMapEncoder(
            (5, 7), out_key=("dots", "planes"), pod_map_key="board", **DOTS_KEYS, **kwargs
        ),
    )


@pytest.mark.parametrize("batch_size", [(), (4,)])
@pytest.mark.parametrize("dtype", [torch.float32, torch.bool])
def test_dots_env_reset_and_step(batch_size, dtype):
    env = dots_encoded(batch_size, pod_map=True, dtype=dtype)
    spec = env.observation_spec["dots", "planes"]
    assert isinstance(spec, Binary) and spec.dtype == dtype
    assert spec.shape == (*batch_size, 3, 6, 5, 7)
    check_env_specs(env, seed=0)
    td = env.rollout(15, break_when_any_done=False)
    for planes, data in ((td["dots", "planes"], td), (td["next", "dots", "planes"], td["next"])):
        d = data["dots"]
        ref = reference_planes(
            d["xy"], d["prev_xy"], d["goal_xy"], d["carrying"], (5, 7), data["board"]
        )
        torch.testing.assert_close(planes.float(), ref)
        assert spec.is_in(planes[:, 0] if batch_size else planes[0])


# ------------------------------------------------------------------ RMFSEnv
rmfs = pytest.importorskip("sdqn_torchrl.envs")


@pytest.mark.parametrize("batch_size", [(), (4,)])
def test_rmfs_check_env_specs(batch_size):
    env = TransformedEnv(
        rmfs.RMFSEnv(layout="paper", num_agvs=4, batch_size=batch_size, seed=0),
        BinaryMapEncoder((16, 16)),
    )
    check_env_specs(env, seed=0)


def test_rmfs_paper_observation_is_binary_and_sparse(capsys):
    """The paper's input: 5 channels of 16x16 binary planes, mostly zeros."""
    env = TransformedEnv(
        rmfs.RMFSEnv(layout="paper", num_agvs=8, batch_size=[32], seed=0),
        BinaryMapEncoder((16, 16)),
    )
    td = env.rollout(100, break_when_any_done=False)
    obs = td["next", "agents", "observation"]
    assert obs.shape == (32, 100, 8, 5, 16, 16)
    assert obs.dtype == torch.float32
    assert ((obs == 0) | (obs == 1)).all()
    fraction = obs.mean().item()
    per_channel = obs.mean((0, 1, 2, 4, 5))
    with capsys.disabled():
        print(
            f"\n[paper observation] mean fraction of ones {fraction:.4f}; per channel "
            f"(position, last, target, loaded, others) {[round(v, 4) for v in per_channel.tolist()]}"
        )
    # one cell each for position / last / target, 7 other AGVs, the loaded plane when loaded
    for c in range(3):
        torch.testing.assert_close(per_channel[c], torch.tensor(1 / 256))
    torch.testing.assert_close(per_channel[4], torch.tensor(7 / 256))
    assert fraction < 0.25
    loaded = td["next", "agents", "loaded"].float().mean()
    torch.testing.assert_close(per_channel[3], loaded)


# ------------------------------------------------------------------ fleet planes
def fleet_reference(td, grid_shape):
    """Loop reference of the three fleet planes ``[*B, A, 3, H, W]`` (float)."""
    a = td["agents"]
    lead = a["position"].shape[:-1]
    n, agents = lead[:-1].numel(), lead[-1]
    pos = a["position"].reshape(n, agents, 2)
    target = a["target"].reshape(n, agents, 2)
    loaded = a["loaded"].reshape(n, agents)
    busy = a["phase"].reshape(n, agents) != PHASE_IDLE
    age = a["goal_age"].reshape(n, agents)
    out = torch.zeros(n, agents, 3, *grid_shape)
    for e in range(n):
        for i in range(agents):
            for j in range(agents):
                if j == i:
                    continue
                if loaded[e, j]:
                    out[e, i, 0, pos[e, j, 0], pos[e, j, 1]] = 1
                if busy[e, j]:
                    out[e, i, 1, target[e, j, 0], target[e, j, 1]] = 1
                    if age[e, j] > age[e, i]:
                        out[e, i, 2, pos[e, j, 0], pos[e, j, 1]] = 1
    return out.reshape(*lead, 3, *grid_shape)


@pytest.mark.parametrize("batch", [(), (3,)])
def test_fleet_planes_match_loop_reference(batch):
    gen = torch.Generator().manual_seed(3)
    td = random_coords(batch, 6, (7, 8), gen)
    td["agents", "phase"] = torch.randint(4, (*batch, 6, 1), generator=gen)
    td["agents", "goal_age"] = torch.randint(5, (*batch, 6, 1), generator=gen)
    enc = BinaryMapEncoder(
        (7, 8), others_loaded=True, others_targets=True, higher_priority=True, pod_map=True
    )
    assert enc.channels[-4:] == ("pod_map", "others_loaded", "others_targets", "higher_priority")
    out = enc(td.clone())["agents", "observation"]
    assert out.shape == (*batch, 6, 9, 7, 8)
    torch.testing.assert_close(out[..., 6:, :, :], fleet_reference(td, (7, 8)))
    # the paper's five planes are unchanged by the switches
    paper = BinaryMapEncoder((7, 8))(td.clone())["agents", "observation"]
    torch.testing.assert_close(out[..., :5, :, :], paper)


def test_higher_priority_needs_the_age_entry():
    gen = torch.Generator().manual_seed(0)
    td = random_coords((2,), 3, (4, 4), gen)
    td["agents", "phase"] = torch.zeros(2, 3, 1, dtype=torch.int64)
    with pytest.raises(KeyError, match="StepsSinceGoal"):
        BinaryMapEncoder((4, 4), higher_priority=True)(td)


def test_fleet_planes_in_rmfs_env_check_specs():
    from torchrl.envs import Compose

    from sdqn_torchrl.transforms import StepsSinceGoal

    env = TransformedEnv(
        rmfs.RMFSEnv(layout="paper", num_agvs=4, batch_size=[3], seed=0),
        Compose(
            StepsSinceGoal(),
            BinaryMapEncoder(
                (16, 16), others_loaded=True, others_targets=True, higher_priority=True
            ),
        ),
    )
    check_env_specs(env, seed=0)
    td = env.rollout(20, break_when_any_done=False)
    obs = td["next", "agents", "observation"]
    assert obs.shape == (3, 20, 4, 8, 16, 16)
    torch.testing.assert_close(obs[..., 5:, :, :], fleet_reference(td["next"], (16, 16)))
