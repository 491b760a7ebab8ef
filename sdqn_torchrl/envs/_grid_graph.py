"""Grid-graph algorithms of warehouse maps: distance fields, flood fills, aisle components.

Vectorised tensor code on boolean ``[H, W]`` masks (4-neighbourhood moves); the
:class:`~sdqn_torchrl.envs.WarehouseLayout` methods cache their results per layout.
"""

from __future__ import annotations

import torch

__all__ = [
    "UNREACHABLE",
    "component_labels",
    "component_reach",
    "dilate",
    "distance_fields_of",
    "flood",
    "neighbour_labels",
    "neighbour_min",
]

#: The distance (and label) of an unreachable cell.
UNREACHABLE = 1 << 30


def neighbour_min(dist: torch.Tensor) -> torch.Tensor:
    """Minimum over the 4-neighbourhood of ``dist`` ``[..., H, W]`` (out of grid = unreachable)."""
    pad = torch.nn.functional.pad(dist, (1, 1, 1, 1), value=UNREACHABLE)
    return torch.stack(
        [pad[..., :-2, 1:-1], pad[..., 2:, 1:-1], pad[..., 1:-1, :-2], pad[..., 1:-1, 2:]]
    ).amin(0)


def dilate(mask: torch.Tensor) -> torch.Tensor:
    """Cells with a 4-neighbour in ``mask`` ``[..., H, W]``."""
    pad = torch.nn.functional.pad(mask, (1, 1, 1, 1), value=False)
    return pad[..., :-2, 1:-1] | pad[..., 2:, 1:-1] | pad[..., 1:-1, :-2] | pad[..., 1:-1, 2:]


def flood(passable: torch.Tensor, source: tuple[int, int]) -> torch.Tensor:
    """``[H, W]`` bool: cells reachable from ``source`` through ``passable`` cells."""
    reach = torch.zeros_like(passable)
    reach[source] = True
    while True:
        grown = reach | (neighbour_min((~reach).to(torch.int64)) == 0) & passable
        if torch.equal(grown, reach):
            return reach
        reach = grown


def component_labels(mask: torch.Tensor) -> torch.Tensor:
    """Connected components of ``mask`` (4-neighbourhood): the smallest cell index of each."""
    height, width = mask.shape
    index = torch.arange(height * width).reshape(height, width)
    label = torch.where(mask, index, UNREACHABLE)
    while True:
        new = torch.where(mask, torch.minimum(label, neighbour_min(label)), UNREACHABLE)
        if torch.equal(new, label):
            return label
        label = new


def neighbour_labels(label: torch.Tensor, cells: torch.Tensor) -> torch.Tensor:
    """``[K, 4]`` labels of the four neighbours of each cell (unreachable off the grid)."""
    pad = torch.nn.functional.pad(label, (1, 1, 1, 1), value=UNREACHABLE)
    r, c = cells[:, 0] + 1, cells[:, 1] + 1
    return torch.stack([pad[r - 1, c], pad[r + 1, c], pad[r, c - 1], pad[r, c + 1]], dim=-1)


def distance_fields_of(passable: torch.Tensor) -> torch.Tensor:
    """Shortest-path lengths to every target cell; ``passable`` ``[H, W]`` are the cells that
    may be entered when they are not the target (see ``WarehouseLayout.distance_fields``).

    Examples:
        >>> import torch
        >>> distance_fields_of(torch.ones(1, 3, dtype=torch.bool))[2].tolist()  # to cell (0, 2)
        [[2, 1, 0]]
    """
    height, width = passable.shape
    n = height * width
    eye = torch.eye(n, dtype=torch.bool).reshape(n, height, width)
    enterable = passable.unsqueeze(0) | eye  # [T, H, W]
    dist = torch.full((n, height, width), UNREACHABLE, dtype=torch.int64)
    dist[eye] = 0
    visited, frontier = eye.clone(), eye
    # Breadth-first search backwards from every target at once, on boolean frontiers: a cell
    # is at distance d if a neighbour at distance d - 1 may be entered.
    for d in range(1, n + 1):
        frontier = dilate(frontier & enterable) & ~visited
        if not bool(frontier.any()):
            break
        dist[frontier] = d
        visited |= frontier
    return dist


def component_reach(aisle: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(component, reach)`` of the aisle mask ``[H, W]`` (see ``WarehouseLayout.loaded_reach``)."""
    height, width = aisle.shape
    label = component_labels(aisle)  # smallest flat index per component, else unreachable
    ids, component = torch.unique(label[aisle], return_inverse=True)
    k = int(ids.numel())
    comp = torch.full((height, width), k, dtype=torch.int64)
    comp[aisle] = component
    # labels of each cell and its 4 neighbours -> component ids (k for none)
    pad = torch.nn.functional.pad(comp, (1, 1, 1, 1), value=k)
    near = torch.stack(
        [
            pad[1:-1, 1:-1],
            pad[:-2, 1:-1],
            pad[2:, 1:-1],
            pad[1:-1, :-2],
            pad[1:-1, 2:],
        ],
        dim=-1,
    ).reshape(height * width, 5)
    reach = torch.zeros(height * width, k + 1, dtype=torch.bool)
    reach.scatter_(1, near, True)
    reach[:, k] = True
    return comp, reach
