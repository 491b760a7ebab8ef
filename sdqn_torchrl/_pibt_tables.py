"""The PIBT core's per-layout tables: padded-grid moves, distance fields and dead-end zones.

Built once per layout (:meth:`PIBTTables.from_layout`) and read by the compiled
:func:`~sdqn_torchrl._pibt.pibt_step`. Rule (b) of the PIBT core: loaded-aisle cells outside the
2-core of the loaded-aisle graph form corridor zones, merged per picking station, and pockets
reachable only through stations are zones of their own (see :mod:`sdqn_torchrl._pibt`). Imports
neither ``envs`` nor ``modules`` (the layout is read by duck typing).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numba
import numpy as np

from sdqn_torchrl._moves import ACTION_DELTAS

__all__ = ["INF", "PIBTTables", "grid_zones"]

INF = 1 << 30  # unreachable distance


@dataclass(frozen=True)
class PIBTTables:
    """Layout-derived tables of the kernel, on the grid padded with one ring of walls.

    Cells are flat indices ``(r + 1) * (W + 2) + c + 1``; leaving the grid lands on a wall.

    Attributes:
        height, width: the layout's shape.
        passable: bool ``[2, C]``: may an unloaded (0) / loaded (1) AGV enter the cell when it
            is not its target.
        target_index: int64 ``[C]``: row of ``distance`` for pod spots and stations, -1 else.
        distance: int32 ``[2, T, C]``: moves to target ``T`` under the unloaded / loaded rules
            (the start cell need not be passable), ``2**30`` if unreachable.
        zone: int64 ``[C]``: dead-end zone of a cell (aisle cells and stations), -1 outside.
        num_zones: number of zones.
        offsets: int64 ``[5]``: flat cell offset of each action.
    """

    height: int
    width: int
    passable: np.ndarray
    target_index: np.ndarray
    distance: np.ndarray
    zone: np.ndarray
    num_zones: int
    offsets: np.ndarray

    @classmethod
    def from_layout(cls, layout) -> PIBTTables:
        """Build the tables of a :class:`~sdqn_torchrl.envs.WarehouseLayout` (duck typed:
        ``shape``, ``passable(loaded)``, ``pod_cells``, ``station_cells``)."""
        height, width = layout.shape
        hp, wp = height + 2, width + 2
        size = hp * wp

        def pad(mask) -> np.ndarray:
            out = np.zeros((hp, wp), dtype=np.bool_)
            out[1:-1, 1:-1] = np.asarray(mask, dtype=np.bool_)
            return out.reshape(-1)

        passable = np.stack([pad(layout.passable(loaded=False)), pad(layout.passable(True))])
        stations = np.asarray(layout.station_cells).reshape(-1, 2)
        pods = np.asarray(layout.pod_cells).reshape(-1, 2)
        station_cells = (stations[:, 0] + 1) * wp + stations[:, 1] + 1
        pod_cells = (pods[:, 0] + 1) * wp + pods[:, 1] + 1
        targets = np.concatenate([pod_cells, station_cells]).astype(np.int64)
        target_index = np.full(size, -1, dtype=np.int64)
        target_index[targets] = np.arange(targets.size)
        not_wall = passable[0].copy()
        not_wall[station_cells] = True
        offsets = np.array([dr * wp + dc for dr, dc in ACTION_DELTAS], dtype=np.int64)
        distance = _distance_tables(passable, not_wall, targets, offsets)
        zone, num_zones = _dead_end_zones(passable[1], station_cells, wp)
        return cls(height, width, passable, target_index, distance, zone, num_zones, offsets)


def grid_zones(layout) -> tuple[np.ndarray, int]:
    """Rule (b)'s dead-end zones on the layout's own (unpadded) grid.

    The same zones as :attr:`PIBTTables.zone` (same ids), for planners that index cells as
    ``r * W + c`` (token passing reserves them per time step).

    Args:
        layout: a :class:`~sdqn_torchrl.envs.WarehouseLayout` (duck typed: ``shape``,
            ``passable(loaded)``, ``station_cells``).

    Returns:
        ``(zone, num_zones)``: int64 ``[H * W]`` zone id per cell (-1 outside zones), and the
        number of zones.
    """
    height, width = layout.shape
    wp = width + 2
    aisle = np.zeros((height + 2, wp), dtype=np.bool_)
    aisle[1:-1, 1:-1] = np.asarray(layout.passable(True), dtype=np.bool_)
    stations = np.asarray(layout.station_cells).reshape(-1, 2)
    station_cells = (stations[:, 0] + 1) * wp + stations[:, 1] + 1
    zone, num_zones = _dead_end_zones(aisle.reshape(-1), station_cells, wp)
    return zone.reshape(height + 2, wp)[1:-1, 1:-1].reshape(-1).copy(), num_zones


@numba.njit(cache=True)
def _distance_tables(passable, not_wall, targets, offsets):  # pragma: no cover - compiled
    """BFS backwards from every target, for both load states: ``[2, T, C]`` int32."""
    size = passable.shape[1]
    dist = np.full((2, targets.size, size), INF, dtype=np.int32)
    queue = np.empty(size, dtype=np.int64)
    for load in range(2):
        for t in range(targets.size):
            goal = targets[t]
            dist[load, t, goal] = 0
            head, tail = 0, 1
            queue[0] = goal
            while head < tail:
                u = queue[head]
                head += 1
                # u is entered on the way to the goal: it must be enterable (or be the goal)
                if u != goal and not passable[load, u]:
                    continue
                for a in range(4):
                    v = u + offsets[a]
                    if not_wall[v] and dist[load, t, v] == INF:
                        dist[load, t, v] = dist[load, t, u] + 1
                        queue[tail] = v
                        tail += 1
    return dist


def _dead_end_zones(aisle: np.ndarray, station_cells: np.ndarray, wp: int):
    """Zone id per padded cell (-1 outside zones) and the number of zones (see module doc)."""
    size = aisle.size
    steps = (-wp, 1, wp, -1)
    degree = np.zeros(size, dtype=np.int64)
    cells = np.flatnonzero(aisle)
    for s in steps:
        degree[cells] += aisle[cells + s]
    # 2-core: peel cells of degree <= 1 until none is left
    core = aisle.copy()
    queue = deque(int(c) for c in cells if degree[c] <= 1)
    while queue:
        u = queue.popleft()
        if not core[u]:
            continue
        core[u] = False
        for s in steps:
            v = u + s
            if core[v]:
                degree[v] -= 1
                if degree[v] <= 1:
                    queue.append(v)
    # connected components of the non-core aisle cells
    outside = aisle & ~core
    comp = np.full(size, -1, dtype=np.int64)
    touches_core: list[bool] = []
    for start in np.flatnonzero(outside):
        if comp[start] >= 0:
            continue
        label = len(touches_core)
        comp[start] = label
        stack, near_core = [int(start)], False
        while stack:
            u = stack.pop()
            for s in steps:
                v = u + s
                near_core |= bool(core[v])
                if outside[v] and comp[v] < 0:
                    comp[v] = label
                    stack.append(v)
        # without any cycle (a tree of aisles) every component is a corridor: one loaded AGV
        # per station-connected group is the only safe rule there
        touches_core.append(near_core or not core.any())
    # union-find: corridors (components touching the core) that end in one station merge, and
    # the station joins them; pockets (reachable only through stations) stay zones of their own
    parent = list(range(len(touches_core)))

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    # A corridor piece touching two stations (a bottom-row piece fed by an aisle without a
    # station) chains their zones: conservative (one loaded AGV per chain). Keeping such pieces
    # as zones of their own was faster on generated maps but deadlocked head-on between two
    # adjacent zones (commit dafc38c, reverted; see results/pibt_jobs.md).
    station_zone = {}
    for st in station_cells.tolist():
        corridors = {int(comp[st + s]) for s in steps if comp[st + s] >= 0}
        corridors = [c for c in corridors if touches_core[c]]
        for c in corridors[1:]:
            parent[find(c)] = find(corridors[0])
        if corridors:
            station_zone[st] = corridors[0]
    roots = sorted({find(c) for c in range(len(parent))})
    renumber = {r: i for i, r in enumerate(roots)}
    zone = np.full(size, -1, dtype=np.int64)
    mask = comp >= 0
    zone[mask] = [renumber[find(int(c))] for c in comp[mask]]
    for st, c in station_zone.items():
        zone[st] = renumber[find(c)]
    return zone, len(roots)
