"""Parametric Kiva-style maps: blocks of pod spots separated by aisles, stations below.

:meth:`WarehouseLayout.grid <sdqn_torchrl.envs.WarehouseLayout.grid>` documents the arguments
and validates the result; :func:`block_grid` builds the cells.
"""

from __future__ import annotations

import random
from collections.abc import Sequence

import torch

from sdqn_torchrl.envs.layout import AISLE, POD, STATION, LayoutError

__all__ = ["block_grid", "random_grid_args"]

# block shapes whose every spot has an aisle neighbour (no block more than two spots wide in
# both directions), the paper's 2x2 first
_BLOCK_SHAPES = ((2, 2), (1, 2), (2, 1), (1, 3), (3, 1), (2, 3), (3, 2), (1, 1), (2, 4), (4, 2))


def block_grid(
    block_rows: int,
    block_cols: int,
    block_shape: tuple[int, int] = (2, 2),
    aisle_width: int = 1,
    stations: int | Sequence[tuple[int, int]] | None = None,
    start_cells: int | Sequence[tuple[int, int]] = 8,
    name: str | None = None,
) -> tuple[torch.Tensor, tuple[tuple[int, int], ...], str]:
    """``(cells [H, W], start cells, name)`` of a block map (not yet validated).

    Examples:
        >>> cells, start, name = block_grid(5, 5)
        >>> tuple(cells.shape), len(start), name
        ((16, 16), 8, 'grid_16x16')
    """
    for label, value in (("block_rows", block_rows), ("block_cols", block_cols)):
        if not isinstance(value, int) or value < 1:
            raise LayoutError(f"{label} must be a positive integer, got {value!r}")
    if len(block_shape) != 2 or not all(isinstance(v, int) and v >= 1 for v in block_shape):
        raise LayoutError(
            f"block_shape must be two positive integers (pod rows, pod cols), got {block_shape!r}"
        )
    if not isinstance(aisle_width, int) or aisle_width < 1:
        raise LayoutError(f"aisle_width must be a positive integer, got {aisle_width!r}")
    bh, bw = block_shape
    w = aisle_width
    height, width = block_rows * (bh + w) + w, block_cols * (bw + w) + w
    name = name or f"grid_{height}x{width}"
    cells = torch.full((height, width), AISLE, dtype=torch.int64)
    for i in range(block_rows):
        for j in range(block_cols):
            r, c = w + i * (bh + w), w + j * (bw + w)
            cells[r : r + bh, c : c + bw] = POD
    # where the interior column aisles meet the bottom row (their leftmost column)
    ends = [(height - 1, j * (bw + w)) for j in range(1, block_cols)]
    if stations is None:
        stations = len(ends)
    if isinstance(stations, int):
        if not 1 <= stations <= len(ends):
            raise LayoutError(
                f"layout {name!r}: {stations} stations requested but the bottom aisle has "
                f"{len(ends)} column-aisle ends (block_cols - 1); give 1..{len(ends)} or "
                f"explicit (row, col) cells"
            )
        pick = [int((k + 0.5) * len(ends) / stations) for k in range(stations)]
        station_cells = [ends[k] for k in pick]
    else:
        station_cells = [tuple(int(v) for v in cell) for cell in stations]
    for r, c in station_cells:
        if not (0 <= r < height and 0 <= c < width) or int(cells[r, c]) != AISLE:
            raise LayoutError(
                f"layout {name!r}: station ({r}, {c}) is not an aisle cell of the "
                f"{height}x{width} map"
            )
        cells[r, c] = STATION
    if isinstance(start_cells, int):
        # aisle cells above pod columns on the first row of every horizontal aisle band
        # (not the bottom band: the stations' row), top band first
        candidates = [
            (i * (bh + w), w + j * (bw + w) + k)
            for i in range(block_rows)
            for j in range(block_cols)
            for k in range(bw)
        ]
        if not 0 <= start_cells <= len(candidates):
            raise LayoutError(
                f"layout {name!r}: {start_cells} start cells requested but the map has "
                f"{len(candidates)} start positions (aisle cells above pod columns); use "
                f"more blocks or explicit (row, col) cells"
            )
        start = candidates[:start_cells]
    else:
        # reading order, as the '@' cells of a text map: to_ascii() round-trips
        start = sorted(tuple(int(v) for v in cell) for cell in start_cells)
    for r, c in start:
        if not (0 <= r < height and 0 <= c < width) or int(cells[r, c]) != AISLE:
            raise LayoutError(
                f"layout {name!r}: start cell ({r}, {c}) is not an aisle cell of the "
                f"{height}x{width} map"
            )
    if len(set(start)) != len(start):
        raise LayoutError(f"layout {name!r}: start cells must be distinct, got {start}")
    return cells, tuple(start), name


def random_grid_args(seed: int, min_size: int = 16, max_size: int = 64) -> dict:
    """Keyword arguments of a random :func:`block_grid` map with both sides in the size range.

    Block shape, aisle width (1, or 2 one time in four), block counts (at least two block
    columns, so that there is a station), the number of stations (1 to one per interior column
    aisle) and every possible start cell are drawn from ``random.Random(seed)``.

    Examples:
        >>> args = random_grid_args(0, 16, 24)
        >>> cells, start, name = block_grid(**args)
        >>> all(16 <= side <= 24 for side in cells.shape) and len(start) >= 1
        True
    """
    if not 3 <= min_size <= max_size:
        raise LayoutError(f"need 3 <= min_size <= max_size, got {min_size}, {max_size}")
    rng = random.Random(seed)
    for _ in range(1000):
        bh, bw = rng.choice(_BLOCK_SHAPES)
        w = 2 if rng.random() < 0.25 else 1
        # side = blocks * (block + w) + w within [min_size, max_size]
        rows = range(max(1, -(-(min_size - w) // (bh + w))), (max_size - w) // (bh + w) + 1)
        cols = range(max(2, -(-(min_size - w) // (bw + w))), (max_size - w) // (bw + w) + 1)
        if len(rows) and len(cols):
            block_rows, block_cols = rng.choice(rows), rng.choice(cols)
            return {
                "block_rows": block_rows,
                "block_cols": block_cols,
                "block_shape": (bh, bw),
                "aisle_width": w,
                "stations": rng.randint(1, block_cols - 1),
                # every start position: an aisle cell above each pod column
                "start_cells": block_rows * block_cols * bw,
                "name": f"random_{seed}",
            }
    raise LayoutError(f"no block map has both sides in [{min_size}, {max_size}]")
