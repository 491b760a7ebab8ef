"""The stranding mask: a loaded AGV's target stays reachable behind the safety filter."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs import TransformedEnv

from sdqn_torchrl.envs import RMFSEnv, WarehouseLayout
from sdqn_torchrl.modules import ShortestPathPolicy
from sdqn_torchrl.transforms import SafetyFilter

_UNREACHABLE = 1 << 30


def test_loaded_reach_matches_the_distance_fields():
    for name in WarehouseLayout.available():
        layout = WarehouseLayout.named(name)
        component, reach = layout.loaded_reach()
        height, width = layout.shape
        finite = layout.distance_fields(loaded=True) < _UNREACHABLE  # [T, H, W]
        table = reach[:, component.flatten()].view(height * width, height, width)
        aisle = layout.grid == 0
        assert torch.equal(table[:, aisle], finite[:, aisle])


def _mask_at(env, cell, target, loaded=True):
    pos = torch.tensor([[cell]])
    _, mask = env._mask_of(
        env._padded_cell(pos), torch.tensor([[loaded]]), env._padded_cell(torch.tensor([[target]]))
    )
    return mask[0, 0].tolist()


def test_moves_into_a_pocket_closed_by_stations_are_masked():
    env = RMFSEnv("paper", num_agvs=1, seed=0)
    # loaded at station (15, 6), returning to pod (1, 1): (15, 5) and (15, 7) are pockets
    assert _mask_at(env, (15, 6), (1, 1)) == [True, False, False, False, True]
    # ... unless the pocket leads to the target: the pod right above it
    assert _mask_at(env, (15, 6), (14, 7)) == [True, True, False, False, True]
    # unloaded AGVs (which may drive under pods) are not restricted
    assert _mask_at(env, (15, 6), (1, 1), loaded=False)[1]
    off = RMFSEnv("paper", num_agvs=1, seed=0, mask_stranding=False)
    assert _mask_at(off, (15, 6), (1, 1)) == [True, True, False, True, True]


class _NoisyExpert(torch.nn.Module):
    """Shortest-path moves half of the time, uniform random actions otherwise (so loaded AGVs
    do reach the stations, where stranding happens)."""

    def __init__(self, layout, seed):
        super().__init__()
        self.expert = ShortestPathPolicy(layout, seed=seed)
        self.gen = torch.Generator().manual_seed(seed)

    def __call__(self, td):
        shortest = self.expert.shortest_moves(td)
        noise = torch.rand(shortest.shape, generator=self.gen)
        expert = torch.where(shortest, noise, -1.0).argmax(-1)
        rand = torch.randint(5, expert.shape, generator=self.gen)
        coin = torch.rand(expert.shape, generator=self.gen) < 0.5
        td["agents", "action"] = torch.where(coin, rand, expert)
        return td


def _run(layout, num_agvs, num_envs, steps, mask_stranding, seed=0):
    env = TransformedEnv(
        RMFSEnv(
            layout,
            num_agvs=num_agvs,
            batch_size=[num_envs],
            seed=seed,
            mask_stranding=mask_stranding,
        ),
        SafetyFilter(),
    )
    layout = env.base_env.layout
    width = layout.shape[1]
    fields = torch.stack([layout.distance_fields(loaded=f).flatten(1) for f in (False, True)])
    policy = _NoisyExpert(layout, seed)
    td = env.reset()
    stranded = collisions = 0
    with torch.no_grad():
        for _ in range(steps):
            td = env.step(policy(td))
            nxt = td["next"]
            collisions += int(nxt["agents", "collision"].sum())
            pos, target = nxt["agents", "position"], nxt["agents", "target"]
            loaded = nxt["agents", "loaded"].squeeze(-1).long()
            dist = fields[
                loaded, target[..., 0] * width + target[..., 1], pos[..., 0] * width + pos[..., 1]
            ]
            stranded += int((dist >= _UNREACHABLE).sum())
            td = nxt
    return stranded, collisions


@pytest.mark.parametrize(("layout", "num_agvs", "num_envs"), [("paper", 8, 64), ("large", 32, 16)])
def test_random_policies_behind_the_filter_never_strand_or_collide(layout, num_agvs, num_envs):
    # 200 steps x num_envs x num_agvs ~ 1e5 agent-steps
    stranded, collisions = _run(layout, num_agvs, num_envs, 200, mask_stranding=True)
    assert stranded == 0
    assert collisions == 0


def test_without_the_mask_the_same_policies_strand():
    # the property above is not vacuous: on paper the same policies strand AGVs without the mask
    stranded, collisions = _run("paper", 8, 64, 200, mask_stranding=False)
    assert stranded > 0
    assert collisions == 0
