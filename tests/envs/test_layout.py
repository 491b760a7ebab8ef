from __future__ import annotations

import pytest
import torch

from sdqn_torchrl.envs import LayoutError, WarehouseLayout


def test_paper_layout_matches_the_paper():
    layout = WarehouseLayout.paper()
    assert layout.shape == (16, 16)
    assert layout.num_pods == 100
    assert layout.num_stations == 4
    assert len(layout.start_cells) >= 8
    # several narrow (one-cell) aisles: rows whose cells are all aisles and neighbours are pods
    assert WarehouseLayout.named("paper") is layout  # cached by name


def test_large_layout_is_larger():
    layout = WarehouseLayout.named("large")
    assert layout.shape[0] >= 32 and layout.num_pods >= 200 and layout.num_stations >= 8


def test_ascii_round_trip(tmp_path):
    layout = WarehouseLayout.paper()
    path = tmp_path / "map.txt"
    path.write_text(layout.to_ascii())
    again = WarehouseLayout.from_file(path)
    assert torch.equal(again.grid, layout.grid)
    assert again.start_cells == layout.start_cells
    assert WarehouseLayout.load(str(path)).num_pods == 100


@pytest.mark.parametrize(
    "text, match",
    [
        ("@.S\n.P\n", "not rectangular: row 1"),
        ("@.S\n.X.\n", r"unknown character 'X' at row 1, column 1"),
        ("@..\n.P.\n", "no picking station"),
        ("@.S\n...\n", "no pod storage spot"),
        ("@.S.#P\n....#.\n", r"pod spot \(0, 5\) is unreachable"),
        ("@.#PS\n..#..\n", r"pod spot \(0, 3\) is unreachable"),
    ],
)
def test_bad_layouts_name_the_problem(text, match):
    with pytest.raises(LayoutError, match=match):
        WarehouseLayout.from_ascii(text)


@pytest.mark.parametrize(
    "text, match",
    [
        # a wall then a mistyped space reads like a comment ("# "): it is a grid row, never dropped
        ("#######\n#.....#\n# P.P.#\n#.....#\n#SSS#S#\n#######", r"' ' at row 2, column 1"),
        ("#####\n#...#\n# P.#\n#@P.#\n#...#\n#SS##\n#####", r"' ' at row 2, column 1"),
        ("# ..@.P.S\n#.......#", r"' ' at row 0, column 1.*comment lines"),  # no word: a row
        ("@.S\n# a comment inside the map\n.P.\n", r"not rectangular: row 1"),
    ],
)
def test_a_row_is_never_dropped_as_a_comment(text, match):
    with pytest.raises(LayoutError, match=match):
        WarehouseLayout.from_ascii(text)


def test_header_comments_are_skipped():
    text = "# my warehouse: 1 pod, 1 station\n\n# legend as usual\n@.S\n.P.\n"
    layout = WarehouseLayout.from_ascii(text)
    assert layout.shape == (2, 3) and layout.num_pods == 1


def test_loaded_route_is_required():
    # the pod is reachable unloaded (under pod P at (0,2)) but a loaded AGV cannot leave it:
    # its only neighbours are pods and a wall
    text = "@.PPS\n..#P.\n"
    with pytest.raises(LayoutError, match=r"no loaded route"):
        WarehouseLayout.from_ascii(text)


def test_too_many_agvs_is_a_clear_error():
    with pytest.raises(LayoutError, match="8 AGV start cells .* 9 AGVs were requested"):
        WarehouseLayout.paper().validate(num_agvs=9)


def test_unknown_name():
    with pytest.raises(LayoutError, match="unknown layout"):
        WarehouseLayout.load("nope")


def test_distance_fields_respect_movement_rules():
    layout = WarehouseLayout.paper()
    # unloaded AGVs drive under pods: (1,1) -> (2,2) in 2 moves
    assert layout.distance((1, 1), (2, 2), loaded=False) == 2
    # loaded AGVs must leave the block via an aisle and come back: (1,1) -> (2,2) is longer
    assert layout.distance((1, 1), (2, 2), loaded=True) > 2
    # a picking station is only enterable as a target
    assert layout.distance((14, 3), (15, 3), loaded=True) == 1


def test_large_layout_hosts_64_agvs():
    layout = WarehouseLayout.named("large")
    assert len(layout.start_cells) >= 64
    layout.validate(num_agvs=64)


@pytest.mark.parametrize(
    "blocks, shape, aisle, pods, size",
    [
        ((5, 5), (2, 2), 1, 100, (16, 16)),
        ((3, 4), (2, 4), 2, 96, (14, 26)),
        ((21, 21), (2, 2), 1, 1764, (64, 64)),
    ],
)
def test_grid_generator_sizes_and_counts(blocks, shape, aisle, pods, size):
    layout = WarehouseLayout.grid(*blocks, block_shape=shape, aisle_width=aisle, start_cells=4)
    assert layout.shape == size
    assert layout.num_pods == pods
    assert layout.num_stations == blocks[1] - 1  # one per interior column aisle
    # every pod spot touches an aisle (loaded AGVs can leave it) and the text round-trips
    again = WarehouseLayout.from_ascii(layout.to_ascii())
    assert torch.equal(again.grid, layout.grid) and again.start_cells == layout.start_cells


def test_grid_5x5_is_the_paper_map():
    layout = WarehouseLayout.grid(5, 5)
    paper = WarehouseLayout.paper()
    assert torch.equal(layout.grid, paper.grid) and layout.start_cells == paper.start_cells


def test_grid_explicit_stations_and_starts():
    layout = WarehouseLayout.grid(2, 3, stations=[(6, 0), (6, 9)], start_cells=[(3, 2), (0, 1)])
    assert layout.station_cells.tolist() == [[6, 0], [6, 9]]
    assert layout.start_cells == ((0, 1), (3, 2))  # reading order, as '@' in a text map
    assert WarehouseLayout.grid(4, 9, stations=3).station_cells[:, 1].tolist() == [6, 15, 21]


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"block_rows": 0}, "block_rows must be a positive integer"),
        ({"block_shape": (2, 0)}, "block_shape must be two positive integers"),
        ({"aisle_width": 0}, "aisle_width must be a positive integer"),
        ({"stations": 9}, "9 stations requested but the bottom aisle has 4"),
        ({"stations": [(1, 1)]}, r"station \(1, 1\) is not an aisle cell"),
        ({"start_cells": 99}, "99 start cells requested but the map has 50"),
        ({"start_cells": [(1, 1)]}, r"start cell \(1, 1\) is not an aisle cell"),
        ({"block_shape": (3, 3)}, "no loaded route"),  # the middle spot has no aisle neighbour
    ],
)
def test_grid_bad_parameters_name_the_problem(kwargs, match):
    args = {"block_rows": 5, "block_cols": 5, **kwargs}
    with pytest.raises(LayoutError, match=match):
        WarehouseLayout.grid(**args)


def test_grid_64x64_with_128_agvs_runs_an_env_step():
    from sdqn_torchrl.envs import RMFSEnv

    layout = WarehouseLayout.grid(21, 21, stations=12, start_cells=128)
    env = RMFSEnv(layout, num_agvs=128, batch_size=[2], seed=0)
    td = env.reset()
    td["agents", "action"] = torch.full((2, 128), 2)  # everyone down (under the pods)
    out = env.step(td)["next"]
    assert out["agents", "position"].shape == (2, 128, 2)
    assert not bool(out["agents", "collision"].any())  # distinct cells below distinct starts
    assert (out["agents", "position"][..., 0] == td["agents", "position"][..., 0] + 1).all()
