"""The PIBT core: tables (distances, dead-end zones) and the kernel's conflict guarantees."""

from __future__ import annotations

import numpy as np
import torch

from sdqn_torchrl._pibt import PIBTPlanner
from sdqn_torchrl._pibt_tables import PIBTTables
from sdqn_torchrl.envs import RMFSEnv, WarehouseLayout


def _zones(layout):
    tables = PIBTTables.from_layout(layout)
    height, width = layout.shape
    return tables.zone.reshape(height + 2, width + 2)[1:-1, 1:-1]


def test_distances_match_the_layout():
    layout = WarehouseLayout.paper()
    tables = PIBTTables.from_layout(layout)
    height, width = layout.shape
    for loaded in (False, True):
        ref = layout.distance_fields(loaded=loaded)
        for cell in (layout.pod_cells[7], layout.station_cells[2]):
            r, c = cell.tolist()
            t = tables.target_index[(r + 1) * (width + 2) + c + 1]
            ours = tables.distance[int(loaded), t].reshape(height + 2, width + 2)[1:-1, 1:-1]
            assert np.array_equal(ours, ref[r * width + c].numpy())


def test_paper_dead_end_zones():
    zone = _zones(WarehouseLayout.paper())
    # the core aisles are on cycles
    assert (zone[:13] == -1).all()
    # station (15, 3) forms one zone with both corridors ending in it
    z = zone[15, 3]
    assert z >= 0
    assert zone[13, 3] == zone[14, 3] == zone[13, 0] == zone[15, 0] == zone[15, 2] == z
    # pockets between stations are zones of their own, not merged with the stations
    assert zone[15, 4] == zone[15, 5] >= 0
    assert len({int(zone[15, 4]), int(zone[15, 3]), int(zone[15, 6])}) == 3
    # pods are never in a zone
    assert zone[14, 4] == -1
    assert PIBTTables.from_layout(WarehouseLayout.paper()).num_zones == 7


def test_a_cycle_free_layout_is_one_zone():
    layout = WarehouseLayout.from_ascii(
        """
        @.P
        .PP
        .S.
        """
    )
    zone = _zones(layout)
    assert zone[0, 0] == zone[1, 0] == zone[2, 0] == zone[2, 1] == zone[2, 2] >= 0


def test_kernel_never_collides_or_strands_from_random_states():
    # random states (random masked moves); the planner's step then blocks nobody and strands
    # nobody under the env's own rules
    env = RMFSEnv("paper", num_agvs=8, batch_size=[64], seed=3)
    layout = env.layout
    width = layout.shape[1]
    fields = torch.stack([layout.distance_fields(loaded=f).flatten(1) for f in (False, True)])
    planner = PIBTPlanner(layout, seed=3)
    td = env.reset()
    gen = torch.Generator().manual_seed(0)
    for step in range(60):
        a = td["agents"]
        if step % 2 == 0:
            noise = torch.rand(a["action_mask"].shape, generator=gen)
            td["agents", "action"] = torch.where(a["action_mask"], noise, -1.0).argmax(-1)
        else:
            td["agents", "action"] = planner(
                a["position"],
                a["target"],
                a["loaded"],
                a["phase"],
                a["goal_reached"],
                td["job_steps"],
            )
        nxt = env.step(td)["next"]
        if step % 2 == 1:
            assert not bool(nxt["agents", "collision"].any())
            pos, target = nxt["agents", "position"], nxt["agents", "target"]
            loaded = nxt["agents", "loaded"].squeeze(-1).long()
            dist = fields[
                loaded, target[..., 0] * width + target[..., 1], pos[..., 0] * width + pos[..., 1]
            ]
            assert bool((dist < (1 << 30)).all())
        td = nxt


def test_corridor_pieces_between_stations_chain_their_zones():
    # column 6 ends in the bottom row between the stations at columns 3 and 9: the piece
    # touches both, so both stations' zones and the piece are one zone (one loaded AGV)
    zone = _zones(WarehouseLayout.grid(2, 4, stations=2))
    assert zone[6, 3] == zone[4, 3] == zone[6, 6] == zone[4, 6] == zone[6, 9] == zone[4, 9] >= 0
